"""Replay speed of the onboard pipeline: frames/s and × real time for a 2-minute drive.

Measures, in the same run: reading + decoding the candump log alone (the
baseline: python-can + cantools, no estimation), and the full replay with the
JDP estimator (default decision: learned), the JDP with Algorithm 3.1's
thresholds, and the Kalman filter.  Each replay is timed by the wall clock and
by the process's CPU time (what one core spends on it, less the time other
programs on a shared machine take the core away); rounds interleave the
pipelines and the best of five is kept.  Run: python benchmarks/replay_speed.py
"""
from __future__ import annotations

import dataclasses
import logging
import tempfile
import time
from pathlib import Path

from onboard.config import PipelineConfig
from onboard.replay_run import make_tracker, replay_file
from onboard.runtime.realtime import one_core
from onboard.vehicle import load_vehicle
from replay.logs import drive_frames, read_log, write_log
from replay.sim.drive import DriveSpec, simulate_drive


def main() -> None:
    logging.basicConfig(level=logging.WARNING)
    with one_core():          # as `v2c2v onboard replay` runs: BLAS on the calling thread only
        _main()


def _main() -> None:
    v = load_vehicle()
    with tempfile.TemporaryDirectory() as d:
        log = Path(d) / "drive.log"
        sim = simulate_drive(DriveSpec(duration_s=120.0, seed=5), v)
        write_log(drive_frames(sim), log)
        cfg = PipelineConfig()

        def decode_only() -> int:
            tracker = make_tracker(v, cfg)
            n = 0
            for m in read_log(log):
                tracker.update(m.timestamp, m.arbitration_id, m.data)
                n += 1
            return n

        base = base_cpu = float("inf")
        for _ in range(5):
            t, p = time.perf_counter(), time.process_time()
            n = decode_only()
            base = min(base, time.perf_counter() - t)
            base_cpu = min(base_cpu, time.process_time() - p)
        print(f"drive: 120 s, {n} frames")
        print(f"read + decode only (baseline): {base:.3f} s  {n / base:,.0f} frames/s  {120 / base:.0f}x real time; "
              f"CPU {base_cpu:.3f} s = {120 / base_cpu:.0f}x real time on one core")
        thresholds = dataclasses.replace(cfg, detector=dataclasses.replace(cfg.detector, decision="thresholds"))
        runs = (("JDP", cfg), ("JDP, thresholds", thresholds), ("KF", cfg.with_estimator("kf")))
        best = {name: float("inf") for name, _ in runs}
        cpu = {name: float("inf") for name, _ in runs}
        res = {}
        # rounds interleave the pipelines, so a burst of load on a shared machine hits all of them
        for _ in range(5):
            for name, c in runs:
                t, p = time.perf_counter(), time.process_time()
                res[name] = replay_file(log, v, c)
                best[name] = min(best[name], time.perf_counter() - t)
                cpu[name] = min(cpu[name], time.process_time() - p)
        for name, _ in runs:
            b = best[name]
            print(f"full replay, {name:15s}: {b:.3f} s  {res[name].frames / b:,.0f} frames/s  "
                  f"{res[name].duration_s / b:.0f}x real time  (ratio to baseline {b / base:.2f}; best of 5); "
                  f"CPU {cpu[name]:.3f} s = {res[name].duration_s / cpu[name]:.0f}x real time on one core")

if __name__ == "__main__":
    main()
