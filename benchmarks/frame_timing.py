"""Detection when a log's frames come at other phases of the 10 ms slot, drift, get lost or were sampled late.

The simulator sends its periodic messages within the first millisecond of each
10 ms slot (``replay.logs.PHASE``), one after the other.  Another producer, or a
real car whose ECUs keep their own clocks, may spread them over the slot.  A
replay ticks on a fixed grid and each tick takes the latest frame of every
message; when a message's frames fall on the tick phase, their timing jitter puts
them now before a tick, now after it, and the tick sees a sample twice, then
skips one (the tracker counts such ticks: ``tick_aliasing``).  This benchmark
replays the same drives with the message phases moved (the frames and their
content unchanged, only the timestamps shifted) and prints recall, precision and
the ticks that saw a message twice or not at all, for each variant:

* as simulated;
* ``SuspensionDeflection`` 4.6 ms later;
* ``BodyMotion`` 5.2 ms later (onto the half-period after the first frame, where
  a grid anchored on the first frame ticks);
* the four 100 Hz messages spread over the slot (0, 2.5, 5, 7.5 ms);
* every 100 Hz message but the first 4.4–4.8 ms later;
* ``BodyMotion`` from a clock 100 ppm slow (its phase drifts 12 ms over a 120 s drive, so it crosses
  the tick phase once or twice; the replay follows it);
* 1 % and 0.1 % of the 100 Hz frames lost (each tick that misses one holds the last sample);
* every frame lost for 40 ms, and for 200 ms, at 12 random times a drive (a logger's or a gateway's
  hiccup: detection pauses once the signals are 3 periods stale);
* timestamps rounded to 3 and to 2 decimals (real candump files vary);
* the deflections *sampled* 2.5 and 5 ms after the body sensors, their message sent as much later
  (a suspension ECU of its own: the drive simulated again with ``DriveSpec.defl_delay_s``, so the
  samples differ, as they would on such a car; the decision was trained on sensors sampled together).

Run: python benchmarks/frame_timing.py [--drives 6] [--off 0.2]
"""
from __future__ import annotations

import argparse
import copy
import dataclasses
import logging
import sys
from pathlib import Path
from typing import Callable

import can
import cantools
import numpy as np
from tqdm import tqdm

from dbc import DBC_PATH
from onboard.config import PipelineConfig
from onboard.replay_run import make_tracker, replay_frames
from onboard.runtime.realtime import one_core
from onboard.vehicle import load_vehicle
from replay.logs import drive_frames
from replay.sim.drive import simulate_drive
from replay.sim.scoring import fmt, merge, score

sys.path.insert(0, str(Path(__file__).resolve().parent))
from detection_accuracy import plant_for, suite  # noqa: E402


#: the simulator's 100 Hz messages
FAST = {"BodyMotion", "VehicleMotion", "SuspensionDeflection", "WheelSpeeds"}


def shifted(frames: list[can.Message], ids: dict[int, str], shifts: dict[str, float]) -> list[can.Message]:
    """The frames with those of the named messages sent ``shifts[name]`` seconds later, in time order."""
    out = []
    for m in frames:
        dt = shifts.get(ids.get(m.arbitration_id, ""), 0.0)
        if dt:
            m = copy.copy(m)
            m.timestamp += dt
        out.append(m)
    out.sort(key=lambda m: m.timestamp)
    return out


def drifting(frames: list[can.Message], ids: dict[int, str], name: str, ppm: float) -> list[can.Message]:
    """The frames with those of message ``name`` from a clock ``ppm`` parts per million slow: their
    timestamps fall behind by ``ppm·1e-6`` of the time since the first frame, in time order."""
    t0 = frames[0].timestamp
    out = []
    for m in frames:
        if ids.get(m.arbitration_id) == name:
            m = copy.copy(m)
            m.timestamp += (m.timestamp - t0) * ppm * 1e-6
        out.append(m)
    out.sort(key=lambda m: m.timestamp)
    return out


def rounded(frames: list[can.Message], decimals: int) -> list[can.Message]:
    """The frames with their timestamps rounded to ``decimals`` (as a candump file with fewer decimals)."""
    out = []
    for m in frames:
        m = copy.copy(m)
        m.timestamp = round(m.timestamp, decimals)
        out.append(m)
    return out


def dropped(frames: list[can.Message], ids: dict[int, str], names: set[str], share: float, seed: int = 0) -> list[can.Message]:
    """The frames less a random ``share`` of those of the named messages (lost on the bus)."""
    rng = np.random.default_rng(seed)
    lose = rng.random(len(frames)) < share
    return [m for m, x in zip(frames, lose) if not (x and ids.get(m.arbitration_id) in names)]


def bursts(frames: list[can.Message], n: int, dur_s: float, seed: int = 0) -> list[can.Message]:
    """The frames less all those within ``dur_s`` after each of ``n`` random instants of the log."""
    rng = np.random.default_rng(seed)
    t0, t1 = frames[0].timestamp, frames[-1].timestamp
    starts = np.sort(rng.uniform(t0, t1, n))
    out = []
    for m in frames:
        k = int(np.searchsorted(starts, m.timestamp)) - 1
        if not (k >= 0 and m.timestamp < starts[k] + dur_s):
            out.append(m)
    return out


def variants(ids: dict[int, str]) -> dict[str, Callable[[list[can.Message]], list[can.Message]]]:
    """Name → how the variant makes its frames from the simulated ones (see the module's docstring)."""
    return {
        "as simulated": lambda f: f,
        "SuspensionDeflection +4.6 ms": lambda f: shifted(f, ids, {"SuspensionDeflection": 0.0046}),
        "BodyMotion +5.2 ms": lambda f: shifted(f, ids, {"BodyMotion": 0.0052}),
        "spread 0 / 2.5 / 5 / 7.5 ms": lambda f: shifted(f, ids, {"VehicleMotion": 0.0023, "SuspensionDeflection": 0.0046,
                                                                  "WheelSpeeds": 0.0069}),
        "all but the first +4.4-4.8 ms": lambda f: shifted(f, ids, {"VehicleMotion": 0.0048, "SuspensionDeflection": 0.0046,
                                                                    "WheelSpeeds": 0.0044}),
        "BodyMotion's clock 100 ppm slow": lambda f: drifting(f, ids, "BodyMotion", 100.0),
        "1 % of the 100 Hz frames lost": lambda f: dropped(f, ids, FAST, 0.01),
        "0.1 % of the 100 Hz frames lost": lambda f: dropped(f, ids, FAST, 0.001),
        "all frames lost 12 x 40 ms": lambda f: bursts(f, 12, 0.04),
        "all frames lost 12 x 200 ms": lambda f: bursts(f, 12, 0.2),
        "3 decimals": lambda f: rounded(f, 3),
        "2 decimals": lambda f: rounded(f, 2),
    }


#: variants simulated again: name → DriveSpec.defl_delay_s
RESAMPLED = {"deflections sampled 2.5 ms later": 0.0025, "deflections sampled 5 ms later": 0.005}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--drives", type=int, default=6, help="drives of the suite (seeds 100…; default 6)")
    ap.add_argument("--duration", type=float, default=120.0, help="seconds per drive (default 120)")
    ap.add_argument("--off", type=float, default=0.0, help="the plant this far off the vehicle file (e.g. 0.2)")
    args = ap.parse_args()
    if args.drives < 1 or args.duration <= 0:
        ap.error("--drives and --duration must be positive")
    logging.basicConfig(level=logging.ERROR)
    v, cfg = load_vehicle(), PipelineConfig()
    db = cantools.database.load_file(str(DBC_PATH))
    ids = {m.frame_id: m.name for m in db.messages}
    todo = variants(ids)
    totals: dict[str, dict] = {}
    aliasing: dict[str, list[int]] = {name: [0, 0] for name in [*todo, *RESAMPLED]}
    with one_core():
        for spec in tqdm(list(suite(args.drives, args.duration)), desc="drives", file=sys.stderr):
            plant = plant_for(v, args.off, spec.seed)
            r = simulate_drive(spec, plant, v)
            frames = drive_frames(r)
            runs = [(name, r, make(frames)) for name, make in todo.items()]
            for name, delay in RESAMPLED.items():
                rd = simulate_drive(dataclasses.replace(spec, defl_delay_s=delay), plant, v)
                runs.append((name, rd, drive_frames(rd)))
            for name, rr, fr in runs:
                res = replay_frames(fr, v, cfg, make_tracker(v, cfg))
                totals[name] = merge(totals.get(name, {}), score(rr.truth_features, [x.to_dict() for x in res.reports]))
                aliasing[name][0] += res.signals.tick_aliasing
                aliasing[name][1] += res.pipeline.ticks
    plant = "nominal" if not args.off else f"~{args.off:.0%} off the vehicle file"
    print(f"--- {args.drives} drives of {args.duration:g} s, plant {plant}; default car and model")
    for name, s in totals.items():
        a, n = aliasing[name]
        print(fmt(name, s, width=32) + f"\n{'':32s} ticks that saw a 100 Hz message twice or not at all: "
              f"{a} of {n} ({a / max(n, 1):.1%})")


if __name__ == "__main__":
    main()
