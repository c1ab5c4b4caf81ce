"""Time per mode-selection request: 5 modes, a 30 s horizon with a rough crowdsourced preview and
two potholes (the thesis counts 1,425,000 RK4 steps for that), exact method warm (the per-vehicle
model matrices cached, as a service keeps them) and cold, and requests/s on one core; RK4 at the
preview step measured in the same run as the baseline.

Run: python benchmarks/modes_cost.py
"""
from __future__ import annotations

import time

import numpy as np

from gateway.modes.cost import CostProblem, Pothole, _mode_mats, cost_exact, cost_rk4, select_mode
from gateway.modes.quartercar import pothole_reset
from gateway.modes.scenario import THESIS_QC


def problem(seed: int) -> CostProblem:
    dt, T = 0.01, 30.0
    t = np.arange(int(T / dt) + 1) * dt
    rng = np.random.default_rng(seed)
    r = np.convolve(rng.normal(0, 0.05, len(t)), np.ones(5) / 5, "same")
    J = tuple(pothole_reset(THESIS_QC, 0.3, 0.05, 15.0))
    return CostProblem(THESIS_QC, 1e6, 1e3, T, dt, r, 0.0075,
                       potholes=(Pothole(float(rng.uniform(2, 12)), J, 0.7), Pothole(float(rng.uniform(15, 28)), J, 0.9)))


def main() -> None:
    probs = [problem(s) for s in range(200)]
    _mode_mats.cache_clear()
    t = time.perf_counter(); select_mode(probs[0]); cold = time.perf_counter() - t
    times = []
    for p in probs:
        t = time.perf_counter()
        select_mode(p)
        times.append(time.perf_counter() - t)
    warm = float(np.median(times))
    p99 = float(np.percentile(times, 99))
    t = time.perf_counter()
    for m in range(5):
        cost_rk4(probs[0], m)
    rk4 = time.perf_counter() - t
    ex = [cost_exact(probs[0], m) for m in range(5)]
    rk = [cost_rk4(probs[0], m, h=0.0025) for m in range(5)]
    print("request: 5 modes, 30 s horizon (3,000 preview steps), 2 potholes with hit probabilities")
    print(f"  exact, warm (model matrices cached): p50 {warm * 1000:.2f} ms, p99 {p99 * 1000:.2f} ms per request "
          f"over {len(times)} requests  -> {len(times) / sum(times):,.0f} requests/s per core")
    print(f"  exact, cold (first request of a vehicle model): {cold * 1000:.2f} ms")
    print(f"  RK4 backward equations at 0.01 s (baseline): {rk4 * 1000:.0f} ms  (ratio to exact p50: {rk4 / warm:.0f}x)")
    print(f"  agreement exact vs RK4 at 0.0025 s: max rel diff {max(abs(a - b) / a for a, b in zip(ex, rk)):.1e}")


if __name__ == "__main__":
    main()
