"""Replay speed of the onboard pipeline: frames/s and × real time for a 2-minute drive.

Measures, in the same run: reading + decoding the candump log alone (the
baseline: python-can + cantools, no estimation), and the full replay with the
JDP estimator (default decision: learned), the JDP with Algorithm 3.1's thresholds, and the Kalman filter.  Run: python benchmarks/replay_speed.py
"""
from __future__ import annotations

import dataclasses
import logging
import tempfile
import time
from pathlib import Path

from onboard.config import PipelineConfig
from onboard.replay_run import make_tracker, replay_file
from onboard.vehicle import load_vehicle
from replay.logs import drive_frames, read_log, write_log
from replay.sim.drive import DriveSpec, simulate_drive


def main() -> None:
    logging.basicConfig(level=logging.WARNING)
    v = load_vehicle()
    with tempfile.TemporaryDirectory() as d:
        log = Path(d) / "drive.log"
        sim = simulate_drive(DriveSpec(duration_s=120.0, seed=5), v)
        write_log(drive_frames(sim), log)
        cfg = PipelineConfig()
        t = time.perf_counter()
        tracker = make_tracker(v, cfg)
        n = 0
        for m in read_log(log):
            tracker.update(m.timestamp, m.arbitration_id, m.data)
            n += 1
        base = time.perf_counter() - t
        print(f"drive: 120 s, {n} frames")
        print(f"read + decode only (baseline): {base:.3f} s  {n / base:,.0f} frames/s  {120 / base:.0f}x real time")
        thresholds = dataclasses.replace(cfg, detector=dataclasses.replace(cfg.detector, decision="thresholds"))
        for name, c in (("JDP", cfg), ("JDP, thresholds", thresholds), ("KF", cfg.with_estimator("kf"))):
            best = float("inf")
            for _ in range(3):
                t = time.perf_counter()
                res = replay_file(log, v, c)
                best = min(best, time.perf_counter() - t)
            print(f"full replay, {name:15s}: {best:.3f} s  {res.frames / best:,.0f} frames/s  "
                  f"{res.duration_s / best:.0f}x real time  (ratio to baseline {best / base:.2f})")


if __name__ == "__main__":
    main()
