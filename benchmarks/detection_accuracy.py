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
import math
from collections import Counter, defaultdict

import numpy as np

from onboard.config import PipelineConfig
from onboard.replay_run import make_tracker, replay_frames
from onboard.vehicle import load_vehicle
from replay.logs import drive_frames
from replay.sim.drive import DriveSpec, simulate_drive

log = logging.getLogger("bench.detection")
EARTH_R = 6_378_137.0


def dist_m(lat1, lon1, lat2, lon2) -> float:
    dn = math.radians(lat2 - lat1) * EARTH_R
    de = math.radians(lon2 - lon1) * EARTH_R * math.cos(math.radians(lat1))
    return math.hypot(dn, de)


def score(truth: list[dict], reports: list[dict], match_m: float = 8.0) -> dict:
    """Greedy nearest matching of reports to true anomalies by position."""
    anomalies = [f for f in truth if f["anomaly"] and f["time"] is not None]
    used = set()
    tp = 0; correct = 0; errs = []
    per_class = defaultdict(lambda: [0, 0])
    for f in anomalies:
        per_class[f["kind"]][1] += 1
        best, bd = None, match_m
        for i, r in enumerate(reports):
            if i in used:
                continue
            d = dist_m(f["lat"], f["lon"], r["lat"], r["lon"])
            if d < bd:
                best, bd = i, d
        if best is not None:
            used.add(best)
            tp += 1
            per_class[f["kind"]][0] += 1
            errs.append(bd)
            correct += reports[best]["label"] == f["kind"]
    fp = len(reports) - len(used)
    return {"tp": tp, "fp": fp, "n_true": len(anomalies), "correct": correct, "errs": errs, "per_class": per_class}


def merge(a: dict, b: dict) -> dict:
    if not a:
        return b
    out = {k: a[k] + b[k] for k in ("tp", "fp", "n_true", "correct", "errs")}
    pc = defaultdict(lambda: [0, 0])
    for src in (a["per_class"], b["per_class"]):
        for k, (h, n) in src.items():
            pc[k][0] += h; pc[k][1] += n
    out["per_class"] = pc
    return out


def fmt(name: str, s: dict) -> str:
    rec = s["tp"] / max(s["n_true"], 1)
    prec = s["tp"] / max(s["tp"] + s["fp"], 1)
    lab = s["correct"] / max(s["tp"], 1)
    med = float(np.median(s["errs"])) if s["errs"] else float("nan")
    pcs = " ".join(f"{k.replace('_pothole', '').replace('large', 'L').replace('small', 'S')}={h / max(n, 1):.2f}"
                   for k, (h, n) in sorted(s["per_class"].items()))
    return (f"{name:28s} recall {rec:.3f}  precision {prec:.3f}  label acc {lab:.3f}  "
            f"median loc err {med:.2f} m  (tp {s['tp']}, fp {s['fp']}, true {s['n_true']})\n{'':28s} per class: {pcs}")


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
        for spec in suite(args.drives, args.duration):
            plant = plant_for(v, off, spec.seed)
            r = simulate_drive(spec, plant, v)
            frames = drive_frames(r)
            for kind in args.estimators.split(","):
                cfg = PipelineConfig().with_estimator(kind)
                res = replay_frames(frames, v, cfg, make_tracker(v, cfg))
                totals[kind] = merge(totals.get(kind, {}), score(r.truth_features, [x.to_dict() for x in res.reports]))
            totals["baseline dq/dt"] = merge(totals.get("baseline dq/dt", {}),
                                             score(r.truth_features, deflection_rate_baseline(r, 0.25)))
        print(f"--- plant {'nominal' if not off else f'~{off:.0%} off the vehicle file'}, {args.drives} drives x {args.duration:.0f} s")
        for name, s in totals.items():
            print(fmt(name, s))


if __name__ == "__main__":
    main()
