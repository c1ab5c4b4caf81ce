"""CPU time of the simulator's full-car plant (replay/sim/plant.py): the closed form where the tyres
hold (``FullCarPlant.simulate``) against the step-by-step recursion it replaced
(``FullCarPlant.simulate_stepwise``, the baseline, run on the same roads in the same run), and the
largest difference between their suspension deflections.

The roads: 120 s drives at 1 kHz, classes A, B and C, one of them in town (the load transfer on),
their damping mode changing every 20 s.

Run: python benchmarks/plant_speed.py [--seeds 1,2,3,4]
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from onboard.vehicle import load_vehicle
from replay.sim.drive import DriveSpec, road_inputs
from replay.sim.plant import FullCarPlant
from replay.sim.urban import UrbanSpec


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", default="1,2,3,4", help="drive seeds (default 1,2,3,4)")
    args = ap.parse_args()
    try:
        seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    except ValueError:
        ap.error(f"--seeds: a comma list of integers, got {args.seeds!r}")
    if not seeds:
        ap.error("--seeds: at least one")
    v = load_vehicle(None)
    plant = FullCarPlant(v, 0.001)
    total = {"closed form": 0.0, "step by step": 0.0}
    warm = road_inputs(DriveSpec(duration_s=5, seed=0), v, np.random.default_rng(0))
    plant.simulate(warm.r, warm.rdot, 2)          # imports and first-call costs out of the timings
    for i, seed in enumerate(seeds):
        spec = DriveSpec(duration_s=120, seed=seed, road_class="ABC"[i % 3], urban=UrbanSpec() if i % 4 == 3 else None)
        ri = road_inputs(spec, v, np.random.default_rng(seed))
        n = len(ri.r)
        modes = (np.arange(n) // 20000) % v.n_modes
        t = time.process_time()
        out = plant.simulate(ri.r, ri.rdot, modes, ri.accel_xy)
        fast = time.process_time() - t
        t = time.process_time()
        X = plant.simulate_stepwise(ri.r, ri.rdot, modes, ri.accel_xy)
        slow = time.process_time() - t
        total["closed form"] += fast
        total["step by step"] += slow
        diff = np.abs(out.defl - (X[:, :3] @ plant.T.T - X[:, 3:7])).max()
        lifted = int((out.tyre_force + plant.static_load < 1e-9).any(axis=1).sum())
        print(f"seed {seed} class {spec.road_class}{' town' if spec.urban else ''}: {n} steps, "
              f"{lifted} with a tyre lifted; closed form {fast:.2f} s, step by step {slow:.2f} s "
              f"(ratio {slow / fast:.1f}); max deflection difference {diff:.1e} m")
    print(f"total: closed form {total['closed form']:.2f} s, step by step {total['step by step']:.2f} s, "
          f"{total['step by step'] / total['closed form']:.1f}x faster")


if __name__ == "__main__":
    main()
