"""ARSCA side by side with river's DenStream and DBSTREAM on the same generated city stream.

The stream of benchmarks/arsca_city.py (1,500 anomalies, 30 days, ≈300k reports, GPS error 2–8 m,
false alarms, repairs, new anomalies).  Each algorithm sees every report once, in order; river's
algorithms take points in local metres, their decay matched to ARSCA's (2^(−0.2) per day at the
stream's reports per day).  Prints recall and precision of the final cluster centres (within 10 m
of an anomaly present at the end), median localisation error, and reports/s.

Run: python benchmarks/arsca_vs_river.py [--anomalies 1500 --days 30]   (needs: pip install river)
"""
from __future__ import annotations

import argparse
import math
import time
from types import SimpleNamespace

import numpy as np

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from arsca_city import core_speed, evaluate  # noqa: E402
from gateway.clustering.arsca import Arsca, ArscaConfig
from replay.sim.report_streams import DAY, T0, city_stream

R = 6_378_137.0


def centres_eval(centres_m, anomalies, last_day, lat0, lon0, radius=10.0):
    kx = R * math.pi / 180 * math.cos(math.radians(lat0))
    ky = R * math.pi / 180
    fake = SimpleNamespace(cfg=None)
    clusters = [SimpleNamespace(kind="m", cid=i, v=[lon0 + x / kx, lat0 + y / ky]) for i, (x, y) in enumerate(centres_m)]
    fake.snapshot = lambda: clusters
    return evaluate(fake, anomalies, last_day, radius)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--anomalies", type=int, default=1500)
    ap.add_argument("--days", type=int, default=30)
    args = ap.parse_args()
    from river import cluster
    reps, anomalies = city_stream(n_anomalies=args.anomalies, days=args.days, seed=11)
    lat0 = float(np.mean([r["lat"] for r in reps[:1000]]))
    lon0 = float(np.mean([r["lon"] for r in reps[:1000]]))
    kx = R * math.pi / 180 * math.cos(math.radians(lat0))
    ky = R * math.pi / 180
    pts = [{"x": (r["lon"] - lon0) * kx, "y": (r["lat"] - lat0) * ky} for r in reps]
    per_day = len(reps) / args.days
    print(f"stream: {len(reps):,} reports, {len(anomalies)} anomalies, {args.days} days ({per_day:,.0f} reports/day)")
    # ARSCA (default and faithful)
    for mode in ("robust", "faithful"):
        cfg = ArscaConfig(mode=mode)
        a = Arsca(cfg)
        cur = 1
        for r in reps:
            d = int((r["time"] - T0) // DAY) + 1
            if d > cur:
                a.end_of_day(cur)
                cur = d
            a.add(d, r["lon"], r["lat"], r["label"])
        a.end_of_day(cur)
        ev = evaluate(a, anomalies, cur)
        print(f"ARSCA {mode:9s} recall {ev['recall']:.3f} precision {ev['precision']:.3f} "
              f"median loc err {ev['median_loc_err_m']:.2f} m  {core_speed(reps, cfg):,.0f} reports/s")
    peers = {
        "river DenStream": cluster.DenStream(decaying_factor=0.2 / per_day * 100, beta=0.5, mu=8, epsilon=10.0,
                                             n_samples_init=2000, stream_speed=100),
        "river DBSTREAM": cluster.DBSTREAM(clustering_threshold=10.0, fading_factor=0.2 / per_day,
                                           cleanup_interval=per_day / 10, intersection_factor=0.3, minimum_weight=3.0),
    }
    for name, algo in peers.items():
        t = time.perf_counter()
        for p in pts:
            algo.learn_one(p)
        speed = len(pts) / (time.perf_counter() - t)
        algo.predict_one(pts[-1])            # materialise the macro-clusters
        cen = algo.centers
        cen = cen.values() if isinstance(cen, dict) else cen
        centres = [(c["x"], c["y"]) for c in cen]
        ev = centres_eval(centres, anomalies, args.days, lat0, lon0)
        print(f"{name:15s} recall {ev['recall']:.3f} precision {ev['precision']:.3f} median loc err "
              f"{ev['median_loc_err_m']:.2f} m  {speed:,.0f} reports/s  ({len(centres)} clusters)")


if __name__ == "__main__":
    main()
