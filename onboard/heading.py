"""The car's yaw angle against the odometer, and a GPS outage's bridge that follows it.

A car without GPS still knows how it turns: the rear wheels of an unsteered axle roll at
``v ∓ ψ̇·L`` on the inside and outside of a turn, so the yaw rate is

    ψ̇ = (ω_RR − ω_RL) · R / (L1 + L2)

with R the wheels' effective radius and L1 + L2 the track (the vehicle file's ``cg_to_left_m`` and
``cg_to_right_m``), positive turning left.  :class:`HeadingTrack` keeps its integral ψ(s) by odometer
reading ``s`` (the front axle's, as the GPS track keys its fixes), with a break wherever the wheel
speeds were missing (the angle turned meanwhile is unknown).

Across a GPS outage the front axle's path has the direction the body had when it had gone about a
wheelbase further: the body points where the rear axle rolls, and the rear axle passes a point of
the path about a wheelbase after the front.  :func:`yaw_bridge` draws the path over the outage, and
over the fixes on either side of it, from that direction, ``D(s) = ∫ exp(i·(ψ(u + lead) + b·u)) du``
in the complex plane, and fits it to those fixes with a similarity (a shift, a rotation for the
heading nobody measured and a scale for the odometer's error: ``z ≈ t + c·D(s)``, linear least
squares in the complex ``t`` and ``c``).  ``b`` is the yaw angle's drift per metre, what unequal
tyre radii give (0.3 % between the rear tyres drifts about 0.002 rad a metre); it is chosen by the
fit, against a prior of ``bias_sd``.  A town's right-angle turn inside an outage then stays a
right-angle turn (a cubic curve between the two sides' directions cuts the corner by metres).
Past the last fix, :func:`yaw_reckon` draws the same path on from the fixes of one side, fitted by a
rotation and a shift, turning by the drift :class:`YawCheck` measured (dead reckoning that follows
the road's bends and corners, not the last fixes' heading).

Wheel speeds need not carry the yaw (a car, or a log, that sends one speed for all four wheels; a
wrong track width): :class:`YawCheck` compares the yaw angle with the GPS course while there are
fixes: where a stretch of road that turned has shown it wrong, the bridge does not follow it (and
before any turn has shown it either way, the GPS track takes its path only where it fits the fixes
as closely as a right one does).

Pure numerics: arrays in, arrays out.
"""
from __future__ import annotations

import math
from bisect import bisect_left, bisect_right
from dataclasses import dataclass

import numpy as np


class HeadingTrack:
    """Yaw angle ψ (rad, positive turning left) by odometer reading, in segments between breaks."""

    def __init__(self, keep_m: float = 4000.0) -> None:
        self.keep_m = keep_m
        self._s: list[float] = []
        self._psi: list[float] = []
        self._breaks: list[float] = []      # odometer readings after which the angle is not known
        self._angle = 0.0
        self._head: tuple[float, float] | None = None   # (s, ψ) of the latest reading, kept or not
        self._broken = True                 # no sample yet: the next one starts a segment

    #: a sample is kept every this many metres of odometer (the bridge's grid is 0.5 m)
    STEP_M = 0.2

    def add(self, s: float, yaw_rate: float, dt: float) -> None:
        """The yaw rate (rad/s) over the last ``dt`` seconds, at odometer ``s`` now."""
        if not (dt > 0 and -math.inf < s < math.inf and -math.inf < yaw_rate < math.inf and dt < math.inf):
            self.gap()
            return
        S = self._s
        if self._broken:
            if S:
                self._breaks.append(S[-1])
            self._broken = False
        else:
            self._angle += yaw_rate * dt
        if S and s < S[-1] + self.STEP_M:        # within a step of the last sample: the angle goes on
            if s >= S[-1]:
                self._head = (s, self._angle)
            return
        self._head = None
        self._s.append(s)
        self._psi.append(self._angle)
        if self._s[-1] - self._s[0] > 2 * self.keep_m:
            cut = bisect_left(self._s, self._s[-1] - self.keep_m)
            del self._s[:cut], self._psi[:cut]
            self._breaks = [b for b in self._breaks if b >= self._s[0]]

    def gap(self) -> None:
        """No yaw rate this tick: the angle turned until the next one is not known."""
        self._broken = True

    @property
    def last_s(self) -> float | None:
        """The odometer reading of the latest reading (the kept samples may end up to ``STEP_M`` before)."""
        if self._head is not None:
            return self._head[0]
        return self._s[-1] if self._s else None

    def unbroken_from(self, s: float) -> float | None:
        """The first odometer reading of the unbroken stretch of angle that holds ``s`` (None before
        any sample): from there to ``s`` the angle is known, if ``s`` is within it."""
        if not self._s:
            return None
        i = bisect_left(self._breaks, s)
        if i == 0:
            return self._s[0]
        j = bisect_right(self._s, self._breaks[i - 1])
        return self._s[j] if j < len(self._s) else (self._head[0] if self._head is not None else None)

    def covers(self, s0: float, s1: float) -> bool:
        """True when ψ is known, unbroken, from ``s0`` to ``s1``."""
        last = self.last_s
        if last is None or self._s[0] > s0 or last < s1:
            return False
        i = bisect_right(self._breaks, s0)
        return not (i < len(self._breaks) and self._breaks[i] < s1)

    def angles(self, s: np.ndarray) -> np.ndarray:
        """ψ at odometer readings ``s`` (ascending; interpolated, held at the ends)."""
        lo = bisect_left(self._s, float(s[0])) - 1
        hi = bisect_right(self._s, float(s[-1])) + 1
        lo, hi = max(lo, 0), min(hi, len(self._s))
        xs, ys = self._s[lo:hi], self._psi[lo:hi]
        if self._head is not None and hi == len(self._s):
            xs, ys = xs + [self._head[0]], ys + [self._head[1]]
        return np.interp(s, xs, ys)


def rear_yaw_rate(omega_rl: float, omega_rr: float, radius_m: float, track_m: float) -> float:
    """ψ̇ (rad/s, positive left) from the rear wheels' angular speeds: (ω_RR − ω_RL)·R / track."""
    return (omega_rr - omega_rl) * radius_m / track_m


@dataclass(frozen=True)
class BridgeCurve:
    """A bridged stretch of path: east, north (m, the GPS track's local plane) and the direction of
    travel (rad, counter-clockwise from east) at odometer readings ``s``."""

    s: np.ndarray
    east: np.ndarray
    north: np.ndarray
    direction: np.ndarray
    bias_per_m: float        # the yaw drift the fit chose
    scale: float             # metres of path per metre of odometer
    rms_m: float             # the fit's residual over the fixes

    def at(self, s: float) -> tuple[float, float, float]:
        """(east, north, direction) at odometer ``s``."""
        d = np.interp(s, self.s, np.unwrap(self.direction)) if len(self.s) > 1 else float(self.direction[0])
        return float(np.interp(s, self.s, self.east)), float(np.interp(s, self.s, self.north)), float(d)


def yaw_bridge(fix_s: np.ndarray, fix_e: np.ndarray, fix_n: np.ndarray, grid_s: np.ndarray,
               psi: np.ndarray, bias_sd: float = 0.002, fix_sd_m: float = 1.0,
               n_bias: int = 41, bias_mean: float = 0.0, unit_scale: bool = False) -> BridgeCurve:
    """The path over ``grid_s`` (odometer readings, ascending, spanning ``fix_s``) whose direction is
    ``psi`` (the yaw angle a wheelbase on, at each of ``grid_s``) plus a drift ``b·s``, fitted to the
    fixes ``fix_s, fix_e, fix_n`` on both sides of an outage by a similarity (module docstring).

    ``b`` is taken from ``n_bias`` values over ``bias_mean`` ± 3·``bias_sd`` rad/m (``bias_mean``: the
    drift :class:`YawCheck` measured, else 0), the one with the least
    ``Σ|residual|²/fix_sd_m² + ((b − bias_mean)/bias_sd)²``; ``bias_sd`` 0 takes ``bias_mean`` alone.
    (Refining the best drift on a grid five and 25 times finer moved the largest errors at features
    both ways, 7.6 → 9.3 m on the second set's 30–60 s outages and 11.1 → 7.1 m in town: the fixes,
    not the grid, limit it.)
    ``unit_scale``: a rotation and a shift only, a metre of odometer a metre of path (what
    :func:`yaw_reckon` fits to the fixes of one side, where a scale is poorly known)."""
    fix_s, grid_s, psi = np.asarray(fix_s, float), np.asarray(grid_s, float), np.asarray(psi, float)
    z = np.asarray(fix_e, float) + 1j * np.asarray(fix_n, float)
    if len(fix_s) < 2 or len(grid_s) < 2:
        raise ValueError("yaw_bridge needs at least two fixes and two grid points")
    u = grid_s - grid_s[0]
    du = np.diff(grid_s)
    zm = z.mean()
    zc = z - zm
    bs = bias_mean + (np.linspace(-3 * bias_sd, 3 * bias_sd, n_bias) if bias_sd > 0 else np.zeros(1))
    # D for every drift at once: rows are drifts, columns the grid (trapezoidal integral of exp(iθ))
    ph = np.exp(1j * (psi[None, :] + bs[:, None] * u[None, :]))
    D = np.concatenate([np.zeros((len(bs), 1), complex),
                        np.cumsum(0.5 * (ph[:, 1:] + ph[:, :-1]) * du[None, :], axis=1)], axis=1)
    Df = np.stack([np.interp(fix_s, grid_s, Dr.real) + 1j * np.interp(fix_s, grid_s, Dr.imag) for Dr in D])
    # z ≈ t + c·D: per drift, least squares in (t, c), closed form around the means
    dm = Df.mean(axis=1)
    Dc = Df - dm[:, None]
    den = np.sum(np.abs(Dc) ** 2, axis=1)
    c = np.sum(np.conj(Dc) * zc[None, :], axis=1) / np.where(den > 0, den, 1.0)
    if unit_scale:
        c = np.where(np.abs(c) > 0, c / np.where(np.abs(c) > 0, np.abs(c), 1.0), 1.0 + 0j)
    resid = zc[None, :] - c[:, None] * Dc
    cost = np.sum(np.abs(resid) ** 2, axis=1) / fix_sd_m ** 2
    if bias_sd > 0:
        cost = cost + ((bs - bias_mean) / bias_sd) ** 2
    k = int(np.argmin(cost))
    ck = c[k]
    t = zm - ck * dm[k]
    path = t + ck * D[k]
    direction = np.angle(ck) + psi + bs[k] * u
    return BridgeCurve(grid_s, path.real, path.imag, direction, float(bs[k]), float(abs(ck)),
                       float(np.sqrt(np.mean(np.abs(resid[k]) ** 2))))


def yaw_reckon(fix_s: np.ndarray, fix_e: np.ndarray, fix_n: np.ndarray, grid_s: np.ndarray,
               psi: np.ndarray, drift_per_m: float = 0.0) -> BridgeCurve:
    """Dead reckoning along the yaw angle after the last fix: the path whose direction is ``psi``
    (the yaw angle a wheelbase on, at each of ``grid_s``, which runs from the first fix to where the
    car is wanted) plus the drift ``drift_per_m``·s that :class:`YawCheck` measured, fitted to the
    fixes ``fix_s, fix_e, fix_n`` before the outage by a rotation and a shift (:func:`yaw_bridge`
    with ``unit_scale``: one side's fixes pin the heading nobody measured, not the odometer's scale).
    A straight line through the last fixes, the dead reckoning before, leaves a bend's road by the
    bend's sagitta: 50 m a median 200–400 m into an outage on the simulated open road."""
    return yaw_bridge(fix_s, fix_e, fix_n, grid_s, psi, bias_sd=0.0, bias_mean=drift_per_m, unit_scale=True)


class YawCheck:
    """Whether the wheel speeds' yaw angle follows the car's course over the ground, judged on the
    GPS track while it has fixes.

    Every ``step_m`` of fixes without a gap, the track gives its course (the direction of a line
    fitted to the last ``step_m`` of fixes) and the yaw angle there; over the last ``window`` such
    pairs, ``course − ψ`` should be a constant (the heading nobody measured) plus a drift per metre
    (unequal tyres; measured for dead reckoning over the last ``drift_window`` pairs,
    :meth:`drift_estimate`).  A window decides where its course turned more than a steady drift would (a
    drift explains a long steady bend as well as unequal tyres do): by an rms of at least
    ``min_turn_rad`` about its own straight line in ``s``.  The yaw angle follows (True) where the
    rms of ``course − ψ`` about its line is at most ``max_sd_rad`` and at most ``max_share`` of the
    course's own; not (False: wheel speeds that carry no yaw, or a wrong one) where it is more than
    ``max_sd_rad`` or at least ``wrong_share`` of the course's own (an angle that carries no yaw
    leaves all of it: a share of 1).  In between, the window does not decide: the GPS course of
    20 m of fixes is itself ±0.04 rad (metre-level GPS error), so on a road that turned little
    more than ``min_turn_rad`` a right angle's share is about 0.35 too, and a single threshold
    flipped the verdict back and forth on healthy wheel speeds.  The verdict holds until a later
    deciding window decides otherwise.  Before any has (a straight road so far), :attr:`follows`
    is None: nothing says the angle is right.
    Pure numerics."""

    def __init__(self, step_m: float = 20.0, window: int = 40, min_turn_rad: float = 0.1,
                 max_sd_rad: float = 0.1, max_share: float = 0.35, wrong_share: float = 0.7,
                 drift_window: int = 200) -> None:
        if not 0 < max_share < wrong_share:
            raise ValueError(f"YawCheck: need 0 < max_share < wrong_share, got {max_share}, {wrong_share}")
        if not 5 <= window <= drift_window:
            raise ValueError(f"YawCheck: need 5 <= window <= drift_window, got {window}, {drift_window}")
        self.step_m, self.window, self.drift_window = step_m, window, drift_window
        self.min_turn_rad, self.max_sd_rad, self.max_share = min_turn_rad, max_sd_rad, max_share
        self.wrong_share = wrong_share
        self._s: list[float] = []
        self._course: list[float] = []
        self._psi: list[float] = []
        self.follows: bool | None = None
        self.drift_per_m = 0.0          # the last deciding window's drift
        self.sd_rad = math.nan          # and its residual
        #: the drift over the last ``drift_window`` pairs (4 km), deciding or not: the slope of
        #: ``course − ψ``, as well measured on a straight road as on a winding one, and a property of
        #: the tyres, not of the road; what dead reckoning after the last fix turns by
        self.recent_drift_per_m = 0.0
        self.recent_drift_se = math.inf   # its standard error (from the pairs' scatter about the line)

    @staticmethod
    def _line(S: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(intercept, slope) of the least-squares line of ``y`` in ``S``, and the residuals."""
        A = np.column_stack([np.ones_like(S), S])
        coef, *_ = np.linalg.lstsq(A, y, rcond=None)
        return coef, y - A @ coef

    def add(self, s: float, course_rad: float, psi_rad: float) -> None:
        """One pair at odometer ``s``: the GPS course and the yaw angle (rad, counter-clockwise)."""
        if self._course:
            # unwrap against the last pair turned by the yaw angle since: across a GPS outage the road
            # may turn by more than half a turn between two pairs (a town's corners), which the course
            # alone cannot tell from turning the other way (an angle without yaw: against the last pair)
            expect = self._course[-1] + (psi_rad - self._psi[-1])
            course_rad = expect + math.remainder(course_rad - expect, 2 * math.pi)
        self._s.append(s)
        self._course.append(course_rad)
        self._psi.append(psi_rad)
        if len(self._s) > self.drift_window:
            del self._s[0], self._course[0], self._psi[0]
        if len(self._s) < 5:
            return
        S_all = np.asarray(self._s) - self._s[0]
        d_all = np.asarray(self._course) - np.asarray(self._psi)
        coef, r = self._line(S_all, d_all)
        self.recent_drift_per_m = float(coef[1])
        self.recent_drift_se = float(np.sqrt(np.sum(r * r) / (len(S_all) - 2) / np.sum((S_all - S_all.mean()) ** 2)))
        k = max(len(S_all) - self.window, 0)              # the verdict's window: the last ``window`` pairs
        S, c = S_all[k:], np.asarray(self._course[k:])
        own, rc = self._line(S, c)
        turned = float(np.sqrt(np.mean(rc * rc)))
        if turned < self.min_turn_rad:
            return            # a course that a drift alone explains (straight, or one steady bend): no evidence
        coef, r = self._line(S, d_all[k:])
        sd = float(np.sqrt(np.mean(r * r)))
        if sd <= min(self.max_sd_rad, self.max_share * turned):
            verdict = True
        elif sd > self.max_sd_rad or sd >= self.wrong_share * turned:
            verdict = False
        else:
            return            # between the two: GPS course noise as much as a wrong angle
        self.sd_rad, self.drift_per_m = sd, float(coef[1])
        self.follows = verdict

    def drift_estimate(self, prior_sd: float = 0.001) -> float:
        """The yaw drift per metre to dead-reckon by: the one over the last ``drift_window`` pairs,
        shrunk toward 0 by its standard error against a prior of ``prior_sd`` rad/m (0.001: a rear tyre
        0.15 % larger than the other).  On the simulated drives 13 pairs (260 m of fixes) measure it to
        about ±0.00013 rad/m by their scatter and 40 pairs (800 m) to about ±0.00003; the course's
        errors are correlated, so the true errors are about twice these."""
        se = self.recent_drift_se
        if not math.isfinite(se):
            return 0.0
        return self.recent_drift_per_m * prior_sd ** 2 / (prior_sd ** 2 + se ** 2)

    def reset_window(self) -> None:
        """A break in the yaw angle: pairs before it do not compare with those after."""
        self._s.clear(); self._course.clear(); self._psi.clear()
