"""The cloud's map over the link at city scale: how big the tiles are, and what a round and a car cost.

A city stream (``replay.sim.report_streams.city_stream``: --anomalies anomalies over --days days,
about 300k reports by default), or with ``--boston`` the stream of ``arsca_city.py`` built on the City
of Boston's 2015 pothole repairs (``../shared/data/boston-311``: their places and dates), clustered by ARSCA through the map service.
Its main clusters are then cut into zoom-14 tiles as ``gateway serve --map-publish-s`` cuts them
(``gateway/link/map_tiles.py``). Printed: the tiles and the clusters in them, and the payload bytes
per tile (median, largest, against the car's 4 MiB limit). Then the cloud's cost of one publish
round (reading the map, cutting it, encoding every tile), the car's cost of one tile (checking and
parsing it in ``TileCollector.offer``) and of merging the 3×3 tiles around the busiest one. A
baseline in the same run is the whole map as one snapshot (what ``GET /clusters`` serves and
``--known-clusters URL`` parses).

With ``--pg URL`` the same map is also written into PostgreSQL as the shared map of the ingest workers
(``gateway/clustering/pgmap.py``; a schema of its own, dropped after), and a publish round of
``gateway publish-map`` (every cluster read back and caught up, then cut and encoded) is timed against
the in-memory round.

Run: python benchmarks/map_tiles.py [--anomalies 1500 --days 30] [--boston] [--pg postgresql://postgres@127.0.0.1/test]
"""
from __future__ import annotations

import argparse
import json
import logging
import statistics
import time
from pathlib import Path

from gateway.clustering.service import ClusterService
from gateway.link.map_tiles import MAX_TILE_BYTES, TileCollector, split_by_tile, tile_payload, tiles_around
from onboard.known_map import parse_cluster_map
from replay.sim.report_streams import city_stream

log = logging.getLogger("benchmarks.map_tiles")
SHARED = Path(__file__).resolve().parent.parent.parent / "shared" / "data"


def best_of(fn, n: int = 5) -> float:
    t = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        t.append(time.perf_counter() - t0)
    return min(t)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--anomalies", type=int, default=1500)
    ap.add_argument("--days", type=int, default=30)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--boston", action="store_true", help="the anomalies at Boston's 2015 pothole repairs")
    ap.add_argument("--pg", help="postgresql://… : also time a publish round read from the shared PostgreSQL map")
    args = ap.parse_args(argv)
    if args.anomalies < 1 or args.days < 2:
        ap.error("--anomalies >= 1, --days >= 2")
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if args.boston:
        from arsca_city import boston_stream      # the same stream as the ARSCA benchmark's
        got = boston_stream(args.seed)
        if got is None:
            log.error("--boston needs ../shared/data/boston-311 (not here)")
            return 2
        reps, anomalies = got
    else:
        reps, anomalies = city_stream(n_anomalies=args.anomalies, days=args.days, seed=args.seed)
    log.info("clustering %d reports of %d anomalies...", len(reps), len(anomalies))
    service = ClusterService()
    t0 = time.perf_counter()
    for i in range(0, len(reps), 5000):
        service.add_many(reps[i:i + 5000])
        log.info("  %d/%d reports, %.0f s", min(i + 5000, len(reps)), len(reps), time.perf_counter() - t0)
    feats = service.features(kind="main")
    tiles = split_by_tile(feats)
    payloads = {t: tile_payload(t, fs, 0.0) for t, fs in tiles.items()}
    sizes = sorted(len(p) for p in payloads.values())
    counts = sorted(len(fs) for fs in tiles.values())
    whole = json.dumps({"type": "FeatureCollection", "features": feats}).encode()
    print(f"--- {len(feats)} main clusters in {len(tiles)} zoom-14 tiles "
          f"(clusters a tile: median {statistics.median(counts):.0f}, most {counts[-1]})")
    print(f"tile payload: median {statistics.median(sizes) / 1024:.1f} KiB, largest {sizes[-1] / 1024:.1f} KiB "
          f"({sizes[-1] / MAX_TILE_BYTES:.2%} of the car's {MAX_TILE_BYTES >> 20} MiB limit); "
          f"the whole map as one snapshot {len(whole) / 1024:.0f} KiB")

    def round_():
        ts = split_by_tile(service.features(kind="main"))
        return [tile_payload(t, fs, 0.0) for t, fs in ts.items()]
    t_round = best_of(round_)
    busiest = max(tiles, key=lambda t: len(tiles[t]))
    col = TileCollector()
    t_tile = best_of(lambda: (col.tiles.pop(busiest, None), col.offer(busiest, payloads[busiest])))
    around = [t for t in tiles_around(*reversed(tiles[busiest][0]["geometry"]["coordinates"][:2])) if t in payloads]

    def car_nine():
        c = TileCollector()
        for t in around:
            c.offer(t, payloads[t])
        return c.known()
    n_near = len(car_nine())
    t_nine = best_of(car_nine)
    t_whole = best_of(lambda: parse_cluster_map(json.loads(whole)).known)
    print(f"cloud, one publish round (read, cut, encode {len(tiles)} tiles): {t_round * 1e3:.1f} ms")
    print(f"car, the busiest tile ({len(tiles[busiest])} clusters, {len(payloads[busiest]) / 1024:.1f} KiB): "
          f"{t_tile * 1e3:.2f} ms to check and parse")
    print(f"car, the {len(around)} tiles around it ({n_near} clusters): {t_nine * 1e3:.2f} ms; the whole map as one "
          f"snapshot ({len(feats)} clusters): {t_whole * 1e3:.2f} ms, {t_whole / t_nine:.1f}x the tiles' time and "
          f"{len(whole) / max(sum(len(payloads[t]) for t in around), 1):.1f}x their bytes")
    if args.pg:
        pg_round(args.pg, service, t_round, len(feats))
    return 0


def pg_round(url: str, service: ClusterService, t_memory: float, n_main: int) -> None:
    """Write the service's clusters into a fresh schema as the shared map, then time a publish round."""
    import uuid

    import psycopg

    from gateway.cluster_cli import DAY
    from gateway.clustering.pgmap import PgClusterMap, _to_json
    schema = f"v2c2v_bench_{uuid.uuid4().hex[:8]}"
    sep = "&" if "?" in url else "?"
    cmap = PgClusterMap(f"{url}{sep}schema={schema}")
    try:
        a = service.arsca
        clusters = a.snapshot()
        with cmap.con.transaction():
            cmap.con.execute("INSERT INTO map_state VALUES (1, %s, %s, %s)",
                             (service.cur_day, service.day0_epoch, a._ref_lat))
            with cmap.con.cursor() as cur:
                cur.executemany("INSERT INTO clusters (cid, tx, ty, state) VALUES (%s, %s, %s, %s)",
                                [(c.cid, c.cell[0], c.cell[1], _to_json(c)) for c in clusters])
        now = (service.day0_epoch or 0.0) + ((service.cur_day or 1) - 1) * DAY + 3600.0
        got = cmap.features(now=now)
        if len(got) != n_main:
            log.warning("the shared map has %d main clusters, the service %d", len(got), n_main)

        def round_():
            ts = split_by_tile(cmap.features(now=now))
            return [tile_payload(t, fs, 0.0) for t, fs in ts.items()]
        t_pg = best_of(round_)
        print(f"cloud, one publish round of gateway publish-map from PostgreSQL ({len(clusters)} clusters read, "
              f"{len(got)} main): {t_pg * 1e3:.0f} ms, {t_pg / t_memory:.1f}x the in-memory round")
    finally:
        cmap.con.close()
        with psycopg.connect(cmap.dsn, autocommit=True) as con:
            con.execute(f"DROP SCHEMA IF EXISTS {schema} CASCADE")


if __name__ == "__main__":
    import sys
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    raise SystemExit(main())
