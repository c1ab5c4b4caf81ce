"""How the JDP's (re)start settles (``estimator.settle_s``; docs/estimation.md, "A settled start").

Restarts the estimator 20 s into simulated drives at 20 m/s and prints the heave-velocity error
against the simulator's truth 2–7 s, 7–15 s and 15–30 s after the restart, for the settled start
(the default, 2 s), a 1 s window and the start from zero (``settle_s = 0``), next to the estimator
that ran from the drive's start. Then the cost of the tick that ends the settling window (the
window re-run, and the observer's second pass) against a median tick.

Run: python benchmarks/estimator_start.py [--seeds 5,6,7,8]
"""
from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
import time

import numpy as np

from onboard.estimation import InputObserver, make_estimator
from onboard.estimation.base import EstimatorConfig
from onboard.vehicle import load_vehicle
from replay.sim.drive import DriveSpec, simulate_drive

log = logging.getLogger("benchmarks.estimator_start")
T = 0.01
SPANS = ((200, 700), (700, 1500), (1500, 3000))      # ticks after the restart: 2–7 s, 7–15 s, 15–30 s


def run(v, cfg: EstimatorConfig, Y: np.ndarray, mode: int) -> np.ndarray:
    """ż estimates per tick (the observer runs beside, as in the pipeline, for the tick costs)."""
    est = make_estimator(v, cfg, T)
    obs = InputObserver(v, 60.0, T, known_inputs=bool(cfg.force_walk))
    out = np.empty(len(Y))
    for k, y in enumerate(Y):
        x = est.step(y, mode)
        rerun = est.take_rerun()
        if rerun:
            obs.reset()
            for xr, mr, _, fr in rerun[:-1]:
                obs.step(xr, mr, fr)
        obs.step(x, mode, est.force)
        out[k] = x[2]
    return out


def tick_costs(v) -> tuple[float, float]:
    """(the settling tick's ms, the median tick's ms) on a still car, best of five starts."""
    y = np.array([0.001, 0.1, 0.001])
    best_settle, medians = np.inf, []
    for _ in range(5):
        est = make_estimator(v, EstimatorConfig(), T)
        obs = InputObserver(v, 60.0, T, known_inputs=True)
        ts = []
        for _k in range(400):
            t0 = time.perf_counter()
            x = est.step(y, 2)
            rerun = est.take_rerun()
            if rerun:
                obs.reset()
                for xr, mr, _, fr in rerun[:-1]:
                    obs.step(xr, mr, fr)
            obs.step(x, 2, est.force)
            ts.append(time.perf_counter() - t0)
        n = int(round(EstimatorConfig().settle_s / T)) - 1
        best_settle = min(best_settle, ts[n] * 1e3)
        medians.append(float(np.median(ts)) * 1e3)
    return best_settle, float(np.median(medians))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", default="5,6,7,8", help="drive seeds (road classes C, B, C, C in turn)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stdout)
    try:
        seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    except ValueError:
        ap.error(f"--seeds: a comma list of integers, got {args.seeds!r}")
    if not seeds:
        ap.error("--seeds: at least one")
    v = load_vehicle()
    variants = {"settled (2 s, default)": EstimatorConfig(), "settled, 1 s window": EstimatorConfig(settle_s=1.0),
                "from zero (settle_s 0)": EstimatorConfig(settle_s=0.0)}
    k0 = 2000
    log.info("heave-velocity RMS error (m/s) after a restart 20 s into the drive, at 2-7 / 7-15 / 15-30 s:")
    for i, seed in enumerate(seeds):
        cls = "CBCC"[i % 4]
        r = simulate_drive(DriveSpec(duration_s=k0 * T + 32.0, seed=seed, road_class=cls, speed_mps=20.0), v)
        outputs = make_estimator(v, EstimatorConfig(), T).outputs
        Y = np.column_stack([r.signals[o] for o in outputs])
        truth = r.truth_traces["zdot_front"]
        running = run(v, EstimatorConfig(), Y, r.mode)[k0:]

        def errs(z: np.ndarray) -> str:
            return " / ".join(f"{np.sqrt(np.mean((z[a:b] - truth[k0 + a:k0 + b]) ** 2)):.3f}" for a, b in SPANS)
        log.info("seed %d, class %s:", seed, cls)
        log.info("  %-26s %s", "running since the start", errs(running))
        for name, cfg in variants.items():
            log.info("  %-26s %s", name, errs(run(v, cfg, Y[k0:], r.mode)))
    settle_ms, median_ms = tick_costs(v)
    log.info("the tick ending the settling window: %.2f ms (best of 5), a median tick %.3f ms (ratio %.0f)",
             settle_ms, median_ms, settle_ms / median_ms)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
