"""The onboard step: snapshot → estimator → observer → Algorithm 3.1 → located reports.

:class:`OnboardPipeline` is the code that runs on every tick, live or on a
log.  It takes the tick time from its caller and never reads a clock, so a
replay is deterministic and the live runtime shares this path.

Per tick:

1. the tracker's :class:`~onboard.signals.Snapshot` (latest value and age of
   each signal);
2. if a required signal (the model's outputs and ``VehicleSpeed``) is stale
   or missing, detection pauses (an open event is dropped, the roughness
   integral restarts); when they are all back, the estimator and observer
   restart and detection resumes after ``warmup_s`` — or, after a pause of at
   most ``coast_s`` (a burst of lost frames), the estimator and observer go on
   from their state (bias estimates kept) and the detector from its buffer (the
   missed ticks filled in, :meth:`~onboard.detection.window.WindowDetector.bridge`),
   with no warm-up;
3. the damping mode in force (``DampingModeActual``; the vehicle's
   ``default_mode`` until the damper ECU reports one) selects gain and c_s, and
   the learned decision's template banks where its model holds one per mode;
4. x̂ (JDP or KF), ŵ = [v̂₁, v̂₂] (observer 3.5), the odometer and GPS track;
5. Algorithm 3.1 and the roughness accumulator; detections wait for a GPS fix
   after them (at most ``gps_wait_s``) and become reports.

The cloud's map of confirmed anomalies (:meth:`OnboardPipeline.set_known_anomalies`; the
``--known-clusters`` snapshot of ``onboard replay`` and ``onboard run``) reaches the learned decision through the GPS track: a
candidate is near a known anomaly when the position of its onset, on the track, lies within
``detector.known_radius_m`` of one, and is then judged against ``detector.known_threshold``.
"""
from __future__ import annotations

import dataclasses
import logging
import math
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from onboard.config import PipelineConfig
from onboard.detection.algorithm31 import AnomalyDetector, Detection
from onboard.detection.known import KnownAnomalies
from onboard.detection.roughness import RoughnessAccumulator, RoughnessSegment
from onboard.detection.select import make_detector
from onboard.detection.window import WindowDetector
from onboard.estimation import InputObserver, make_estimator
from onboard.estimation.load_transfer import LoadTransfer
from onboard.heading import HeadingTrack, rear_yaw_rate
from onboard.positioning import GpsTrack, Odometer
from onboard.reports import Report, make_report_id
from onboard.signals import SignalValue, Snapshot
from onboard.vehicle import Vehicle

log = logging.getLogger(__name__)

#: the wheel speeds the load transfer reads its yaw rate from (the rear wheels do not steer)
YAW_WHEELS = ("WheelSpeedRL", "WheelSpeedRR")


@dataclass
class TickOutput:
    """What one tick produced (for recording and plotting)."""

    t: float
    active: bool
    x_hat: np.ndarray | None = None
    w_hat: np.ndarray | None = None
    mode: int = 0
    reports: list[Report] = field(default_factory=list)
    segments: list[RoughnessSegment] = field(default_factory=list)


@dataclass
class PipelineStats:
    ticks: int = 0
    active_ticks: int = 0
    paused_ticks: int = 0
    pauses: int = 0
    restarts: int = 0
    resumes: int = 0                     # pauses short enough to go on from the estimator's state
    detections: int = 0
    reports: int = 0
    unlocated: int = 0
    dead_reckoned: int = 0
    known_accepted: int = 0              # candidates accepted only because the cloud's map has an anomaly there
    by_label: dict[str, int] = field(default_factory=dict)


class OnboardPipeline:
    """Estimation and detection for one vehicle at a fixed tick period."""

    def __init__(self, vehicle: Vehicle, cfg: PipelineConfig,
                 detector: AnomalyDetector | WindowDetector | None = None) -> None:
        """``detector`` replaces the one ``cfg.detector.decision`` selects (the detector trainer
        passes a :class:`~onboard.detection.window.WindowDetector` that collects candidates)."""
        self.vehicle = vehicle
        self.cfg = cfg
        T = cfg.runtime.period_s
        self.estimator = make_estimator(vehicle, cfg.estimator, T)
        self._forces = bool(cfg.estimator.force_walk)
        self.observer = InputObserver(vehicle, cfg.observer.gamma, T,
                                      known_inputs=cfg.estimator.load_transfer or self._forces)
        #: the load transfer's known input (estimator.load_transfer), else None
        self.load = LoadTransfer(vehicle, T) if cfg.estimator.load_transfer else None
        self._yaw_wheels = bool(self.load is not None and vehicle.sensors.wheel_speeds)
        self.detector = detector if detector is not None else make_detector(cfg.detector, vehicle, cfg.estimator.kind, T)
        self.channels: tuple[str, ...] = getattr(self.detector, "channels", ())   # the learned decision's
        self.roughness = RoughnessAccumulator(cfg.roughness.segment_m)
        self.odometer = Odometer()
        #: the yaw angle by odometer from the rear wheel speeds (runtime.yaw_bridge), else None
        self.heading = HeadingTrack() if cfg.runtime.yaw_bridge and vehicle.sensors.wheel_speeds else None
        self._heading_t: float | None = None
        self._track_m = vehicle.cg_to_left_m + vehicle.cg_to_right_m
        self._wheel_r = vehicle.effective_radius_m
        self.gps = GpsTrack(heading=self.heading, heading_lead_m=vehicle.wheelbase_m)
        self._yaw_follows: bool | None = None      # the GPS track's yaw check, as last logged
        self.outputs = self.estimator.outputs
        self.required = tuple(self.outputs) + ("VehicleSpeed",) + tuple(
            c for c in self.channels if c not in self.outputs)
        self.stats = PipelineStats()
        self._active = False
        self._paused_at: float | None = None       # when detection paused (None: never ran, or restarted)
        self._missed = 0                           # ticks paused since then
        self._warm_until = -math.inf
        self._pending: list[Detection] = []
        #: closed roughness segments (and when) waiting for a fix after their end, as reports do
        self._pending_segs: list[tuple[RoughnessSegment, float]] = []
        self._last_fix_age_key: float | None = None
        self._mode = vehicle.default_mode
        if isinstance(self.detector, WindowDetector):
            self.detector.set_damping_mode(self._mode)        # its template banks follow the mode too
        self._y = np.zeros(len(self.outputs))
        self.known: KnownAnomalies | None = None

    def set_known_anomalies(self, known: KnownAnomalies | None) -> bool:
        """Use the cloud's map of confirmed anomalies from now on (None: no map). Returns whether the
        decision uses it: only the learned one can (its probability has a lower threshold to go to),
        and not with ``detector.known_threshold = 0``."""
        self.known = known
        det = self.detector
        uses = (known is not None and len(known) > 0 and self.cfg.detector.known_threshold > 0
                and isinstance(det, WindowDetector) and det.model is not None)
        if isinstance(det, WindowDetector):
            det.known_threshold_at = self._known_threshold if uses else None
        if uses:
            assert known is not None
            log.info("the cloud's map: %d confirmed anomalies; a candidate within %.0f m of one is judged "
                     "against %.2f", len(known), self.cfg.detector.known_radius_m, self.cfg.detector.known_threshold)
        elif known is not None and len(known):
            log.warning("the cloud's map (%d anomalies) is not used: it needs the learned decision and "
                        "detector.known_threshold > 0", len(known))
        return uses

    def _known_threshold(self, s: float) -> tuple[float, str] | None:
        """The threshold at odometer ``s`` (a candidate's onset) and the cluster id where the map has a
        confirmed anomaly within ``known_radius_m`` of its position on the GPS track; None elsewhere."""
        pos, known = self.gps.position(s), self.known
        if pos is None or known is None:
            return None
        dc = self.cfg.detector
        hit = known.within(pos.lat, pos.lon, dc.known_radius_m)
        return (dc.known_threshold, hit.cluster_id) if hit is not None else None

    def _wheels(self, vals: Mapping[str, SignalValue]) -> tuple[float | None, float | None]:
        """The rear wheel speeds of this tick for the yaw rate, (None, None) where the car has none or
        either is not valid (the load transfer then gives the pitch share alone)."""
        if not self._yaw_wheels:
            return None, None
        rl, rr = vals.get(YAW_WHEELS[0]), vals.get(YAW_WHEELS[1])
        if rl is None or rr is None or not rl[2] or not rr[2]:
            return None, None
        return rl[0], rr[0]

    def _update_heading(self, vals: Mapping[str, SignalValue], t: float) -> None:
        """The yaw angle on by this tick's rear wheel speeds (:mod:`onboard.heading`); a break in it
        where either is missing or stale."""
        hd = self.heading
        if hd is None:
            return
        rl, rr = vals.get(YAW_WHEELS[0]), vals.get(YAW_WHEELS[1])
        if rl is None or rr is None or not rl[2] or not rr[2]:
            if self._heading_t is not None and t - self._heading_t > self.cfg.runtime.coast_s:
                hd.gap()                 # longer than a coast: the angle turned meanwhile is not known
                self._heading_t = None
            return
        last, self._heading_t = self._heading_t, t
        if last is None:
            hd.gap()
            return
        # across a short loss (up to coast_s) the yaw rate is taken as now
        hd.add(self.odometer.now, rear_yaw_rate(rl[0], rr[0], self._wheel_r, self._track_m), t - last)

    @staticmethod
    def wanted_signals(vehicle: Vehicle, cfg: PipelineConfig | None = None) -> list[str]:
        """Contract signals the pipeline reads for ``vehicle`` under ``cfg`` (None: the defaults): the
        half-car's outputs, the speed, then the car's other deflections (the learned decision's
        window), GPS and the damping mode; with ``estimator.load_transfer`` or ``runtime.yaw_bridge``,
        the rear wheel speeds (the yaw rate) where the car has them."""
        from onboard.halfcar import build_halfcar
        cfg = cfg or PipelineConfig()
        outs = list(build_halfcar(vehicle).outputs)
        more = [f"SuspDefl{c}" for c in vehicle.sensors.susp_defl if f"SuspDefl{c}" not in outs]
        if (cfg.estimator.load_transfer or cfg.runtime.yaw_bridge) and vehicle.sensors.wheel_speeds:
            more += list(YAW_WHEELS)
        return outs + ["VehicleSpeed"] + more + ["GpsLatitude", "GpsLongitude", "GpsFixValid", "DampingModeActual"]

    @staticmethod
    def auxiliary_signals(vehicle: Vehicle, cfg: PipelineConfig | None = None) -> list[str]:
        """Of :meth:`wanted_signals`, those only the GPS bridge reads (the rear wheel speeds, where the
        estimator does not take them): the tick phase need not avoid their frames
        (:class:`~onboard.signals.SignalTracker`'s ``auxiliary``)."""
        cfg = cfg or PipelineConfig()
        if cfg.runtime.yaw_bridge and not cfg.estimator.load_transfer and vehicle.sensors.wheel_speeds:
            return list(YAW_WHEELS)
        return []

    # ------------------------------------------------------------------
    def step(self, snap: Snapshot) -> TickOutput:
        t = snap.t
        st = self.stats
        st.ticks += 1
        vals = snap.values
        out = TickOutput(t, False, None, None, self._mode, [], [])
        self._update_mode(vals, t)
        sv = vals.get("VehicleSpeed")
        if sv is not None and sv[2]:
            self.odometer.update(t, max(sv[0], 0.0))
        self._update_heading(vals, t)
        self._update_gps(vals, t)
        for n in self.required:
            sv = vals.get(n)
            if sv is None or not sv[2]:
                return self._pause(t, vals, out)
        if not self._active:
            rt = self.cfg.runtime
            if self._paused_at is not None and t - self._paused_at <= rt.coast_s:
                st.resumes += 1
                log.info("t=%.2f: signals back after %.2f s, estimator goes on", t, t - self._paused_at)
                self.detector.bridge(self._missed)
            else:
                if st.active_ticks or st.pauses:
                    st.restarts += 1
                    log.info("t=%.2f: signals back, estimator restarted", t)
                self.estimator.reset()
                self.observer.reset()
                self.detector.reset()
                if self.load is not None:
                    self.load.reset()
                self._warm_until = t + rt.warmup_s
            self._active = True
            self._paused_at = None
        st.active_ticks += 1
        y = self._y
        for i, name in enumerate(self.outputs):        # all valid: required holds the outputs
            y[i] = vals[name][0]
        mode = self._mode
        # fresh arrays every tick (the estimators' steps return new ones), so the output keeps them
        u = None
        if self.load is not None:
            u = self.load.step(vals["VehicleSpeed"][0], *self._wheels(vals))
        x_hat = self.estimator.step(y, mode, u)
        rerun = self.estimator.take_rerun()
        if rerun:                   # the settling window's end: the observer goes over it again
            self.observer.reset()
            for xr, mr, ur, fr in rerun[:-1]:
                self.observer.step(xr, mr, self._observer_input(ur, fr))
        if self._forces:            # what the estimator holds of a steady force, beside the known input
            u = self._observer_input(u, self.estimator.force)
        w_hat = self.observer.step(x_hat, mode, u)
        out.active = True
        out.x_hat = x_hat
        out.w_hat = w_hat
        out.mode = mode
        if t >= self._warm_until:
            s = self.odometer.now
            v = vals["VehicleSpeed"][0]
            w1, w2 = float(w_hat[0]), float(w_hat[1])
            hs = snap.held                       # no frame for this tick: the value repeats
            held = tuple(c in hs for c in self.channels) if hs else None
            dets = self.detector.step(t, s, v, w1, w2, [vals[c][0] for c in self.channels], held)
            if dets:
                st.detections += len(dets)
                self._pending.extend(dets)
                if self.known is not None:
                    st.known_accepted = getattr(self.detector.stats, "known_accepted", 0)
            self._pending_segs.extend((g, t) for g in self.roughness.step(t, s, v, w1, w2))
        if self._pending_segs:
            out.segments = self._release_segments(t, final=False)
        if self._pending:
            out.reports = self._resolve(t, final=False)
        return out

    def _observer_input(self, u: np.ndarray | None, force: np.ndarray) -> np.ndarray | None:
        """The observer's known input: the load transfer's ``u`` (if any) plus, with force states,
        the force the estimator holds."""
        if not self._forces:
            return u
        return force if u is None else u + force

    def _pause(self, t: float, vals: Mapping[str, SignalValue], out: TickOutput) -> TickOutput:
        """A required signal is stale or missing: detection pauses (the roughness integral restarts);
        the detector keeps what it holds for ``coast_s`` in case the signals come back (a burst of lost
        frames), then drops it (an open event, the candidates waiting); what waits for a GPS fix is
        still located."""
        st = self.stats
        if self._active:
            missing = [n for n in self.required if not (n in vals and vals[n][2])]
            log.warning("t=%.2f: detection paused, stale or missing: %s", t, ", ".join(missing))
            st.pauses += 1
            self.roughness.gap()
            self._paused_at = t if t >= self._warm_until else None     # a pause in the warm-up restarts
            self._missed = 0
        elif self._paused_at is not None and t - self._paused_at > self.cfg.runtime.coast_s:
            self.detector.reset()           # too long to go on: what waited is dropped, the estimator restarts
            self._paused_at = None
        self._missed += 1
        self._active = False
        st.paused_ticks += 1
        if self._pending_segs:
            out.segments = self._release_segments(t, final=False)
        out.reports = self._resolve(t, final=False)
        return out

    def finish(self, t: float) -> TickOutput:
        """End of data: close the open event and the last segment, locate what is pending."""
        out = TickOutput(t=t, active=False, mode=self._mode)
        dets = self.detector.flush()
        self.stats.detections += len(dets)
        self.stats.known_accepted = getattr(self.detector.stats, "known_accepted", 0)
        self._pending.extend(dets)
        self._pending_segs.extend((g, t) for g in self.roughness.flush())
        out.segments = self._release_segments(t, final=True)
        out.reports = self._resolve(t, final=True)
        return out

    def _release_segments(self, t: float, final: bool) -> list[RoughnessSegment]:
        """The closed segments, in order, whose end a GPS fix after it can place (its end is the next
        one's start: both placed by the same fit, not the end by dead reckoning past the last fix), or
        that waited ``runtime.gps_wait_s`` (or all, at the end of data)."""
        k = 0
        for seg, t_closed in self._pending_segs:
            if not (final or self.gps.resolvable(seg.s_end_m) or t - t_closed >= self.cfg.runtime.gps_wait_s):
                break
            k += 1
        done, self._pending_segs = self._pending_segs[:k], self._pending_segs[k:]
        return [self._locate(g) for g, _ in done]

    def _locate(self, seg: RoughnessSegment) -> RoughnessSegment:
        """Attach the GPS positions of a segment's ends and its heading (for the cloud's road preview)."""
        a, b = self.gps.position(seg.s_start_m), self.gps.position(seg.s_end_m)
        if a is None or b is None:
            return seg
        heading = None
        if (a.lat, a.lon) != (b.lat, b.lon):
            de = math.radians(b.lon - a.lon) * math.cos(math.radians(a.lat))
            heading = math.degrees(math.atan2(de, math.radians(b.lat - a.lat))) % 360.0
        return dataclasses.replace(seg, lat=a.lat, lon=a.lon, lat_end=b.lat, lon_end=b.lon, heading_deg=heading)

    # ------------------------------------------------------------------
    def _update_mode(self, vals: Mapping[str, SignalValue], t: float) -> None:
        sv = vals.get("DampingModeActual")
        if sv is not None and sv[2]:
            m = int(round(sv[0]))
            if m != self._mode and 0 <= m < self.vehicle.n_modes:
                log.info("t=%.2f: damping mode %d -> %d", t, self._mode, m)
                self._mode = m
                if isinstance(self.detector, WindowDetector):
                    self.detector.set_damping_mode(m)

    def _update_gps(self, vals: Mapping[str, SignalValue], t: float) -> None:
        fix, lat_sv, lon_sv = vals.get("GpsFixValid"), vals.get("GpsLatitude"), vals.get("GpsLongitude")
        if fix is None or lat_sv is None or lon_sv is None or not (fix[2] and lat_sv[2] and lon_sv[2]):
            return
        if fix[0] < 0.5:
            return
        t_fix = t - lat_sv[1]
        if self._last_fix_age_key is not None and t_fix <= self._last_fix_age_key:
            return
        lat, lon = lat_sv[0], lon_sv[0]
        if lat == 0.0 and lon == 0.0:
            return
        self._last_fix_age_key = t_fix
        self.gps.add_fix(self.odometer.at(t_fix), lat, lon)
        chk = self.gps.yaw_check
        if chk is not None and chk.follows is not self._yaw_follows:
            self._yaw_follows = chk.follows
            if chk.follows:
                log.info("t=%.2f: the rear wheel speeds' yaw follows the GPS course (rms %.3f rad, drift %.5f "
                         "rad/m): GPS outages are bridged along it", t, chk.sd_rad, chk.drift_per_m)
            else:
                log.warning("t=%.2f: the rear wheel speeds' yaw does not follow the GPS course (rms %.3f rad): "
                            "GPS outages are bridged by a curve between the fixes", t, chk.sd_rad)

    def _resolve(self, t: float, final: bool) -> list[Report]:
        if not self._pending:
            return []
        done: list[Report] = []
        keep: list[Detection] = []
        for d in self._pending:
            waited = t - d.t_end
            if not (self.gps.resolvable(d.s_onset) or final or waited >= self.cfg.runtime.gps_wait_s):
                keep.append(d)
                continue
            pos = self.gps.position(d.s_onset)
            if pos is None:
                self.stats.unlocated += 1
                log.info("t=%.2f: %s not reported: no GPS fix to locate it", d.t_onset, d.label)
                continue
            if pos.method in ("dead_reckoning", "yaw_dead_reckoning"):
                self.stats.dead_reckoned += 1
            rid = make_report_id(self.cfg.runtime.vehicle_id, d.t_onset, d.label)
            rep = Report(rid, self.cfg.runtime.vehicle_id, d.t_onset, pos.lat, pos.lon, d.label, d.speed_mps,
                         d.peak_left_mps, d.peak_right_mps, pos.method, d.known_cluster)
            self.stats.reports += 1
            self.stats.by_label[d.label] = self.stats.by_label.get(d.label, 0) + 1
            done.append(rep)
        self._pending = keep
        return done
