"""Replay speed of the onboard pipeline: frames/s and × real time for a 2-minute drive.

Measures, in the same run: reading + decoding the candump log alone (the
baseline: python-can + cantools, no estimation), and the full replay with the
JDP estimator (default decision: learned), the JDP with Algorithm 3.1's
thresholds, and the Kalman filter.  Each replay is timed by the wall clock and
by the process's CPU time (what one core spends on it, less the time other
programs on a shared machine take the core away); rounds interleave the
pipelines and the best of five is kept.  Then one more replay of the default
pipeline under cProfile says where its time goes: reading the log (python-can),
decoding (cantools, the signal tracker), the estimators, the learned decision
(its window features, template scores and trees) and the rest (the tick loop,
reports, roughness).  The profiler adds a cost to every Python call, so it
overstates the parts made of many small calls (reading, decoding) against those
spent inside numpy (the decision): its shares are a map, not a measurement.
The template scores are then timed alone, without the profiler: the learned
decision's bank over as many windows of the same drive as the replay judged.
Run: python benchmarks/replay_speed.py
"""
from __future__ import annotations

import cProfile
import dataclasses
import logging
import pstats
import tempfile
import time
from pathlib import Path

import numpy as np

from onboard.config import PipelineConfig
from onboard.detection.select import make_detector
from onboard.replay_run import make_tracker, replay_file
from onboard.runtime.realtime import one_core
from onboard.vehicle import load_vehicle
from replay.logs import drive_frames, read_log, write_log
from replay.sim.drive import DriveSpec, simulate_drive


#: the breakdown's parts: (label, [(file suffix, function)]) whose cumulative times are summed
PARTS = (
    ("read the log (python-can)", [("replay/logs.py", "read_log")]),
    ("decode (tracker, cantools)", [("onboard/signals.py", "update")]),
    ("snapshots", [("onboard/signals.py", "snapshot")]),
    ("estimators (JDP, observer)", [("onboard/estimation/jdp.py", "step"), ("onboard/estimation/observer.py", "step")]),
    ("decision: window features", [("onboard/detection/window.py", "window_features")]),
    ("decision: template scores", [("onboard/detection/templates.py", "features")]),
    ("decision: trees", [("onboard/detection/trees.py", "probability"), ("onboard/detection/trees.py", "probabilities")]),
    ("roughness", [("onboard/detection/roughness.py", "step")]),
)


def breakdown(run) -> list[tuple[str, float, int]]:
    """(part, share of the run's time, calls) of one ``run()`` under cProfile, per :data:`PARTS`, and the rest."""
    pr = cProfile.Profile()
    pr.enable()
    run()
    pr.disable()
    st = pstats.Stats(pr).stats            # (file, line, function) -> (cc, nc, tottime, cumtime, callers)
    total = sum(tt for _, _, tt, _, _ in st.values())
    out, used = [], 0.0
    for label, funcs in PARTS:
        ct = sum(v[3] for (f, _, fn), v in st.items() if (fn and any(f.endswith(suf) and fn == name for suf, name in funcs)))
        n = sum(v[1] for (f, _, fn), v in st.items() if any(f.endswith(suf) and fn == name for suf, name in funcs))
        out.append((label, ct / total, n))
        used += ct
    out.append(("the rest (tick loop, reports, ...)", max(total - used, 0.0) / total, 0))
    return out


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
        print("where the JDP replay's time goes (cProfile, one run; it overstates many-small-call parts):")
        parts = breakdown(lambda: replay_file(log, v, cfg))
        for label, share, n in parts:
            print(f"  {label:36s} {share:6.1%}" + (f"  ({n:,} calls)" if n else ""))
        judged = dict((label, n) for label, _, n in parts)["decision: template scores"]
        det = make_detector(cfg.detector, v, "jdp")
        if getattr(det, "bank", None) is not None and judged:
            from replay.sim.template_bank import pipeline_rows
            t_rows, ch = pipeline_rows(sim, v, det.channels)
            ks = np.linspace(300, len(t_rows) - 300, judged).astype(int)
            cols = det.layout.defl_columns
            alone = float("inf")
            for _ in range(5):
                t0 = time.perf_counter()
                for k in ks:
                    det.bank.features(t_rows, ch, cols, int(k), 15.0)
                alone = min(alone, time.perf_counter() - t0)
            b = best["JDP"]
            print(f"template scores alone: {judged} windows x {alone / judged * 1e6:.0f} us = {alone * 1e3:.0f} ms, "
                  f"{alone / b:.1%} of the JDP replay ({det.bank.filters.shape[1]} templates, "
                  f"{len(det.channels)} channels; best of 5)")

if __name__ == "__main__":
    main()
