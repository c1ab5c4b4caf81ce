"""The live onboard runtime: the fixed-rate loop on a CAN bus.

Each tick (100 Hz by default, drift-free deadlines from
:class:`~onboard.runtime.ratekeeper.Ratekeeper`):

1. drain the frames the Notifier thread has queued and apply them to the
   tracker (time = the frames' bus timestamps);
2. take the snapshot at the tick time and run the same
   :class:`~onboard.pipeline.OnboardPipeline` step as a replay;
   once the first ``phase_probe_s`` seconds of frames are in, the loop moves its
   grid to tick where no fast message's frames come
   (:func:`~onboard.runtime.tickphase.quiet_phase`), and later, when an ECU's clock
   drifts against the loop's and its frames reach the ticks, moves it again
   (:class:`~onboard.runtime.tickphase.PhaseFollower`), as a replay does;
3. arbitrate the damping mode (:class:`~onboard.runtime.damping.DampingArbiter`)
   and send ``DampingModeCmd`` at 10 Hz and on change.

Tick times are the rate keeper's deadlines mapped onto the bus clock
(epoch seconds) once at start, so ages and timeouts are measured on one clock.
That clock stays steady when the host's wall clock is stepped (GPS time or NTP
arriving after boot): a step of the frames' stamps against it is found from the
frames themselves and taken out of every stamp from then on
(:class:`~onboard.runtime.frameclock.FrameClockWatch`), and a step of the wall
clock is added back to what leaves the loop on the wall clock: report and
segment times, and the time mode commands are judged by.
"""
from __future__ import annotations

import dataclasses
import logging
import math
import signal
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

import can
import numpy as np

from onboard.config import PipelineConfig
from onboard.pipeline import OnboardPipeline, TickOutput
from onboard.reports import Report
from onboard.runtime.bus import CanPort
from onboard.runtime.damping import DampingArbiter, FixedModeSource, ModeSource
from onboard.runtime.frameclock import FrameClockWatch
from onboard.runtime.ratekeeper import Ratekeeper
from onboard.runtime.tickphase import PROBE_MAX_FRAMES, PhaseFollower, TickPhase, quiet_phase
from onboard.signals import SignalTracker, load_dbc
from onboard.vehicle import Vehicle
from replay.logs import FrameEncoder

log = logging.getLogger(__name__)

#: a change of the wall clock against the monotonic one larger than this is a step (settimeofday, a sync)
WALL_STEP_S = 1e-3


@dataclass
class RuntimeHooks:
    on_report: Callable[[Report], None] | None = None
    on_tick: Callable[[TickOutput, "OnboardRuntime"], None] | None = None
    on_segment: Callable[[object], None] | None = None


class OnboardRuntime:
    def __init__(self, vehicle: Vehicle, cfg: PipelineConfig, port: CanPort, mode_source: ModeSource | None = None,
                 hooks: RuntimeHooks | None = None, record: str | None = None) -> None:
        from dbc import DBC_PATH
        self.vehicle = vehicle
        self.cfg = cfg
        self.port = port
        self.db = load_dbc(DBC_PATH)
        self.tracker = SignalTracker(self.db, OnboardPipeline.wanted_signals(vehicle, cfg), cfg.runtime.stale_periods,
                                     auxiliary=OnboardPipeline.auxiliary_signals(vehicle, cfg))
        self.pipeline = OnboardPipeline(vehicle, cfg)
        self.mode_source = mode_source or FixedModeSource(vehicle.default_mode)
        self.arbiter = DampingArbiter(vehicle.n_modes, vehicle.default_mode)
        self.enc = FrameEncoder(self.db)
        self.hooks = hooks or RuntimeHooks()
        self.rk = Ratekeeper(1.0 / cfg.runtime.period_s)
        #: the host's wall clock (epoch seconds); the rate keeper's clock is ``rk.clock``
        self.wall: Callable[[], float] = time.time
        self.clock_offset = self.wall() - self.rk.clock()     # rate keeper (monotonic) → bus clock (epoch)
        #: how far the wall clock has been stepped since the loop started (added to what leaves on it)
        self.wall_step = 0.0
        self.wall_steps = 0
        #: subtracted from every frame's stamp: the steps of the frames' clock against the loop's
        self.frame_shift = 0.0
        self.clock_watch = FrameClockWatch(cfg.runtime.period_s)
        self._held: list[can.Message] = []
        self._fast = self.tracker.fast_ids(1.5 * cfg.runtime.period_s)
        self._probe: list[float] | None = [] if cfg.runtime.phase_probe_s > 0 else None
        #: the tick phase chosen from the first frames (None until then, or with phase_probe_s 0)
        self.tick_phase: TickPhase | None = None
        #: follows a drifting message clock once the first phase is chosen (None before, or with phase_probe_s 0)
        self.follower: PhaseFollower | None = None
        self._phase_origin = 0.0
        self.reports: list[Report] = []
        self.stop_event = threading.Event()
        self.last_out: TickOutput | None = None
        self.recorder = None
        if record is not None:
            from replay.mcap_io import McapRecorder
            self.recorder = McapRecorder(record)

    def tick(self, t: float) -> TickOutput:
        frames = self._frames_in(t)
        probe, follower = self._probe, self.follower
        for m in frames:
            if self.recorder is not None:
                self.recorder.frame(m)
            if m.arbitration_id in self._fast and math.isfinite(m.timestamp):
                if probe is not None:
                    probe.append(m.timestamp)
                elif follower is not None:
                    follower.frame(m.timestamp)
            self.tracker.update(m.timestamp, m.arbitration_id, m.data, is_extended=m.is_extended_id,
                                is_remote=m.is_remote_frame, is_error=m.is_error_frame)
        if probe and (probe[-1] - probe[0] >= self.cfg.runtime.phase_probe_s or len(probe) >= PROBE_MAX_FRAMES):
            self._rephase(probe)
        snap = self.tracker.snapshot(t)
        if follower is not None:
            self._follow(follower, t)
        out = self.pipeline.step(snap)
        actual = int(snap.value("DampingModeActual")) if snap.valid("DampingModeActual") else None
        ws = self.wall_step
        dec = self.arbiter.step(t, self.mode_source.request(t + ws), actual)   # commands carry wall-clock times
        if dec.send:
            self.port.send(self.enc.encode("DampingModeCommand", time.time(), {"DampingModeCmd": dec.mode}))
        if self.recorder is not None:
            lag = self.rk.stats.lag[-1] * 1000 if self.rk.stats.lag else 0.0
            self.recorder.tick(out, lag_ms=lag)
        self._emit(out)
        if self.hooks.on_tick:
            self.hooks.on_tick(out, self)
        self.last_out = out
        return out

    def _emit(self, out: TickOutput) -> None:
        """Hand a tick's (or the end's) reports and segments on, their times on the wall clock."""
        ws = self.wall_step
        if ws:
            out.reports = [dataclasses.replace(r, time=r.time + ws) for r in out.reports]
            out.segments = [dataclasses.replace(g, t_start=g.t_start + ws, t_end=g.t_end + ws) for g in out.segments]
        for r in out.reports:
            self.reports.append(r)
            if self.hooks.on_report:
                self.hooks.on_report(r)
        if self.hooks.on_segment:
            for seg in out.segments:
                self.hooks.on_segment(seg)

    def finish(self, t: float) -> TickOutput:
        """End of the run at loop time ``t``: what the pipeline still held (the open event, candidates
        waiting for their window, the last roughness segment) goes out as a tick's would."""
        out = self.pipeline.finish(t)
        self._emit(out)
        return out

    def _frames_in(self, t: float) -> list[can.Message]:
        """The frames to apply at tick ``t``, their stamps on the loop's clock: what the port queued,
        less what the frame-clock watch holds back for a tick, plus what it releases."""
        got = self.port.drain()
        now = self.rk.clock() + self.clock_offset if self.rk.started else t    # a late tick drains newer frames
        shift = self.frame_shift
        newest = max((m.timestamp for m in got if math.isfinite(m.timestamp)), default=None)
        v = self.clock_watch.observe(None if newest is None else now - (newest - shift))
        if v.step_s is not None:
            old, self.frame_shift = shift, shift + v.step_s
            shift = self.frame_shift
            frames, self._held = self._held + got, []
            for m in frames:             # the step fell among these: each takes the mapping that puts it nearer now
                a, b = m.timestamp - shift, m.timestamp - old
                m.timestamp = a if abs(a - now) <= abs(b - now) else b
            log.warning("the frames' clock stepped %+.3f s against the loop's: stamps shifted by %+.3f s from now "
                        "on; the tick phase is chosen again", v.step_s, -shift)
            if self.cfg.runtime.phase_probe_s > 0:
                self._probe, self.follower = [], None
            return frames
        out: list[can.Message] = []
        if v.release:
            out, self._held = self._held, []
        if v.hold:
            self._held.extend(got)
        else:
            out.extend(got)
        if shift:
            for m in out:
                m.timestamp -= shift
        return out

    def check_wall_clock(self) -> float:
        """Read the wall clock against the rate keeper's; a change of their difference by more than
        :data:`WALL_STEP_S` is a step of the wall clock, kept in :attr:`wall_step`.  Returns it."""
        mono = self.rk.clock
        a = mono()
        w = self.wall()
        b = mono()
        if b - a > 1e-4:                 # preempted between the reads: look again at the next tick
            return self.wall_step
        step = w - (a + b) / 2 - self.clock_offset - self.wall_step
        if abs(step) > WALL_STEP_S:
            self.wall_step += step
            self.wall_steps += 1
            log.warning("the wall clock stepped %+.3f s: reports and mode commands are timed on it, %+.3f s "
                        "from the loop's own clock", step, self.wall_step)
        return self.wall_step

    def _rephase(self, stamps: list[float]) -> None:
        """Move the rate keeper's grid (once) so that the ticks, on the bus clock, fall in the middle
        of the widest gap between the fast messages' frame phases."""
        T = self.rk.interval
        ph = quiet_phase(np.asarray(stamps, float), stamps[0], T)
        self._probe = None
        self.tick_phase = ph
        if not self.rk.started:
            return
        self._phase_origin = stamps[0]
        self.follower = PhaseFollower(T, self.cfg.runtime.phase_probe_s, len(self._fast))
        nxt = self.rk.deadline(self.rk.frame + 1) + self.clock_offset
        delay = (stamps[0] + ph.offset_s - nxt) % T
        if delay >= T:                       # the modulo of a float can round up to T
            delay = 0.0
        self.rk.rephase(delay)
        level = logging.WARNING if ph.margin_s < 0.1 * T else logging.INFO
        log.log(level, "tick grid moved %.2f ms later: ticks %.2f ms from the nearest of %d frames' phases",
                delay * 1e3, ph.margin_s * 1e3, ph.frames)

    def _follow(self, follower: PhaseFollower, t: float) -> None:
        """After tick ``t`` (bus clock): when the ticks alias because a message's clock drifted onto
        their phase, move the grid later to the recent frames' quiet phase (as a replay does)."""
        T = self.rk.interval
        move = follower.tick(self.tracker.stats.tick_aliasing, self._phase_origin, (t - self._phase_origin) % T)
        if move is None:
            return
        self.rk.rephase(move.delay_s)
        log.info("a message drifted onto the tick phase (%.2f ms from it): tick grid moved %.2f ms later, "
                 "%.2f ms from the recent frames", move.was_margin_s * 1e3, move.delay_s * 1e3, move.margin_s * 1e3)

    def run(self, duration_s: float | None = None, realtime: bool = True) -> dict:
        from onboard.runtime.realtime import realtime_loop
        mono = self.rk.clock
        offset = self.clock_offset = self.wall() - mono()
        self.wall_step = 0.0
        t_end = None if duration_s is None else mono() + duration_s
        with realtime_loop(priority=50 if realtime else None):
            while not self.stop_event.is_set() and (t_end is None or mono() < t_end):
                deadline = self.rk.wait()
                try:
                    self.check_wall_clock()
                    self.tick(deadline + offset)
                except Exception:   # the loop must not die on one bad tick
                    log.exception("tick failed; continuing")
        self.finish(mono() + offset)
        if self.recorder is not None:
            self.recorder.close()
        return self.summary()

    def summary(self) -> dict:
        return {"loop": self.rk.stats.summary(), "signals": self.tracker.stats.as_dict(),
                "bus": vars(self.port.stats), "damping": vars(self.arbiter.stats),
                "pipeline": {k: v for k, v in vars(self.pipeline.stats).items()},
                "reports": len(self.reports), "mode_in_force": self.pipeline._mode,
                "clock": {"frame_clock_steps": self.clock_watch.steps, "frame_shift_s": self.frame_shift,
                          "wall_clock_steps": self.wall_steps, "wall_step_s": self.wall_step}}

    def install_signal_handlers(self) -> None:
        def handler(signum, frame):   # noqa: ARG001
            log.info("signal %d: stopping", signum)
            self.stop_event.set()
        signal.signal(signal.SIGINT, handler)
        signal.signal(signal.SIGTERM, handler)
