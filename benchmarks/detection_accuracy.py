"""Detection accuracy over a fixed suite of simulated drives (issue: onboard pipeline).

For each drive of the suite (ISO 8608 roads A–C, speeds 5–25 m/s, potholes of
both sizes on both sides, speed bumps, road joints, and the confounders
sunk manhole covers and rough patches; sensor bias and noise, GPS error and
outages) the log goes through the DBC and the full replay pipeline.  A report
matches a true anomaly when it lies within ``--match-m`` of it (by true
front-axle time, converted to distance).  Prints recall, precision, label
accuracy, median localisation error, per-class recall, for JDP and KF, at
nominal plant parameters and with the plant off the vehicle file; and, as a
baseline measured in the same run, a plain threshold on the deflection rate.

Run: python benchmarks/detection_accuracy.py [--drives 8] [--off 0.2]
"""
from __future__ import annotations

import argparse
import logging
from collections import Counter, defaultdict

import numpy as np

from onboard.config import PipelineConfig
from onboard.replay_run import make_tracker, replay_frames
from onboard.vehicle import load_vehicle
from replay.logs import drive_frames
from replay.sim.drive import DriveSpec, simulate_drive
from replay.sim.scoring import fmt, merge, score

log = logging.getLogger("bench.detection")


def suite(n: int, duration: float):
    for seed in range(n):
        yield DriveSpec(duration_s=duration, seed=100 + seed, speed_range_mps=(5, 25),
                        road_class=["A", "B", "C"][seed % 3])


def plant_for(v, off: float, seed: int):
    if not off:
        return v
    rng = np.random.default_rng(seed)
    f = lambda: 1 + off * rng.choice([-1.0, 1.0]) * rng.uniform(0.75, 1.25)
    return v.scaled(sprung_mass_kg=f(), spring_rate_n_per_m=f(), damping_modes_ns_per_m=f(),
                    roll_inertia_kgm2=f(), tire_stiffness_n_per_m=f(), unsprung_mass_kg=f())


def deflection_rate_baseline(r, th: float) -> list[dict]:
    """A simple threshold on |dq/dt| of the front-left deflection (no model)."""
    q = r.signals["SuspDeflFL"]
    dq = np.abs(np.gradient(q, 0.01))
    out, last = [], -1e9
    lat = np.interp(r.t, r.gps_t[r.gps["GpsFixValid"] > 0], r.gps["GpsLatitude"][r.gps["GpsFixValid"] > 0])
    lon = np.interp(r.t, r.gps_t[r.gps["GpsFixValid"] > 0], r.gps["GpsLongitude"][r.gps["GpsFixValid"] > 0])
    for k in np.nonzero(dq > th)[0]:
        if r.t[k] - last > 0.6:
            out.append({"lat": lat[k], "lon": lon[k], "label": "small_pothole_left"})
            last = r.t[k]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--drives", type=int, default=8)
    ap.add_argument("--duration", type=float, default=120.0)
    ap.add_argument("--off", type=float, default=0.2, help="plant off the file by about this fraction")
    ap.add_argument("--estimators", default="jdp,kf")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    v = load_vehicle()
    for off in (0.0, args.off):
        totals: dict[str, dict] = {}
        by_class: dict[str, dict] = {}
        for spec in suite(args.drives, args.duration):
            plant = plant_for(v, off, spec.seed)
            r = simulate_drive(spec, plant, v)
            frames = drive_frames(r)
            for kind in args.estimators.split(","):
                cfg = PipelineConfig().with_estimator(kind)
                res = replay_frames(frames, v, cfg, make_tracker(v, cfg))
                sc = score(r.truth_features, [x.to_dict() for x in res.reports])
                totals[kind] = merge(totals.get(kind, {}), sc)
                if kind == "jdp":
                    key = f"jdp, road class {spec.road_class}"
                    by_class[key] = merge(by_class.get(key, {}), sc)
            totals["baseline dq/dt"] = merge(totals.get("baseline dq/dt", {}),
                                             score(r.truth_features, deflection_rate_baseline(r, 0.25)))
        print(f"--- plant {'nominal' if not off else f'~{off:.0%} off the vehicle file'}, {args.drives} drives x {args.duration:.0f} s")
        for name, s in {**totals, **dict(sorted(by_class.items()))}.items():
            print(fmt(name, s))


if __name__ == "__main__":
    main()
