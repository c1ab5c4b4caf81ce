"""Calibrate Algorithm 3.1's thresholds (and the observer's γ) on simulated drives.

The estimator's x̂ does not depend on the detector, so each training drive is
replayed once and its x̂ trace cached; for every γ the observer is re-run on
the cache, and for every parameter set only the detector runs.  A random
search maximises recall × label accuracy subject to precision ≥ --min-precision
on the training drives (seeds disjoint from benchmarks/detection_accuracy.py).
Prints the best parameter sets; put the winner in onboard/detection/algorithm31.py
and onboard/defaults/pipeline.toml and re-run the benchmark on its own suite.

Run: python benchmarks/calibrate_detector.py [--drives 8] [--samples 200]
"""
from __future__ import annotations

import argparse
import dataclasses
import logging
import time

import numpy as np

from onboard.config import PipelineConfig
from onboard.detection.algorithm31 import AnomalyDetector, DetectorConfig
from onboard.estimation import InputObserver
from onboard.replay_run import make_tracker, replay_frames
from onboard.vehicle import load_vehicle
from replay.logs import drive_frames
from replay.sim.drive import DriveSpec, simulate_drive

log = logging.getLogger("calibrate")
SPEEDS = (5.0, 10.0, 15.0, 20.0, 25.0)


def training_suite(n: int, duration: float, off: float, v):
    rng = np.random.default_rng(12345)
    for k in range(n):
        plant = v
        if off and k % 2:
            f = lambda: 1 + off * rng.choice([-1.0, 1.0]) * rng.uniform(0.75, 1.25)
            plant = v.scaled(sprung_mass_kg=f(), spring_rate_n_per_m=f(), damping_modes_ns_per_m=f(),
                             roll_inertia_kgm2=f(), tire_stiffness_n_per_m=f(), unsprung_mass_kg=f())
        yield DriveSpec(duration_s=duration, seed=500 + k, speed_range_mps=(5, 25),
                        road_class="ABCAB"[k % 5]), plant


def detector_trace(sim, res, warmup_s: float) -> dict:
    """What the detector sees per tick of a replay kept with traces (time, odometer from the
    speed signal, speed, x̂, ŵ), and the true anomalies as (odometer, kind)."""
    t = res.traces["t"]
    speed = np.interp(t, sim.t, sim.signals["VehicleSpeed"])
    s = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(t))])
    truth = [(float(np.interp(f["time"], t, s)), f["kind"]) for f in sim.truth_features
             if f["anomaly"] and f["time"] is not None]
    return {"t": t, "s": s, "v": speed, "x": res.traces["x"], "w": res.traces["w"], "truth": truth,
            "start": int(np.searchsorted(t, t[0] + warmup_s))}


def evaluate_detail(cfg: DetectorConfig, drives, wheelbase: float, match_m: float = 6.0) -> dict:
    """Run the detector alone over cached traces; score by odometer (greedy nearest within match_m).

    Returns tp, fp, n_true, correct and per_class {kind: [found, total]}.
    """
    tp = fp = n_true = correct = 0
    per_class: dict[str, list[int]] = {}
    for d in drives:
        det = AnomalyDetector(cfg, wheelbase)
        t, s, v, w = d["t"], d["s"], d["v"], d["w"]
        dets = []
        for k in range(d["start"], len(t)):
            dets += det.step(t[k], s[k], v[k], w[k, 0], w[k, 1])
        dets += det.flush()
        n_true += len(d["truth"])
        used = set()
        for x_true, kind in d["truth"]:
            pc = per_class.setdefault(kind, [0, 0])
            pc[1] += 1
            best, bd = None, match_m
            for i, dd in enumerate(dets):
                if i not in used and abs(dd.s_onset - x_true) < bd:
                    best, bd = i, abs(dd.s_onset - x_true)
            if best is not None:
                used.add(best)
                tp += 1
                pc[0] += 1
                correct += dets[best].label == kind
        fp += len(dets) - len(used)
    return {"tp": tp, "fp": fp, "n_true": n_true, "correct": correct, "per_class": per_class}


def evaluate(cfg: DetectorConfig, drives, wheelbase: float, match_m: float = 6.0) -> tuple[float, float, float]:
    """(recall, precision, label accuracy) of :func:`evaluate_detail`."""
    r = evaluate_detail(cfg, drives, wheelbase, match_m)
    return r["tp"] / max(r["n_true"], 1), r["tp"] / max(r["tp"] + r["fp"], 1), r["correct"] / max(r["tp"], 1)


def sample_config(base: DetectorConfig, rng: np.random.Generator, scale: float = 1.0) -> DetectorConfig | None:
    """One random parameter set of the search (speed tables linear in speed; None if invalid)."""
    th2_lo, th2_hi = rng.uniform(0.04, 0.22) * scale, rng.uniform(0.06, 0.3) * scale
    th1_lo, th1_hi = rng.uniform(0.3, 0.8) * scale, rng.uniform(0.2, 0.6) * scale
    th2 = tuple(float(np.interp(x, (5, 25), (th2_lo, th2_hi))) for x in SPEEDS)
    th1 = tuple(max(float(np.interp(x, (5, 25), (th1_lo, th1_hi))), b * 1.3) for x, b in zip(SPEEDS, th2))
    try:
        return dataclasses.replace(base, th1_mps=th1, th2_mps=th2, th_perc=float(rng.uniform(0.15, 0.6)),
                                   roughness_k=float(rng.uniform(2.0, 5.0)))
    except Exception:
        return None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--drives", type=int, default=8)
    ap.add_argument("--duration", type=float, default=90.0)
    ap.add_argument("--samples", type=int, default=150)
    ap.add_argument("--gammas", default="40,60,90,130")
    ap.add_argument("--off", type=float, default=0.2)
    ap.add_argument("--min-precision", type=float, default=0.96)
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    logging.getLogger("onboard").setLevel(logging.ERROR)
    v = load_vehicle()
    base = PipelineConfig()
    caches = []
    for spec, plant in training_suite(args.drives, args.duration, args.off, v):
        sim = simulate_drive(spec, plant, v)
        res = replay_frames(drive_frames(sim), v, base, make_tracker(v, base), keep_traces=True)
        caches.append(detector_trace(sim, res, base.runtime.warmup_s))
        truth = caches[-1]["truth"]
        log.info("cached drive %d (%s, %d anomalies)", spec.seed, spec.road_class, len(truth))
    rng = np.random.default_rng(7)
    results = []
    t0 = time.perf_counter()
    for gamma in [float(g) for g in args.gammas.split(",")]:
        for d in caches:
            obs = InputObserver(v, gamma, base.runtime.period_s)
            w = np.empty((len(d["t"]), 2))
            for k, x in enumerate(d["x"]):
                w[k] = obs.step(x, v.default_mode) if np.all(np.isfinite(x)) else 0.0
            d["w"] = w
        scale = gamma / (gamma + 60.0) * 2.0     # peaks grow with the observer bandwidth
        for _ in range(args.samples):
            cfg = sample_config(base.detector, rng, scale)
            if cfg is None:
                continue
            rec, prec, lab = evaluate(cfg, caches, v.wheelbase_m)
            obj = rec * lab if prec >= args.min_precision else rec * lab - 5 * (args.min_precision - prec)
            results.append((obj, gamma, rec, prec, lab, cfg))
        best = max((r for r in results if r[1] == gamma), key=lambda r: r[0])
        log.info("gamma %.0f: best obj %.3f recall %.3f precision %.3f label %.3f  (%.0f s)", gamma, *best[:1],
                 *best[2:5], time.perf_counter() - t0)
    results.sort(key=lambda r: -r[0])
    for obj, gamma, rec, prec, lab, cfg in results[:5]:
        print(f"obj {obj:.3f} gamma {gamma:.0f} recall {rec:.3f} precision {prec:.3f} label {lab:.3f}\n"
              f"   th1 {[round(x, 3) for x in cfg.th1_mps]} th2 {[round(x, 3) for x in cfg.th2_mps]} "
              f"th_perc {cfg.th_perc:.2f} roughness_k {cfg.roughness_k:.2f}")


if __name__ == "__main__":
    main()
