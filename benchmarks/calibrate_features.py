"""Peak |v̂| at each simulated road feature, by kind and speed (calibration of Algorithm 3.1).

Prints, for every feature kind and speed band, quantiles of the larger and
smaller side's peak estimated road velocity and of the background (ŵ away
from features).  Run: python benchmarks/calibrate_features.py [--drives N]
"""
from __future__ import annotations

import argparse
import logging
from collections import defaultdict

import numpy as np

from onboard.config import PipelineConfig
from onboard.replay_run import make_tracker, replay_frames
from onboard.vehicle import load_vehicle
from replay.logs import drive_frames
from replay.sim.drive import DriveSpec, simulate_drive

log = logging.getLogger("calibrate")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--drives", type=int, default=6)
    ap.add_argument("--duration", type=float, default=120.0)
    ap.add_argument("--estimator", default="jdp")
    ap.add_argument("--off", type=float, default=0.0, help="plant parameters off the file by this fraction")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    v = load_vehicle()
    cfg = PipelineConfig().with_estimator(args.estimator)
    rows = defaultdict(list)
    bg = defaultdict(list)
    for seed in range(args.drives):
        rng = np.random.default_rng(1000 + seed)
        plant = v
        if args.off:
            f = lambda: 1 + args.off * rng.choice([-1, 1])
            plant = v.scaled(sprung_mass_kg=f(), spring_rate_n_per_m=f(), damping_modes_ns_per_m=f(),
                             roll_inertia_kgm2=f(), tire_stiffness_n_per_m=f())
        r = simulate_drive(DriveSpec(duration_s=args.duration, seed=seed, speed_range_mps=(5, 25),
                                     road_class=["A", "B", "C"][seed % 3]), plant, v)
        res = replay_frames(drive_frames(r), v, cfg, make_tracker(v, cfg), keep_traces=True)
        t = res.traces["t"]; w = np.abs(res.traces["w"])
        mask = np.ones(len(t), bool)
        for f in r.truth_features:
            if f["time"] is None:
                continue
            sel = (t >= f["time"] - 0.1) & (t <= f["time"] + 0.6 + f["length_m"] / max(f["speed_mps"], 1))
            mask &= ~((t >= f["time"] - 0.5) & (t <= f["time"] + 1.5 + (f["length_m"] + 3.0) / max(f["speed_mps"], 1)))
            if not sel.any():
                continue
            pk = np.nanmax(w[sel], axis=0)
            band = int(f["speed_mps"] // 5) * 5
            rows[(f["kind"].replace("_left", "").replace("_right", ""), band)].append((pk.max(), pk.min()))
        speed = np.interp(t, r.t, r.signals["VehicleSpeed"])
        for band in range(5, 30, 5):
            sel = mask & (speed >= band) & (speed < band + 5) & np.isfinite(w[:, 0])
            if sel.any():
                bg[(r.road.features and ["A", "B", "C"][seed % 3], band)].append(np.percentile(w[sel].max(axis=1), 99.9))
        log.info("drive %d done", seed)
    print(f"{'kind':16s} {'v':>3s} {'n':>3s}  big side p10/p50/p90        small side p50   ratio p90")
    for key in sorted(rows):
        a = np.array(rows[key])
        ratio = np.abs(a[:, 0] - a[:, 1]) / np.maximum(a[:, 1], 1e-9)
        print(f"{key[0]:16s} {key[1]:3d} {len(a):3d}  {np.percentile(a[:, 0], 10):.3f} {np.median(a[:, 0]):.3f} "
              f"{np.percentile(a[:, 0], 90):.3f}   {np.median(a[:, 1]):.3f}   {np.percentile(ratio, 90):.2f} / p10 {np.percentile(ratio, 10):.2f}")
    print("background p99.9 of max(|v̂1|,|v̂2|) by road class, speed band:")
    for key in sorted(bg):
        print("  ", key, np.round(np.median(bg[key]), 3))


if __name__ == "__main__":
    main()
