"""Offline replay of a CAN log through the onboard pipeline.

Frames are applied in log order; ticks fall on a fixed grid ``t₀ + φ + k·T``
from the first frame's timestamp ``t₀``, and every frame stamped at or before a
tick is applied before it — the live runtime's order, with time from the log, so
a replay is deterministic.  The phase φ is chosen from the log's first
``phase_probe_s`` seconds: in the middle of the widest gap between the phases of
the fast messages' frames (:func:`~onboard.runtime.tickphase.quiet_phase`), so
that no tick sees a message twice and the next none; when ticks alias later (a
message's clock drifts onto the phase), φ is chosen again from the recent frames
and the grid moves later, once per such drift.  Steps of the log's own clock (the logging
computer's wall clock set while it logged) are taken out first
(:class:`~onboard.logclock.SteadyClock`), and reports and segments are timed back on
the log's clock of their moment.
"""
from __future__ import annotations

import dataclasses
import itertools
import logging
import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

import can
import cantools
import numpy as np

from dbc import DBC_PATH
from onboard.config import PipelineConfig
from onboard.detection.known import KnownAnomalies
from onboard.detection.roughness import RoughnessSegment
from onboard.logclock import ClockStep, SteadyClock
from onboard.pipeline import OnboardPipeline, PipelineStats
from onboard.reports import Report
from onboard.runtime.realtime import one_core
from onboard.runtime.tickphase import PROBE_MAX_FRAMES, PhaseFollower, TickPhase, quiet_phase
from onboard.signalmap import SignalMap
from onboard.signals import SignalTracker, TrackerStats, load_dbc
from onboard.vehicle import Vehicle

log = logging.getLogger(__name__)


@dataclass
class ReplayResult:
    reports: list[Report]
    segments: list[RoughnessSegment]
    pipeline: PipelineStats
    signals: TrackerStats
    frames: int
    duration_s: float
    traces: dict[str, np.ndarray] = field(default_factory=dict)
    clock_steps: list[ClockStep] = field(default_factory=list)    # steps of the log's clock taken out

    def summary(self) -> dict:
        return {"frames": self.frames, "log_duration_s": round(self.duration_s, 3),
                "decode_errors": self.signals.decode_errors, "unknown_id_frames": self.signals.unknown_id,
                "counter_jumps": self.signals.counter_jump, "stale_periods": self.signals.stale_periods,
                "tick_aliasing": self.signals.tick_aliasing, "clock_steps": len(self.clock_steps),
                "paused_ticks": self.pipeline.paused_ticks, "reports": len(self.reports),
                "unlocated_detections": self.pipeline.unlocated,
                "reports_by_label": dict(sorted(self.pipeline.by_label.items())),
                # how each report was placed: "fit" between fixes, "bridge"/"yaw_bridge" across a GPS
                # outage, "dead_reckoning"/"yaw_dead_reckoning" past the last fix
                "reports_by_position": dict(sorted(Counter(r.position_method for r in self.reports).items())),
                "accepted_near_known_anomalies": self.pipeline.known_accepted,
                "roughness_segments": len(self.segments)}


def make_tracker(vehicle: Vehicle, cfg: PipelineConfig, db: cantools.database.Database | None = None,
                 signal_map: SignalMap | None = None) -> SignalTracker:
    """The tracker for the project's DBC, or for a foreign DBC through a signal map."""
    wanted = OnboardPipeline.wanted_signals(vehicle, cfg)
    aux = OnboardPipeline.auxiliary_signals(vehicle, cfg)
    if signal_map is None:
        db = db or load_dbc(DBC_PATH)
        return SignalTracker(db, wanted, stale_periods=cfg.runtime.stale_periods, auxiliary=aux)
    if db is None:
        raise ValueError("a signal map needs the foreign DBC (--dbc)")
    conv = {k: v for k, v in signal_map.conversions.items() if k in wanted}
    for m_name, cyc in signal_map.cycle_ms.items():
        try:
            db.get_message_by_name(m_name).cycle_time = int(cyc)
        except KeyError:
            raise ValueError(f"signal map: message {m_name!r} not in the DBC") from None
    from onboard.halfcar import build_halfcar
    missing = [s for s in list(build_halfcar(vehicle).outputs) + ["VehicleSpeed"] if s not in conv]
    if missing:
        raise ValueError(f"signal map {signal_map.name!r} lacks {', '.join(missing)}, which vehicle "
                         f"{vehicle.name!r} needs")
    return SignalTracker(db, conv, stale_periods=cfg.runtime.stale_periods, auxiliary=aux)


def replay_frames(frames: Iterable[can.Message], vehicle: Vehicle, cfg: PipelineConfig,
                  tracker: SignalTracker, keep_traces: bool = False,
                  progress: Callable[[float], None] | None = None, recorder=None,
                  schedule: tuple[list[float], list[list[can.Message]]] | None = None,
                  pipeline: OnboardPipeline | None = None) -> ReplayResult:
    """Run the pipeline over ``frames`` (time order); return reports, segments and counts.

    BLAS is kept to the calling thread while it runs (:func:`~onboard.runtime.realtime.one_core`),
    whoever calls it: the CLI does so already, but a replay called from Python (a notebook, the
    detector trainer's and the template bank's drives, the benchmarks, the tests) otherwise ran
    with OpenBLAS's helper threads spinning after every small product: about 2.3× the wall time and
    4.5× the CPU time of one thread for the same reports.

    With ``schedule`` (tick times and the frames applied before each, as an
    MCAP recording of a live run holds them) the recorded ticks are replayed
    exactly instead of the grid.  ``recorder`` (an MCAP recorder) receives
    every frame and tick.  ``pipeline`` runs instead of a new one (the detector trainer
    passes one whose detector collects its candidates).
    """
    with one_core():
        if schedule is not None:
            return _replay_schedule(schedule, vehicle, cfg, tracker, keep_traces, recorder, pipeline)
        return _replay_grid(frames, vehicle, cfg, tracker, keep_traces, progress, recorder, pipeline)


def _replay_grid(frames: Iterable[can.Message], vehicle: Vehicle, cfg: PipelineConfig,
                 tracker: SignalTracker, keep_traces: bool, progress: Callable[[float], None] | None,
                 recorder, pipeline: OnboardPipeline | None) -> ReplayResult:
    """:func:`replay_frames` on the tick grid (the frames' own times)."""
    pipe = pipeline or OnboardPipeline(vehicle, cfg)
    T = cfg.runtime.period_s
    reports: list[Report] = []
    segments: list[RoughnessSegment] = []
    tr: dict[str, list] = {"t": [], "x": [], "w": [], "mode": []} if keep_traces else {}
    # m: ticks on the grid so far (0: no frame yet, so no grid); t_last: the latest frame time
    next_tick = t_first = math.nan
    t_last = -math.inf
    n = m = 0

    update, snapshot, step = tracker.update, tracker.snapshot, pipe.step
    traces_to = tr if keep_traces else None

    def tick(t: float) -> None:
        out = step(snapshot(t))
        if out.reports or out.segments or recorder is not None or traces_to is not None:
            _collect(out, t, recorder, reports, segments, traces_to)

    fast = tracker.fast_ids(1.5 * T)
    steady = SteadyClock(tracker.counter_follows)       # a step of the log's clock taken out
    frames, phase = probe_phase(steady.frames(frames), T, cfg.runtime.phase_probe_s, fast)
    off = phase.offset_s
    # the fast frames' times of about the last probe's length: to choose the phase again where a
    # message's clock drifts onto it (the ticks then alias)
    follower = PhaseFollower(T, cfg.runtime.phase_probe_s, len(fast)) if cfg.runtime.phase_probe_s > 0 else None
    seen = follower.frame if follower is not None else None
    for msg in frames:
        n += 1
        ts = msg.timestamp
        if not math.isfinite(ts):
            tracker.stats.decode_error += 1
            continue
        if m == 0:
            # the tick grid: at the quiet phase after the first frame, then every period, each tick
            # computed from the first (drift-free: summing periods onto an epoch timestamp drifts by
            # ~0.1 µs a tick).  Every fast message then lands between two ticks, not on one, where
            # the timing jitter would make the tick hold it now once, now twice (a sample repeated,
            # the next one skipped).
            t_first = ts
            m = 1
            next_tick = ts + off
        elif ts < t_last - 1.0:
            tracker.stats.out_of_order += 1
            continue
        while ts > next_tick + 1e-9:
            tick(next_tick)
            if follower is not None:
                move = follower.tick(tracker.stats.tick_aliasing, t_first, off)
                if move is not None:
                    off += move.delay_s
                    log.info("t=%.2f: a message drifted onto the tick phase (%.2f ms from it): ticks moved "
                             "%.2f ms later", next_tick, move.was_margin_s * 1e3, move.delay_s * 1e3)
            next_tick = t_first + off + m * T
            m += 1
            if progress is not None and m % 500 == 0:
                progress(next_tick - t_first)
        if recorder is not None:
            recorder.frame(msg)
        update(ts, msg.arbitration_id, msg.data, msg.is_extended_id, msg.is_remote_frame, msg.is_error_frame)
        if seen is not None and msg.arbitration_id in fast:
            seen(ts)
        if ts > t_last:
            t_last = ts
    if m:
        tick(next_tick)
        out = pipe.finish(next_tick)
        reports.extend(out.reports)
        segments.extend(out.segments)
    tracker.stats.out_of_order += steady.strays
    if steady.steps:        # back on the log's own clock of each moment
        back = steady.to_log_clock
        reports = [dataclasses.replace(r, time=back(r.time)) for r in reports]
        segments = [dataclasses.replace(g, t_start=back(g.t_start), t_end=back(g.t_end)) for g in segments]
        if traces_to is not None:
            tr["t"] = [back(t) for t in tr["t"]]
    traces = {k: np.asarray(v) for k, v in tr.items()} if keep_traces else {}
    return ReplayResult(reports, segments, pipe.stats, tracker.stats, n,
                        (t_last - t_first) if m else 0.0, traces, list(steady.steps))


def probe_phase(frames: Iterable[can.Message], period_s: float, probe_s: float,
                fast_ids: set[int]) -> tuple[Iterable[can.Message], TickPhase]:
    """Read the log's first ``probe_s`` seconds ahead and choose the tick phase from them.

    Returns the frames (those read ahead, then the rest) and the phase relative to the first
    frame with a finite timestamp: from the frames of ``fast_ids`` (the tracked messages of the
    loop's cycle or faster; all frames where none of them comes), half a period with
    ``probe_s`` 0 or no frames.
    """
    it = iter(frames)
    if probe_s <= 0:
        return it, TickPhase(period_s / 2, period_s / 2, 0)
    head: list[can.Message] = []
    t0 = None
    for msg in it:
        head.append(msg)
        ts = msg.timestamp
        if math.isfinite(ts):
            if t0 is None:
                t0 = ts
            elif ts > t0 + probe_s:
                break
        if len(head) >= PROBE_MAX_FRAMES:
            break
    if t0 is None:
        return iter(head), TickPhase(period_s / 2, period_s / 2, 0)
    stamps = [m.timestamp for m in head if m.arbitration_id in fast_ids and not m.is_extended_id]
    if not stamps:
        stamps = [m.timestamp for m in head]
    phase = quiet_phase(np.asarray(stamps, float), t0, period_s)
    level = logging.WARNING if phase.margin_s < 0.1 * period_s else logging.DEBUG
    log.log(level, "ticks %.2f ms into the first frame's period, %.2f ms from the nearest phase of %d frames",
            phase.offset_s * 1e3, phase.margin_s * 1e3, phase.frames)
    return itertools.chain(head, it), phase


def _collect(out, t: float, recorder, reports: list, segments: list, tr: dict | None) -> None:
    """What one tick contributes: reports, segments, the recording and (optionally) traces."""
    if recorder is not None:
        recorder.tick(out)
    reports.extend(out.reports)
    segments.extend(out.segments)
    if tr is not None:
        tr["t"].append(t)
        tr["x"].append(out.x_hat if out.x_hat is not None else np.full(4, np.nan))
        tr["w"].append(out.w_hat if out.w_hat is not None else np.full(2, np.nan))
        tr["mode"].append(out.mode)


def _replay_schedule(schedule, vehicle: Vehicle, cfg: PipelineConfig, tracker: SignalTracker, keep_traces: bool,
                     recorder, pipeline: OnboardPipeline | None = None) -> ReplayResult:
    times, groups = schedule
    pipe = pipeline or OnboardPipeline(vehicle, cfg)
    reports: list[Report] = []
    segments: list[RoughnessSegment] = []
    tr: dict[str, list] = {"t": [], "x": [], "w": [], "mode": []}
    n = 0
    for k, t in enumerate(times):
        for msg in groups[k]:
            n += 1
            if recorder is not None:
                recorder.frame(msg)
            tracker.update(msg.timestamp, msg.arbitration_id, msg.data, is_extended=msg.is_extended_id,
                           is_remote=msg.is_remote_frame, is_error=msg.is_error_frame)
        _collect(pipe.step(tracker.snapshot(t)), t, recorder, reports, segments, tr if keep_traces else None)
    if times:
        fin = pipe.finish(times[-1])
        reports.extend(fin.reports)
        segments.extend(fin.segments)
    traces = {k: np.asarray(v) for k, v in tr.items()} if keep_traces else {}
    return ReplayResult(reports, segments, pipe.stats, tracker.stats, n,
                        (times[-1] - times[0]) if times else 0.0, traces)


def replay_file(path: str | Path, vehicle: Vehicle, cfg: PipelineConfig, *, dbc_path: str | Path | None = None,
                signal_map: SignalMap | None = None, keep_traces: bool = False,
                progress: Callable[[float], None] | None = None, record: str | Path | None = None,
                known: KnownAnomalies | None = None) -> ReplayResult:
    """Replay a log file (candump/ASC/BLF/MCAP); an MCAP with recorded ticks replays them exactly.
    ``known``: the cloud's map of confirmed anomalies (:meth:`OnboardPipeline.set_known_anomalies`)."""
    from replay.logs import read_log
    db = load_dbc(dbc_path) if dbc_path is not None else None
    tracker = make_tracker(vehicle, cfg, db, signal_map)
    schedule = None
    if Path(path).suffix.lower() == ".mcap":
        from replay.mcap_io import read_schedule
        schedule = read_schedule(path)
    recorder = None
    if record is not None:
        from replay.mcap_io import McapRecorder
        recorder = McapRecorder(record)
    try:
        pipe = None
        if known is not None:
            pipe = OnboardPipeline(vehicle, cfg)
            pipe.set_known_anomalies(known)
        return replay_frames(read_log(path), vehicle, cfg, tracker, keep_traces, progress, recorder, schedule,
                             pipeline=pipe)
    finally:
        if recorder is not None:
            recorder.close()
