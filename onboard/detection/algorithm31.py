"""Road anomaly detection and labelling, thesis Algorithm 3.1.

The estimated road velocity inputs ``ŵ = [v̂₁, v̂₂]`` (left, right front wheel)
are cut into *events*: an event opens when ``max(|v̂₁|, |v̂₂|)`` exceeds
``open_fraction·th₂(v)`` and closes when it has stayed below
``release_fraction·th₂(v)`` for ``quiet_s`` seconds and ``quiet_m`` metres
(so the two edges of one long pothole are one event).  Over the event window,
``v̂₁``/``v̂₂`` are the largest magnitudes and ``v̄`` the mean speed, and
Algorithm 3.1 labels it::

    large   if v̂₁ > th₁(v̄) or v̂₂ > th₁(v̄);  small if > th₂(v̄); else nothing
    both sides alike (|v̂₁ − v̂₂| < th_perc·min(v̂₁, v̂₂))  → speed bump / road joint
    else the larger side                                  → left / right pothole

Choices where the thesis is loose (errata, chapter 3):

* The ratio test is written ``|v̂₁ − v̂₂| < th_perc·min(v̂₁, v̂₂)``, the thesis's
  ``|v̂₁ − v̂₂|/min(v̂₁, v̂₂) < th_perc`` without the division: with ``min = 0``
  (one side flat) it is false, i.e. a one-sided event, as it should be.
* One anomaly, one report: events whose onsets lie within ``merge_m`` of each
  other (the front and rear edge of a long pothole) are merged before
  labelling; the maxima are taken over both.
* Repeated pattern (lines 1–2): the thesis compares ``t_p2p`` with ``L/v̄``,
  its text with ``L/v_min``.  Both approximate "the car has travelled one
  wheelbase since the front met it".  We test that directly on the odometer:
  an event whose onset lies ``wheelbase ± (echo_tolerance_m + previous event
  length)`` after a reported event's onset is the rear axle's echo and is not
  reported.  This is exact under speed changes, and unlike a blanking interval
  of ``L/v`` it does not hide a second anomaly met shortly after the first.
* Rough road: a candidate is judged against the level of |ŵ| around it — the
  ``roughness_quantile`` (0.9) of |v̂₁|, |v̂₂| over ``roughness_window_m``
  behind and ``roughness_ahead_m`` ahead, without its own window, its
  rear-axle echo and the windows of anomalies already reported (a two-sided
  quantile CFAR) — with ``th₂ = max(th₂(v̄), k·level)``: a peak must stand
  out of the road around it to count at all; once it does, large or small is
  decided on its magnitude (``th₁ = max(th₁(v̄), th₂)``).  A quantile rather
  than the RMS, so one other event in the window does not mask a pothole,
  while a rough stretch (a string of unreported events) raises the level over
  itself and does not raise a storm of reports, not even where it begins.
  The decision therefore waits until the car is ``roughness_ahead_m`` past
  the event.  An event that never goes quiet (``quiet_m`` below
  ``release_fraction·th₂``) within ``max_event_m`` is closed there and needs
  th₁ to count.  Quiet is measured in metres, not seconds: at 25 m/s the rear
  axle meets a pothole 0.11 s after the front, and a time rule would run the
  two into one over-long event.
* Bump or pothole: the thesis tells them apart by the two-sides-alike test
  alone.  With one front deflection sensor the right wheel is seen through
  the body, and a large right pothole often looks alike on both sides.  The
  direction of the wheel's first strong move settles it: ŵ (on the larger
  side) at the event's first sample reaching ``onset_fraction`` of the peak
  is positive for a speed bump (the wheel rises first) and negative for a
  pothole (it drops first), so a large event that leads down is labelled a
  pothole, by its larger side.
* The report time is the front axle's arrival at the leading edge: the first
  sample of the event buffer whose magnitude reaches ``onset_fraction`` of the
  peak, less ``onset_delay_s`` (the observer's lag, calibrated in simulation).

Pure: samples in, :class:`Detection` out; no clock, no I/O.
"""
from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from onboard.errors import ConfigError

LABELS = ("large_pothole_left", "large_pothole_right", "small_pothole_left", "small_pothole_right",
          "speed_bump", "road_joint")


@dataclass(frozen=True)
class DetectorConfig:
    """Parameters of Algorithm 3.1 (calibrated defaults; see docs/calibration.md)."""

    speeds_mps: tuple[float, ...] = (5.0, 10.0, 15.0, 20.0, 25.0)
    th1_mps: tuple[float, ...] = (0.805, 0.716, 0.626, 0.536, 0.446)
    th2_mps: tuple[float, ...] = (0.221, 0.246, 0.271, 0.295, 0.32)
    th_perc: float = 0.48
    open_fraction: float = 0.9
    release_fraction: float = 0.6
    quiet_s: float = 0.0
    quiet_m: float = 0.8
    max_event_m: float = 4.0
    merge_m: float = 2.0
    echo_tolerance_m: float = 0.8
    roughness_window_m: float = 40.0
    roughness_ahead_m: float = 10.0
    roughness_k: float = 3.39
    roughness_quantile: float = 0.9
    onset_fraction: float = 0.3
    onset_delay_s: float = 0.0
    min_speed_mps: float = 2.0
    # the decision: "thresholds" (Algorithm 3.1's th1/th2 tables), "learned" (a tree ensemble on a window of
    # the signals, onboard/detection/window.py; §8.3), or "auto" (learned where the model applies to the car
    # and the estimator, else thresholds)
    decision: str = "auto"
    model: str = ""                  # model file for the learned decision; "" = the shipped one for the car's sensors
    model_threshold: float = 0.0     # its probability threshold; 0 = the one the model was calibrated with
    # the cloud's map (onboard/detection/known.py): a candidate whose onset lies within known_radius_m of a
    # confirmed anomaly is judged against known_threshold (the learned decision; 0 = ignore the map).
    # 0.2: benchmarks/cloud_map.py measured +0.027 recall at no cost in precision (0.1: +0.038, -0.005)
    known_threshold: float = 0.2
    known_radius_m: float = 8.0

    def __post_init__(self) -> None:
        if self.decision not in ("auto", "thresholds", "learned"):
            raise ConfigError(f"detector.decision: must be 'auto', 'thresholds' or 'learned', got {self.decision!r}")
        if not 0.0 <= self.model_threshold < 1.0:
            raise ConfigError(f"detector.model_threshold: must be in [0, 1), got {self.model_threshold}")
        if not 0.0 <= self.known_threshold < 1.0:
            raise ConfigError(f"detector.known_threshold: must be in [0, 1), got {self.known_threshold}")
        if not self.known_radius_m > 0:
            raise ConfigError(f"detector.known_radius_m: must be > 0, got {self.known_radius_m}")
        n = len(self.speeds_mps)
        if n == 0 or len(self.th1_mps) != n or len(self.th2_mps) != n:
            raise ConfigError("detector: speeds_mps, th1_mps and th2_mps must be non-empty and of equal length")
        if any(b <= a for a, b in zip(self.speeds_mps, self.speeds_mps[1:])):
            raise ConfigError("detector.speeds_mps: must increase strictly")
        for a, b in zip(self.th1_mps, self.th2_mps):
            if not 0 < b < a:
                raise ConfigError(f"detector: need 0 < th2 < th1 at every speed, got th2={b}, th1={a}")
        for name in ("th_perc", "open_fraction", "release_fraction", "quiet_m", "max_event_m",
                     "roughness_window_m", "onset_fraction", "merge_m"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"detector.{name}: must be > 0, got {getattr(self, name)}")
        for name in ("quiet_s", "echo_tolerance_m", "roughness_k", "onset_delay_s", "min_speed_mps", "roughness_ahead_m"):
            if getattr(self, name) < 0:
                raise ConfigError(f"detector.{name}: must be >= 0, got {getattr(self, name)}")
        if not 0.5 <= self.roughness_quantile < 1.0:
            raise ConfigError(f"detector.roughness_quantile: must be in [0.5, 1), got {self.roughness_quantile}")
        if not self.release_fraction <= self.open_fraction:
            raise ConfigError("detector: release_fraction must be <= open_fraction")

    def th1(self, v: float) -> float:
        return _interp(v, self.speeds_mps, self.th1_mps)

    def th2(self, v: float) -> float:
        return _interp(v, self.speeds_mps, self.th2_mps)


def _interp(x: float, xs: tuple[float, ...], ys: tuple[float, ...]) -> float:
    """``np.interp`` for one scalar on a short table (called every tick: no array round trip)."""
    if x <= xs[0]:
        return float(ys[0])
    if x >= xs[-1]:
        return float(ys[-1])
    i = bisect.bisect_right(xs, x)
    x0, x1, y0, y1 = xs[i - 1], xs[i], ys[i - 1], ys[i]
    return float(y0 + (y1 - y0) * (x - x0) / (x1 - x0))


def classify(v1: float, v2: float, th1: float, th2: float, th_perc: float, leads_down: bool = False) -> str | None:
    """Algorithm 3.1 lines 4–19 for window maxima ``v1``, ``v2`` ≥ 0; ``None`` = no anomaly.

    ``leads_down``: the wheel's first strong move in the event was downward.  A
    speed bump lifts the wheel first, a pothole drops it, so a large event that
    leads down is a pothole even when both sides look alike (the far wheel's ŵ
    picks up the near one's through the body, more so with the plant off the
    vehicle file).
    """
    alike = abs(v1 - v2) < th_perc * min(v1, v2)
    if v1 > th1 or v2 > th1:
        if alike and not leads_down:
            return "speed_bump"
        return "large_pothole_left" if v1 > v2 else "large_pothole_right"
    if v1 > th2 or v2 > th2:
        if alike:
            return "road_joint"
        return "small_pothole_left" if v1 > v2 else "small_pothole_right"
    return None


@dataclass(frozen=True)
class Detection:
    """One labelled anomaly (what becomes a report once located)."""

    label: str
    t_onset: float           # estimated time the front axle reached the leading edge
    s_onset: float           # odometer (m) at that time
    t_end: float
    peak_left_mps: float
    peak_right_mps: float
    speed_mps: float         # mean speed over the event window
    #: the cloud's main cluster it was accepted at, where the model alone would not have reported it
    known_cluster: str | None = None


@dataclass
class DetectorStats:
    events: int = 0
    reported: int = 0
    below_threshold: int = 0
    echoes_suppressed: int = 0
    rough_dropped: int = 0


@dataclass
class _Event:
    samples: list = field(default_factory=list)      # (t, s, v, w1, w2)
    quiet_since_t: float | None = None
    quiet_since_s: float | None = None


@dataclass
class Candidate:
    """A closed event awaiting its decision (merging, roughness context, echo test)."""

    t_onset: float
    s_onset: float
    s_end: float          # last strong sample
    s_close: float        # where the event window closed
    t_end: float
    v1: float
    v2: float
    speed_sum: float
    n: int
    forced: bool
    leads_down: bool = False   # the larger side's ŵ at the first strong sample is negative (the wheel drops first)

    @property
    def peak(self) -> float:
        return max(self.v1, self.v2)

    @property
    def vbar(self) -> float:
        return self.speed_sum / self.n

    def merge(self, other: "Candidate") -> None:
        self.s_end = max(self.s_end, other.s_end)
        self.s_close = max(self.s_close, other.s_close)
        self.t_end = max(self.t_end, other.t_end)
        self.v1 = max(self.v1, other.v1)
        self.v2 = max(self.v2, other.v2)
        self.speed_sum += other.speed_sum
        self.n += other.n
        self.forced = self.forced and other.forced


class AnomalyDetector:
    """Streaming Algorithm 3.1: call :meth:`step` once per tick.

    ``wheelbase_m`` comes from the vehicle file (the rear axle's echo distance).
    A detection is returned once the car is ``roughness_ahead_m`` past it.
    """

    def __init__(self, cfg: DetectorConfig, wheelbase_m: float) -> None:
        if not wheelbase_m > 0:
            raise ConfigError(f"wheelbase must be > 0, got {wheelbase_m}")
        self.cfg = cfg
        self.wheelbase_m = wheelbase_m
        self.stats = DetectorStats()
        self.reset()

    def reset(self) -> None:
        """Forget the current event and history (e.g. after a sensor outage)."""
        self._event: _Event | None = None
        self._history: deque = deque()           # (t, s, v, w1, w2) over the last few metres
        self._rough: deque = deque()              # (s, |w1|, |w2|) over the roughness window
        self._held: list[Candidate] = []
        self._spans: deque = deque(maxlen=64)     # (s_from, s_to) disturbed by reported anomalies, excluded from the RMS
        self._reported: deque = deque(maxlen=16)  # (s_onset, length_m) of reported events
        self._s = 0.0

    def _open_threshold(self, v: float) -> float:
        return self.cfg.open_fraction * self.cfg.th2(v)

    def step(self, t: float, s: float, v: float, w1: float, w2: float, channels: Sequence[float] = (),
             held: tuple[bool, ...] | None = None) -> list[Detection]:
        """Feed one sample (time, odometer, speed, v̂₁, v̂₂); return the detections now decided.

        ``channels`` and ``held`` are the learned decision's (:meth:`WindowDetector.step
        <onboard.detection.window.WindowDetector.step>`, the same call); Algorithm 3.1 decides on ŵ alone."""
        cfg = self.cfg
        self._s = s
        sample = (t, s, v, w1, w2)
        self._history.append(sample)
        while len(self._history) > 400 and self._history[0][1] < s - 3.0:
            self._history.popleft()
        self._rough.append((s, abs(w1), abs(w2)))
        horizon = cfg.roughness_window_m + cfg.roughness_ahead_m + cfg.max_event_m + 10.0
        while self._rough and self._rough[0][0] < s - horizon:
            self._rough.popleft()
        mag = max(abs(w1), abs(w2))
        ev = self._event
        if v < cfg.min_speed_mps:
            if ev is not None:
                self._close(ev)
                self._event = None
        elif ev is None:
            if mag > self._open_threshold(v):
                ev = self._event = _Event()
                ev.samples.extend(h for h in self._history if h[1] >= s - 2.0)
        else:
            ev.samples.append(sample)
            if mag < cfg.release_fraction * cfg.th2(v):
                if ev.quiet_since_t is None or ev.quiet_since_s is None:
                    ev.quiet_since_t, ev.quiet_since_s = t, s
                if t - ev.quiet_since_t >= cfg.quiet_s and s - ev.quiet_since_s >= cfg.quiet_m:
                    self._close(ev)
                    self._event = None
            else:
                ev.quiet_since_t = ev.quiet_since_s = None
            if self._event is not None and s - ev.samples[0][1] > cfg.max_event_m + 2.0:
                self._close(ev, forced=True)      # never quiet: judged on its peak
                self._event = None
        return self._decide(s, final=False)

    def bridge(self, missed: int) -> None:  # noqa: ARG002
        """Detection goes on after a short pause: an event open across it is dropped (as at a restart)."""
        self.reset()

    def flush(self) -> list[Detection]:
        """End of data: close the open event and decide everything held."""
        if self._event is not None:
            self._close(self._event)
            self._event = None
        return self._decide(self._s, final=True)

    # ------------------------------------------------------------------
    def _close(self, ev: _Event, forced: bool = False) -> None:
        cfg = self.cfg
        self.stats.events += 1
        arr = np.asarray(ev.samples, float)
        t, s, v, w1, w2 = arr.T
        a1, a2 = np.abs(w1), np.abs(w2)
        mag = np.maximum(a1, a2)
        ipk = int(np.argmax(mag))
        peak = mag[ipk]
        i0 = ipk
        while i0 > 0 and mag[i0 - 1] >= cfg.onset_fraction * peak:
            i0 -= 1
        strong = np.nonzero(mag >= cfg.onset_fraction * peak)[0]
        vbar = float(v[i0:].mean())
        t_on = float(t[i0] - cfg.onset_delay_s)
        s_on = float(np.interp(t_on, t, s)) if t_on >= t[0] else float(s[i0] - cfg.onset_delay_s * vbar)
        j = int(strong[0])                       # the first strong sample: the wheel's first strong move
        lead = w1[j] if a1[j] >= a2[j] else w2[j]
        cand = Candidate(t_on, s_on, float(s[strong[-1]]), float(s[-1]), float(t[-1]), float(a1[i0:].max()),
                         float(a2[i0:].max()), float(v[i0:].sum()), len(v) - i0, forced, bool(lead < 0.0))
        if self._held and cand.s_onset - self._held[-1].s_onset <= cfg.merge_m:
            self._held[-1].merge(cand)
        else:
            self._held.append(cand)

    def _own_spans(self, c: Candidate) -> list[tuple[float, float]]:
        """The stretch an anomaly disturbs: its own window and the rear axle's echo one wheelbase on."""
        wb = self.wheelbase_m
        return [(c.s_onset - 1.0, c.s_close + 0.5), (c.s_onset + wb - 1.0, c.s_close + wb + 1.0)]

    def _context_level(self, c: Candidate) -> float:
        """Level of |ŵ| around ``c``: the ``roughness_quantile`` of |v̂₁|, |v̂₂| over the context
        window, without ``c``'s own disturbance and that of reported anomalies.

        A quantile, not the RMS: one other event in the window (the next pothole, a
        bump) hardly moves it, while a rough stretch covering more than
        ``1 − roughness_quantile`` of the window raises it to that stretch's level.
        Events that were not reported stay in.
        """
        cfg = self.cfg
        lo, hi = c.s_onset - cfg.roughness_window_m, c.s_close + cfg.roughness_ahead_m
        spans = [sp for sp in list(self._spans) + self._own_spans(c) if sp[1] >= lo and sp[0] <= hi]
        vals = [a for s, a1, a2 in self._rough
                if lo <= s <= hi and not any(x <= s <= y for x, y in spans) for a in (a1, a2)]
        return float(np.quantile(vals, cfg.roughness_quantile)) if vals else 0.0

    def _decide(self, s_now: float, final: bool) -> list[Detection]:
        out: list[Detection] = []
        cfg = self.cfg
        while self._held:
            c = self._held[0]
            open_near = self._event is not None and self._event.samples[0][1] - c.s_onset <= cfg.merge_m
            if not final and (s_now < c.s_close + cfg.roughness_ahead_m or open_near
                              or (len(self._held) == 1 and s_now - c.s_onset <= cfg.merge_m)):
                break
            self._held.pop(0)
            d = self._judge(c)
            if d is not None:
                out.append(d)
        return out

    def _judge(self, c: Candidate) -> Detection | None:
        cfg = self.cfg
        vbar = c.vbar
        th2 = max(cfg.th2(vbar), cfg.roughness_k * self._context_level(c))
        th1 = max(cfg.th1(vbar), th2 * 1.05)
        length = c.s_end - c.s_onset
        for s_prev, len_prev in self._reported:
            if abs(c.s_onset - (s_prev + self.wheelbase_m)) <= cfg.echo_tolerance_m + len_prev:
                self.stats.echoes_suppressed += 1
                return None
        if c.forced and c.peak < th1:
            self.stats.rough_dropped += 1
            return None
        label = classify(c.v1, c.v2, th1, th2, cfg.th_perc, c.leads_down)
        if label is None:
            self.stats.below_threshold += 1
            return None
        self.stats.reported += 1
        self._reported.append((c.s_onset, min(length, 2.0)))
        self._spans.extend(self._own_spans(c))
        return Detection(label, c.t_onset, c.s_onset, c.t_end, c.v1, c.v2, vbar)
