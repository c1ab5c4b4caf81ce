"""How long ``gateway serve`` takes to start on a city's store: every report replayed, against the
last checkpoint and the reports stored since.

A store of a city's month (``replay.sim.report_streams.city_stream``: about 292k reports of 1,500
anomalies over 30 days) is filled through the live path (``MapSink``: the store, then the map, a
batch at a time). A checkpoint is saved before the last ``--since`` reports, as ``gateway serve
--checkpoint-s`` would have. Then, in the same run: the start without a checkpoint (the baseline:
every report read and replayed through ARSCA) and the start from the checkpoint (read and
restored, then the reports stored since taken up). Both give the same clusters (checked).

Run: python benchmarks/map_restart.py [--anomalies 1500 --days 30 --since 2000]
"""
from __future__ import annotations

import argparse
import json
import logging
import tempfile
import time
from pathlib import Path

from gateway.clustering.service import ClusterService, MapSink
from gateway.store import SqliteReportStore
from replay.sim.report_streams import city_stream

log = logging.getLogger("benchmarks.map_restart")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--anomalies", type=int, default=1500)
    ap.add_argument("--days", type=int, default=30)
    ap.add_argument("--since", type=int, default=2000, help="reports stored after the checkpoint")
    args = ap.parse_args(argv)
    if args.anomalies < 1 or args.days < 11 or args.since < 0:
        ap.error("--anomalies >= 1, --days >= 11, --since >= 0")
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    reps, _ = city_stream(n_anomalies=args.anomalies, days=args.days, seed=0)
    with tempfile.TemporaryDirectory() as d:
        store = SqliteReportStore(str(Path(d) / "cloud.db"))
        live = ClusterService()
        sink = MapSink(store, live)
        cut = len(reps) - args.since
        log.info("storing %d reports through the live path...", len(reps))
        for i in range(0, len(reps), 1000):
            if i <= cut < i + 1000:
                sink.put_many(reps[i:cut], reps[cut - 1]["time"])
                store.save_checkpoint(live.checkpoint(), reps[cut - 1]["time"])
                sink.put_many(reps[cut:i + 1000], reps[min(i + 999, len(reps) - 1)]["time"])
            else:
                sink.put_many(reps[i:i + 1000], reps[min(i + 999, len(reps) - 1)]["time"])
        size = len(store._con().execute("SELECT state FROM map_checkpoint").fetchone()[0])
        log.info("the start without a checkpoint...")
        t0 = time.perf_counter()
        rebuilt = ClusterService()
        rebuilt.rebuild(store)
        t_full = time.perf_counter() - t0
        t0 = time.perf_counter()
        taken, state = store.load_checkpoint()
        restored = ClusterService.restore(state)
        n = restored.take_up(store)
        t_ck = time.perf_counter() - t0
        same = restored.features(kind=None) == live.features(kind=None)
        n_cl = len(state["arsca"]["clusters"])
    print(f"--- a city's store: {len(reps)} reports; the checkpoint holds {n_cl} clusters in "
          f"{size / 1024:.0f} KiB, {n} reports stored after it")
    print(f"baseline, every report replayed: {t_full:.2f} s")
    print(f"the checkpoint and the reports since: {t_ck:.2f} s ({t_full / t_ck:.0f}x faster); the same map as "
          f"the live one: {same}")
    print(f"(the full replay orders by report time, the live map by arrival: the same clusters? "
          f"{rebuilt.features(kind=None) == live.features(kind=None)})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
