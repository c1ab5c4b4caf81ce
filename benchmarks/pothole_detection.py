"""Detection of small potholes by UKF mode confidence (thesis §2.4) against the sensor rate (§2.5:
the model-based detector needs high-bandwidth sensors). Random small potholes (length 0.15–0.35 m,
depth 0.05–0.10 m, rear edge −0.01…+0.03 m) crossed at 6–15 m/s by the multi-phase model; the
measurements v_x, a_z, ω are averaged over each sample period (the sensor's bandwidth) with
Gaussian noise (0.05 m/s, 0.5 m/s², 0.2 rad/s) at 100 Hz … 1 kHz; detection = the interval modes
run 1 → 2 → 3 → 1 within 0.15 s of the true crossing. The same number of flat-road runs counts
false alarms.

Run: python benchmarks/pothole_detection.py [--runs 30]
"""
from __future__ import annotations

import argparse
import logging
import time
from multiprocessing import Pool

import numpy as np
from tqdm import tqdm

from onboard.pothole.geometry import Pothole, geometry
from onboard.pothole.multiphase import WheelParams, simulate
from onboard.pothole.ukf import DetectorConfig, ModeConfidenceDetector, sensor_samples

RATES = (100, 200, 500, 1000)


def one(seed: int):
    rng = np.random.default_rng(seed)
    p = WheelParams()
    while True:
        pot = Pothole(0.0, float(rng.uniform(0.15, 0.35)), float(rng.uniform(0.05, 0.10)), float(rng.uniform(-0.01, 0.03)))
        if not geometry(pot, p.radius).large:
            break
    v = float(rng.uniform(6.0, 15.0))
    tr = simulate(pot, v, p, x_start=-0.6, t_end=0.6 / v + 0.25)
    flat = simulate(None, v, p, x_start=-0.6, t_end=0.6 / v + 0.25)
    t_cross = tr.switches[0][0] if tr.switches else None
    out = []
    for rate in RATES:
        cfg = DetectorConfig(rate_hz=rate)
        t, Y = sensor_samples(tr, rate, rng, cfg)
        t0 = time.perf_counter()
        res = ModeConfidenceDetector(p, v, cfg).run(t, Y)
        el = time.perf_counter() - t0
        hit = any(abs(a - t_cross) < 0.15 for a, _ in res.detections) if t_cross is not None else False
        tf, Yf = sensor_samples(flat, rate, rng, cfg)
        fa = len(ModeConfidenceDetector(p, v, cfg).run(tf, Yf).detections)
        out.append((rate, hit, fa, el / max(len(t), 1)))
    return out


def main() -> None:  # noqa: C901
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=30)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    with Pool(args.workers) as pool:
        rows = [r for rr in tqdm(pool.imap(one, range(args.runs)), total=args.runs, desc="potholes") for r in rr]
    print(f"\n{args.runs} small potholes and {args.runs} flat-road runs, per sensor rate:")
    print(f"{'rate':>8}{'detected':>12}{'false alarms':>14}{'ms per sample':>15}")
    for rate in RATES:
        sel = [r for r in rows if r[0] == rate]
        det = sum(r[1] for r in sel)
        fa = sum(r[2] for r in sel)
        print(f"{rate:>6} Hz{det:>8}/{len(sel):<3}{fa:>10}/{len(sel):<3}{1000 * np.mean([r[3] for r in sel]):>13.2f}")


if __name__ == "__main__":
    main()
