"""How fast the shared PostgreSQL map takes reports, with one ingest worker and with two.

The first ``--reports`` reports of a city stream (``replay.sim.report_streams.city_stream``) go into
a fresh map (a schema of its own, dropped after) through :meth:`PgClusterMap.add`, one transaction
a report (tile advisory locks, the loaded rows locked, the report's id recorded once). With two
workers each takes alternate reports of a day, in threads with their own connections, as the
shared subscription splits them. The baseline in the same run is the one-process map
(:class:`ClusterService`) taking the same reports in memory. Printed: reports/s and the ratios.

Run: python benchmarks/pgmap_ingest.py [--reports 6000] [--pg postgresql://postgres@127.0.0.1:5432/test]
"""
from __future__ import annotations

import argparse
import logging
import threading
import time
import uuid

from gateway.clustering.pgmap import PgClusterMap
from gateway.clustering.service import ClusterService
from replay.sim.report_streams import city_stream

log = logging.getLogger("benchmarks.pgmap_ingest")


def run_pg(url: str, reps: list[dict], workers: int) -> float:
    """Seconds for ``workers`` threads to add ``reps`` to a fresh shared map, a day at a time."""
    import psycopg
    schema = f"v2c2v_bench_{uuid.uuid4().hex[:8]}"
    sep = "&" if "?" in url else "?"
    maps = [PgClusterMap(f"{url}{sep}schema={schema}") for _ in range(workers)]
    days: dict[int, list[dict]] = {}
    for r in reps:
        days.setdefault(int(r["time"] // 86_400), []).append(r)
    try:
        t0 = time.perf_counter()
        for day in sorted(days):
            part = days[day]
            th = [threading.Thread(target=lambda m, p: [m.add(r) for r in p], args=(m, part[k::workers]))
                  for k, m in enumerate(maps)]
            for t in th:
                t.start()
            for t in th:
                t.join()
        return time.perf_counter() - t0
    finally:
        for m in maps:
            m.con.close()
        with psycopg.connect(maps[0].dsn, autocommit=True) as con:
            con.execute(f"DROP SCHEMA IF EXISTS {schema} CASCADE")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--reports", type=int, default=6000)
    ap.add_argument("--pg", default="postgresql://postgres@127.0.0.1:5432/test")
    args = ap.parse_args(argv)
    if args.reports < 100:
        ap.error("--reports >= 100")
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    reps, _ = city_stream(n_anomalies=300, days=30, seed=0, extent_m=4000.0)
    reps = reps[:args.reports]
    t0 = time.perf_counter()
    svc = ClusterService()
    svc.add_many(reps)
    t_mem = time.perf_counter() - t0
    log.info("in memory: %.2f s; the shared map, one worker...", t_mem)
    t1 = run_pg(args.pg, reps, 1)
    log.info("one worker: %.1f s; two workers...", t1)
    t2 = run_pg(args.pg, reps, 2)
    n = len(reps)
    print(f"--- {n} reports of a city stream ({n / max(1, len({int(r['time'] // 86400) for r in reps})):.0f} a day)")
    print(f"baseline, the one-process map in memory: {n / t_mem:,.0f} reports/s")
    print(f"the shared PostgreSQL map, one worker: {n / t1:,.0f} reports/s ({t1 / t_mem:.0f}x the baseline's time)")
    print(f"the shared PostgreSQL map, two workers: {n / t2:,.0f} reports/s ({t1 / t2:.2f}x one worker)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
