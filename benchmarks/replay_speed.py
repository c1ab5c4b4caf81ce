"""Replay speed of the onboard pipeline: frames/s and × real time for a 2-minute drive.

Measures, in the same run: reading + decoding the candump log alone (the
baseline: python-can + cantools, no estimation; and reading alone, so the two
split), and the full replay with the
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
With ``--against REV`` it also compares this checkout with git revision REV on the
same log: each in its own process, the two alternating for ``--rounds`` rounds (a
slow spell of a shared machine then hits both), each replaying the drive three
times and keeping its least CPU time; it prints each round's pair and their ratio.
On a machine whose speed drifts by tens of percent over minutes this is the figure
that says whether a change made the replay faster.
Run: python benchmarks/replay_speed.py [--against REV [--rounds N]]
"""
from __future__ import annotations

import argparse
import cProfile
import dataclasses
import logging
import pstats
import subprocess
import sys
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


ROOT = Path(__file__).resolve().parent.parent

#: run in a child process: replay LOG three times with the checkout at ROOT; print the least CPU time
_ONE_CHECKOUT = '''
import logging, sys, time
root, log = sys.argv[1], sys.argv[2]
sys.path.insert(0, root)
import onboard
assert onboard.__file__.startswith(root), f"imported {onboard.__file__}, not from {root}"
from onboard.config import PipelineConfig
from onboard.replay_run import replay_file
from onboard.runtime.realtime import one_core
from onboard.vehicle import load_vehicle
logging.basicConfig(level=logging.ERROR)
v, cfg, best = load_vehicle(), PipelineConfig(), float("inf")
with one_core():
    for _ in range(3):
        t = time.process_time()
        replay_file(log, v, cfg)
        best = min(best, time.process_time() - t)
print(best)
'''


def cpu_seconds(root: Path, log: Path) -> float:
    """The least CPU time of three replays of ``log`` by the checkout at ``root`` (a child process)."""
    out = subprocess.run([sys.executable, "-c", _ONE_CHECKOUT, str(root), str(log)],
                         capture_output=True, text=True, cwd=tempfile.gettempdir())
    if out.returncode != 0:
        last = (out.stderr.strip().splitlines() or ["no output"])[-1]
        raise SystemExit(f"replay by the checkout at {root} failed: {last}")
    return float(out.stdout.split()[-1])


def compare(rev: str, log: Path, rounds: int) -> None:
    """This checkout against git revision ``rev`` on ``log``, alternating, ``rounds`` times."""
    with tempfile.TemporaryDirectory() as d:
        wt = Path(d) / "rev"
        try:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(wt), rev], check=True,
                           capture_output=True, text=True)
        except subprocess.CalledProcessError as e:
            raise SystemExit(f"--against {rev}: {e.stderr.strip()}") from None
        except FileNotFoundError:
            raise SystemExit("--against: needs git on the PATH and this checkout to be a git clone") from None
        try:
            ratios = []
            print(f"this checkout against {rev} (CPU seconds of one replay, least of 3, alternating):")
            for k in range(rounds):
                a = cpu_seconds(wt, log)
                b = cpu_seconds(ROOT, log)
                ratios.append(b / a)
                print(f"  round {k + 1}: {rev} {a:.3f} s, this checkout {b:.3f} s, ratio {b / a:.2f}")
            print(f"  median ratio {float(np.median(ratios)):.2f} (below 1: this checkout is faster)")
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(wt)], capture_output=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--against", metavar="REV", help="also compare with this git revision, alternating runs")
    ap.add_argument("--rounds", type=int, default=4, help="rounds of the comparison (default 4)")
    args = ap.parse_args()
    if args.rounds < 1:
        ap.error("--rounds: at least 1")
    logging.basicConfig(level=logging.WARNING)
    with one_core():          # as `v2c2v onboard replay` runs: BLAS on the calling thread only
        _main(args)


def _main(args: argparse.Namespace) -> None:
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

        def read_only() -> int:
            return sum(1 for _ in read_log(log))

        base = base_cpu = read_cpu = float("inf")
        for _ in range(5):
            t, p = time.perf_counter(), time.process_time()
            n = decode_only()
            base = min(base, time.perf_counter() - t)
            base_cpu = min(base_cpu, time.process_time() - p)
            p = time.process_time()
            read_only()
            read_cpu = min(read_cpu, time.process_time() - p)
        print(f"drive: 120 s, {n} frames")
        print(f"read + decode only (baseline): {base:.3f} s  {n / base:,.0f} frames/s  {120 / base:.0f}x real time; "
              f"CPU {base_cpu:.3f} s = {120 / base_cpu:.0f}x real time on one core")
        print(f"  of which reading the log (python-can) {read_cpu:.3f} s CPU = {read_cpu / n * 1e6:.1f} us a frame, "
              f"decoding (tracker, cantools) the other {max(base_cpu - read_cpu, 0.0):.3f} s")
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
        if args.against:
            compare(args.against, log, args.rounds)

if __name__ == "__main__":
    main()
