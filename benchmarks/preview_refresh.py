"""The mode service's view of the road at city scale: a full rebuild against the store's followers.

``gateway modes`` answers each car from the road preview (the crowd's roughness segments and the
anomaly map's main clusters) and keeps that view fresh from the report store every ``--refresh``
seconds. This builds a store of a city's month (``replay.sim.report_streams.city_stream``: about
292k reports of 1,500 anomalies over 30 days, and ``--segments`` roughness segments along its
streets), then times, in the same run:

- the baseline: the view rebuilt from everything stored (every segment read, parsed and indexed;
  every report through ARSCA again), what each refresh cost before the followers;
- the followers' first read (the service's start) and a refresh after a minute of new arrivals
  (``--new-reports`` reports and ``--new-segments`` segments): only those are read, added to the
  map they keep and, for segments, indexed again.

Run: python benchmarks/preview_refresh.py [--anomalies 1500 --days 30 --segments 20000]
"""
from __future__ import annotations

import argparse
import logging
import math
import tempfile
import time
from pathlib import Path

import numpy as np

from gateway.clustering.service import ClusterService
from gateway.link.modes_responder import PreviewSource
from gateway.preview.index import PreviewIndex
from gateway.store import SqliteReportStore
from gateway.store_follow import MapFollower, SegmentFollower
from replay.sim.report_streams import city_stream

log = logging.getLogger("benchmarks.preview_refresh")


def city_segments(n: int, t0: float, lat0: float = 42.33, lon0: float = -71.08, extent_m: float = 8000.0,
                  seed: int = 0, vehicle: str = "veh-0001", first: int = 0) -> list[dict]:
    """``n`` valid 100 m roughness segments on straight streets across the city (the contract's record)."""
    rng = np.random.default_rng(seed)
    kx = 6_378_137.0 * math.cos(math.radians(lat0)) * math.pi / 180.0
    ky = 6_378_137.0 * math.pi / 180.0
    out = []
    for k in range(n):
        x, y = rng.uniform(-extent_m / 2, extent_m / 2, 2)
        h = float(rng.choice([0.0, 90.0, 180.0, 270.0]))
        dx, dy = 100.0 * math.sin(math.radians(h)), 100.0 * math.cos(math.radians(h))
        out.append({"schema": 1, "vehicle_id": vehicle, "segment_id": f"{vehicle}-seg-{first + k}",
                    "t_start": t0 + 8.0 * k, "t_end": t0 + 8.0 * k + 7.0,
                    "lat": lat0 + y / ky, "lon": lon0 + x / kx, "lat_end": lat0 + (y + dy) / ky,
                    "lon_end": lon0 + (x + dx) / kx, "heading_deg": h, "ri": float(rng.uniform(0.01, 0.2)),
                    "mean_speed_mps": 13.0, "s_start_m": 100.0 * k, "s_end_m": 100.0 * (k + 1), "slope_dx_m": 1.0,
                    "slope": [round(float(v), 6) for v in rng.normal(0, 0.003, 100)], "noise_b0": 0.01, "v0_mps": 20.0})
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--anomalies", type=int, default=1500)
    ap.add_argument("--days", type=int, default=30)
    ap.add_argument("--segments", type=int, default=20_000)
    ap.add_argument("--new-reports", type=int, default=600, help="reports arriving between two refreshes")
    ap.add_argument("--new-segments", type=int, default=60, help="segments arriving between two refreshes")
    args = ap.parse_args(argv)
    if args.anomalies < 1 or args.days < 11 or args.segments < 1 or args.new_reports < 1:
        ap.error("--anomalies >= 1, --days >= 11, --segments >= 1, --new-reports >= 1")
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    logging.getLogger("gateway.link.modes_responder").setLevel(logging.WARNING)
    reps, _ = city_stream(n_anomalies=args.anomalies, days=args.days, seed=0)
    old, new = reps[:-args.new_reports], reps[-args.new_reports:]
    segs = city_segments(args.segments + args.new_segments, reps[0]["time"])
    old_s, new_s = segs[:args.segments], segs[args.segments:]
    with tempfile.TemporaryDirectory() as d:
        store = SqliteReportStore(str(Path(d) / "cloud.db"))
        log.info("storing %d reports and %d segments...", len(old), len(old_s))
        for i in range(0, len(old), 1000):                # stamped as they came: a batch at its last report
            store.put_many(old[i:i + 1000], old[min(i + 999, len(old) - 1)]["time"] + 1.0)
        t_a, t_b = old[0]["time"], old[-1]["time"] + 1.0
        for i in range(0, len(old_s), 100):                # the segments came over the month too
            store.put_segments_many(old_s[i:i + 100], t_a + (t_b - t_a) * min(i + 100, len(old_s)) / len(old_s))
        now = old[-1]["time"]

        def rebuild():
            svc = ClusterService()
            svc.rebuild(store)
            svc.advance_to(now)
            return PreviewIndex(store.all_segments()), svc.features(kind="main")
        log.info("the baseline: the view rebuilt from everything stored...")
        t0 = time.perf_counter()
        index, clusters = rebuild()
        t_full = time.perf_counter() - t0
        source = PreviewSource(SegmentFollower(store).segments, MapFollower(store).features, refresh_s=10.0)
        log.info("the followers' first read...")
        t0 = time.perf_counter()
        source.refresh(now)
        t_first = time.perf_counter() - t0
        assert source.clusters == clusters and len(source.index) == len(index)
        store.put_many(new, new[-1]["time"] + 1.0)
        store.put_segments_many(new_s, new[-1]["time"] + 1.0)
        t0 = time.perf_counter()
        source.refresh(new[-1]["time"])
        t_next = time.perf_counter() - t0
        t0 = time.perf_counter()
        source.refresh(new[-1]["time"])
        t_idle = time.perf_counter() - t0
    print(f"--- a city's store: {len(old)} reports, {len(old_s)} roughness segments; "
          f"{len(clusters)} main clusters, {len(index)} segments indexed")
    print(f"baseline, the view rebuilt from everything stored: {t_full:.2f} s a refresh")
    print(f"followers, first read (the service's start): {t_first:.2f} s")
    print(f"followers, a refresh after {len(new)} new reports and {len(new_s)} new segments: {t_next * 1e3:.0f} ms "
          f"({t_full / t_next:.0f}x less than the baseline); with nothing new: {t_idle * 1e3:.0f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
