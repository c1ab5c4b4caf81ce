"""Where the front axle was at a given time: GPS fixes against the odometer.

The runtime integrates ``VehicleSpeed`` into an odometer ``s(t)`` and keeps the
valid GPS fixes as ``(s, east, north)`` in a local tangent plane.  The position
at a past time is found by odometer, not by clock:

* between fixes (the common case) a local straight-line fit of east/north
  against ``s`` over the fixes within ``fit_half_window_m`` — it averages GPS
  white noise and stays right through a speed change;
* across an outage up to ``max_bridge_m`` long, a cubic Hermite curve in ``s``
  between the two sides of the outage: each side's point and direction come
  from a straight-line fit over its fixes within ``2 · fit_half_window_m`` of
  the outage, taken at the middle of those fixes, so the bridge follows a bend
  the road takes during the outage (a chord across 250 m of a 400 m-radius
  bend misses the road by 20 m in its middle; the curve by 0.4 m);
* across such an outage, where the car's yaw angle is known over it (the rear wheel speeds,
  :mod:`onboard.heading`), the path that angle draws, fitted to the fixes on both sides: it
  keeps a town's right-angle turn inside an outage (the cubic cuts the corner by metres).  Not
  where :class:`~onboard.heading.YawCheck` has seen the angle fail to follow the GPS course
  through a turn, and before it has seen any turn only where the fit is as close as a right one;
  and so across an outage longer than a cubic can span, up to ``max_yaw_bridge_m`` (2 km);
* after the last fix (outage not yet over, or longer than that), dead reckoning by the distance
  travelled: where the yaw angle is known from the fixes on, along it (:func:`onboard.heading.yaw_reckon`,
  fitted to the last ``RECKON_FIT_M`` of fixes; not where the check has shown the angle wrong), else
  along the heading of the last fixes.

A query can say how long to wait for later fixes (:meth:`GpsTrack.resolvable`):
the runtime holds a report until its position can be interpolated (across an
outage: until the fixes after it reach a fit window past it) or the wait ran out.  Pure numerics; time is passed in.
"""
from __future__ import annotations

import math
from bisect import bisect_left, bisect_right
from collections import deque
from dataclasses import dataclass

import numpy as np

from onboard.heading import BridgeCurve, HeadingTrack, YawCheck, yaw_bridge, yaw_reckon

EARTH_R = 6_378_137.0


@dataclass(frozen=True)
class Position:
    lat: float
    lon: float
    method: str          # "fit", "bridge", "yaw_bridge", "dead_reckoning", "yaw_dead_reckoning"
    heading_deg: float | None = None   # direction of travel, clockwise from north (from the fit's slope)


class Odometer:
    """Distance travelled: trapezoidal integration of speed samples at caller-given times."""

    def __init__(self) -> None:
        self.t: deque[float] = deque(maxlen=200_000)
        self.s: deque[float] = deque(maxlen=200_000)
        self._last_v: float | None = None

    def update(self, t: float, speed: float) -> float:
        if not self.t:
            self.t.append(t); self.s.append(0.0); self._last_v = speed
            return 0.0
        dt = t - self.t[-1]
        if dt <= 0:
            return self.s[-1]
        v0 = self._last_v if self._last_v is not None else speed
        s = self.s[-1] + 0.5 * (v0 + speed) * dt
        self.t.append(t); self.s.append(s); self._last_v = speed
        return s

    def at(self, t: float) -> float:
        """Odometer at time ``t`` (interpolated; clamped to the known range)."""
        if not self.t:
            return 0.0
        i = bisect_left(self.t, t)
        if i <= 0:
            return self.s[0]
        if i >= len(self.t):
            return self.s[-1]
        t0, t1 = self.t[i - 1], self.t[i]
        s0, s1 = self.s[i - 1], self.s[i]
        return s0 + (s1 - s0) * (t - t0) / (t1 - t0) if t1 > t0 else s1

    @property
    def now(self) -> float:
        return self.s[-1] if self.s else 0.0


class GpsTrack:
    """Valid GPS fixes keyed by odometer, with fit/bridge/dead-reckoning lookup."""

    #: a yaw bridge whose fit is worse than this, or whose scale is off 1 by more than
    #: ``YAW_MAX_SCALE_ERR``, disagrees with the fixes: the cubic is used instead
    YAW_MAX_RMS_M = 5.0
    YAW_MAX_SCALE_ERR = 0.1
    #: the same where :class:`~onboard.heading.YawCheck` has not yet seen a turn: right fits of the
    #: simulated drives stay under 1.1 m; wheel speeds that carry no yaw fit a changing bend worse
    YAW_UNCHECKED_RMS_M = 1.25
    YAW_GRID_M = 0.5
    #: dead reckoning along the yaw angle fits it to the fixes this far before the last one (as far as
    #: the angle is known): over 200 m the heading is pinned better, all in all, than over 30 to 150 m
    #: (benchmarks/dead_reckoning.py, docs/estimation.md)
    RECKON_FIT_M = 200.0

    def __init__(self, fit_half_window_m: float = 15.0, max_bridge_m: float = 400.0, keep_m: float = 2000.0,
                 heading: HeadingTrack | None = None, heading_lead_m: float = 0.0,
                 max_yaw_bridge_m: float = 2000.0) -> None:
        """``heading``: the car's yaw angle by odometer (None: bridges are cubic curves);
        ``heading_lead_m``: how far on the body's heading is the front axle's direction of travel
        (the wheelbase: the body points where the rear axle rolls); an outage longer than
        ``max_bridge_m`` and up to ``max_yaw_bridge_m`` is bridged by the yaw angle alone (where it
        fits), else dead-reckoned."""
        if not 0 < max_bridge_m <= max_yaw_bridge_m <= keep_m:
            raise ValueError(f"GpsTrack: need 0 < max_bridge_m <= max_yaw_bridge_m <= keep_m, got "
                             f"{max_bridge_m}, {max_yaw_bridge_m}, {keep_m}")
        self.fit_half_window_m = fit_half_window_m
        self.max_bridge_m = max_bridge_m
        self.max_yaw_bridge_m = max_yaw_bridge_m
        self.keep_m = keep_m
        self.heading = heading
        self.heading_lead_m = heading_lead_m
        #: whether the yaw angle follows the GPS course (None without a heading)
        self.yaw_check = YawCheck() if heading is not None else None
        self._check_next_s: float | None = None
        self._check_last_s: float | None = None
        self._curves: dict[tuple[float, float, float, bool | None], BridgeCurve | None] = {}
        self._origin: tuple[float, float] | None = None
        self._s: list[float] = []
        self._e: list[float] = []
        self._n: list[float] = []

    def add_fix(self, s: float, lat: float, lon: float) -> None:
        if not (math.isfinite(lat) and math.isfinite(lon)) or abs(lat) > 90 or abs(lon) > 180:
            return
        if self._origin is None:
            self._origin = (lat, lon)
        e, n = self._to_local(lat, lon)
        if self._s and s < self._s[-1]:
            return
        self._s.append(s); self._e.append(e); self._n.append(n)
        if self._s[-1] - self._s[0] > 2 * self.keep_m:
            cut = bisect_left(self._s, self._s[-1] - self.keep_m)
            del self._s[:cut], self._e[:cut], self._n[:cut]
        if self.yaw_check is not None:
            self._check_yaw(s)

    def _check_yaw(self, s: float) -> None:
        """Every ``YawCheck.step_m`` of fixes without a gap: the course of the last ``step_m`` of
        fixes and the yaw angle there (a wheelbase on, as the bridge reads it) to :attr:`yaw_check`."""
        chk, hd = self.yaw_check, self.heading
        assert chk is not None and hd is not None
        if self._check_next_s is None:
            self._check_next_s = s + chk.step_m
            return
        if s < self._check_next_s:
            return
        self._check_next_s = s + chk.step_m
        lo = bisect_left(self._s, s - chk.step_m)
        S = self._s[lo:]
        if len(S) < 5 or S[0] > s - 0.8 * chk.step_m or max(b - a for a, b in zip(S, S[1:])) > 0.25 * chk.step_m:
            return                                   # too few fixes, or a gap among them
        mid = 0.5 * (S[0] + S[-1])
        line = self._line(lo, len(self._s), mid)
        at = mid + self.heading_lead_m
        if line is None or math.hypot(line[2], line[3]) < 0.5 or not hd.covers(at, at):
            return
        last, self._check_last_s = self._check_last_s, at
        if last is not None and not hd.covers(last, at):
            chk.reset_window()                       # the angle broke between: no comparison across
        chk.add(mid, math.atan2(line[3], line[2]), float(hd.angles(np.array([at]))[0]))

    @property
    def last_fix_s(self) -> float | None:
        return self._s[-1] if self._s else None

    def _to_local(self, lat: float, lon: float) -> tuple[float, float]:
        lat0, lon0 = self._origin  # type: ignore[misc]
        return (math.radians(lon - lon0) * EARTH_R * math.cos(math.radians(lat0)),
                math.radians(lat - lat0) * EARTH_R)

    def _to_latlon(self, e: float, n: float) -> tuple[float, float]:
        lat0, lon0 = self._origin  # type: ignore[misc]
        return (lat0 + math.degrees(n / EARTH_R),
                lon0 + math.degrees(e / (EARTH_R * math.cos(math.radians(lat0)))))

    def resolvable(self, s: float) -> bool:
        """True when ``s`` can be interpolated, not extrapolated: a fix exists after it and, where
        ``s`` lies in an outage that a bridge spans, the fixes after the outage reach
        ``2 · fit_half_window_m`` past it (the bridge's far side is a fit over them; from the first
        fix alone it is the chord's direction, metres off on a bend)."""
        S = self._s
        if not S or S[-1] < s:
            return False
        i = bisect_left(S, s)
        if i == 0 or S[i] - S[i - 1] < 2 * self.fit_half_window_m:
            return True
        return S[-1] >= S[i] + 2 * self.fit_half_window_m

    def position(self, s: float) -> Position | None:
        """Front-axle position at odometer ``s``; ``None`` with no fix at all."""
        if not self._s:
            return None
        S = np.asarray(self._s)
        i = int(np.searchsorted(S, s))
        before = S[:i]
        after = S[i:]
        w = self.fit_half_window_m
        if len(before) and len(after):
            gap = after[0] - before[-1]
            if gap < 2 * w:
                lo = np.searchsorted(S, s - max(w, 0.5 * gap + w * 0.5))
                hi = np.searchsorted(S, s + max(w, 0.5 * gap + w * 0.5))
                return self._fit(min(lo, i - 1), max(hi, i + 1), s, "fit")
            if gap <= self.max_bridge_m:
                return self._bridge(i, s)
            if gap <= self.max_yaw_bridge_m and self.heading is not None:
                curve = self._yaw_curve(i)              # longer than a cubic can bridge: the yaw alone
                if curve is not None:
                    return self._on_curve(curve, s)
        # extrapolate from the fixes before (or after) s
        if len(before):
            hi = i
            if self.heading is not None:
                pos = self._yaw_reckon(hi, s)
                if pos is not None:
                    return pos
            lo = int(np.searchsorted(S, S[hi - 1] - 2 * w))
            return self._fit(lo, hi, s, "dead_reckoning")
        lo = 0
        hi = int(np.searchsorted(S, S[0] + 2 * w)) + 1
        return self._fit(lo, hi, s, "dead_reckoning")

    def _line(self, lo: int, hi: int, s: float) -> tuple[float, float, float, float] | None:
        """(east, north, d east/ds, d north/ds) at ``s`` of the straight-line fit over fixes ``lo:hi``;
        None with fewer than two fixes 0.5 m apart."""
        S = np.asarray(self._s[lo:hi])
        if len(S) < 2 or np.ptp(S) < 0.5:
            return None
        A = np.column_stack([np.ones_like(S), S - s])
        ce, *_ = np.linalg.lstsq(A, np.asarray(self._e[lo:hi]), rcond=None)
        cn, *_ = np.linalg.lstsq(A, np.asarray(self._n[lo:hi]), rcond=None)
        return float(ce[0]), float(cn[0]), float(ce[1]), float(cn[1])

    def _bridge(self, i: int, s: float) -> Position:
        """Across an outage: the yaw angle's path where it is known over the outage and agrees with
        the fixes (:meth:`_yaw_curve`), else the cubic (:meth:`_cubic`)."""
        curve = self._yaw_curve(i) if self.heading is not None else None
        if curve is None:
            return self._cubic(i, s)
        return self._on_curve(curve, s)

    def _on_curve(self, curve: BridgeCurve, s: float) -> Position:
        e, n, d = curve.at(s)
        lat, lon = self._to_latlon(e, n)
        return Position(lat, lon, "yaw_bridge", (90.0 - math.degrees(d)) % 360.0)

    def _yaw_curve(self, i: int) -> BridgeCurve | None:
        """The yaw bridge over the outage between fixes ``i - 1`` and ``i`` and the fixes within
        ``2 · fit_half_window_m`` on either side (:func:`onboard.heading.yaw_bridge`); None where the
        yaw angle is not known over it or the fit disagrees with the fixes.  Kept once both sides'
        fixes and the angle are all in."""
        hd, chk = self.heading, self.yaw_check
        assert hd is not None and chk is not None
        if chk.follows is False:                     # shown not to follow the course
            return None
        w2, lead = 2 * self.fit_half_window_m, self.heading_lead_m
        lo = bisect_left(self._s, self._s[i - 1] - w2)
        hi = bisect_right(self._s, self._s[i] + w2)
        s0, s1 = self._s[lo], self._s[hi - 1]
        last = hd.last_s
        if last is None or last < s1:
            return None
        complete = self._s[-1] > self._s[i] + w2 and last >= s1 + lead
        key = (self._s[i - 1], self._s[i], s1, chk.follows)
        if key in self._curves:
            return self._curves[key]
        end = min(s1 + lead, last)       # the last metres of the lead: the angle held
        if not hd.covers(min(s0 + lead, end), end):
            return None
        n = max(int(math.ceil((s1 - s0) / self.YAW_GRID_M)) + 1, 2)
        grid = np.linspace(s0, s1, n)
        psi = hd.angles(np.minimum(grid + lead, end))
        fit = yaw_bridge(np.asarray(self._s[lo:hi]), np.asarray(self._e[lo:hi]), np.asarray(self._n[lo:hi]),
                         grid, psi, bias_mean=chk.drift_per_m)
        # not yet shown either way (no turn on the way so far): only a fit as close as a right one
        max_rms = self.YAW_MAX_RMS_M if chk.follows else self.YAW_UNCHECKED_RMS_M
        curve = fit if fit.rms_m <= max_rms and abs(fit.scale - 1.0) <= self.YAW_MAX_SCALE_ERR else None
        if complete:
            if len(self._curves) > 16:
                self._curves.clear()
            self._curves[key] = curve
        return curve

    def _yaw_reckon(self, hi: int, s: float) -> Position | None:
        """Dead reckoning to ``s`` past fix ``hi - 1`` along the yaw angle
        (:func:`onboard.heading.yaw_reckon`), fitted to the fixes within ``RECKON_FIT_M`` before it over
        which the angle is known unbroken; None (dead reckoning along the last fixes' heading) where
        the check has shown the angle wrong, it does not reach the last fix, fewer than five fixes over
        ``2 · fit_half_window_m`` lie under it, or the fit disagrees with them.  Past the angle's
        latest reading (the car is wanted a wheelbase on) it is held."""
        hd, chk = self.heading, self.yaw_check
        assert hd is not None and chk is not None
        if chk.follows is False:
            return None
        lead, last = self.heading_lead_m, hd.last_s
        s_last = self._s[hi - 1]
        if last is None or last < s_last or s < s_last:
            return None
        end = min(s + lead, last)
        first = hd.unbroken_from(end)
        if first is None or not hd.covers(max(first, s_last), end):
            return None
        lo = bisect_left(self._s, max(s_last - self.RECKON_FIT_M, first - lead))
        if hi - lo < 5 or s_last - self._s[lo] < 2 * self.fit_half_window_m:
            return None
        s0 = self._s[lo]
        n = max(int(math.ceil((s - s0) / self.YAW_GRID_M)) + 1, 2)
        grid = np.linspace(s0, s, n)
        psi = hd.angles(np.clip(grid + lead, first, end))
        fit = yaw_reckon(np.asarray(self._s[lo:hi]), np.asarray(self._e[lo:hi]), np.asarray(self._n[lo:hi]),
                         grid, psi, chk.drift_estimate())
        if not fit.rms_m <= self.YAW_MAX_RMS_M:
            return None
        e, n_, d = float(fit.east[-1]), float(fit.north[-1]), float(fit.direction[-1])
        lat, lon = self._to_latlon(e, n_)
        return Position(lat, lon, "yaw_dead_reckoning", (90.0 - math.degrees(d)) % 360.0)

    def _cubic(self, i: int, s: float) -> Position:
        """Across the outage between fixes ``i - 1`` and ``i``: the cubic Hermite curve between the
        fixes on either side.  Each side's straight-line fit (over ``2 · fit_half_window_m`` of fixes)
        gives a point and a direction at the middle of its fixes, where a line fitted to a bend has
        the bend's own direction (at the outage's edge it would lag by half the window's turn); a
        side with a single fix gives that fix and the chord's direction."""
        w2 = 2 * self.fit_half_window_m
        lo = bisect_left(self._s, self._s[i - 1] - w2)
        hi = bisect_right(self._s, self._s[i] + w2)
        c0, c1 = float(np.mean(self._s[lo:i])), float(np.mean(self._s[i:hi]))
        left, right = self._line(lo, i, c0), self._line(i, hi, c1)
        e0, n0 = (left[0], left[1]) if left else (self._e[i - 1], self._n[i - 1])
        e1, n1 = (right[0], right[1]) if right else (self._e[i], self._n[i])
        chord = ((e1 - e0) / (c1 - c0), (n1 - n0) / (c1 - c0))
        de0, dn0 = (left[2], left[3]) if left else chord
        de1, dn1 = (right[2], right[3]) if right else chord
        e, n, de, dn = hermite(s, c0, (e0, n0, de0, dn0), c1, (e1, n1, de1, dn1))
        heading = math.degrees(math.atan2(de, dn)) % 360.0 if math.hypot(de, dn) > 0.2 else None
        lat, lon = self._to_latlon(e, n)
        return Position(lat, lon, "bridge", heading)

    def _fit(self, lo: int, hi: int, s: float, method: str) -> Position:
        heading = None
        line = self._line(lo, hi, s)
        if line is None:                            # one fix, or fixes on one spot: their mean
            e, n = float(np.mean(self._e[lo:hi])), float(np.mean(self._n[lo:hi]))
        else:
            e, n, de, dn = line
            if math.hypot(de, dn) > 0.2:            # metres of track per metre of odometer: a usable direction
                heading = math.degrees(math.atan2(de, dn)) % 360.0
        lat, lon = self._to_latlon(e, n)
        return Position(lat, lon, method, heading)


def hermite(s: float, s0: float, end0: tuple[float, float, float, float], s1: float,
            end1: tuple[float, float, float, float]) -> tuple[float, float, float, float]:
    """(east, north, d east/ds, d north/ds) at ``s`` on the cubic Hermite curve that leaves ``end0``
    = (east, north, d east/ds, d north/ds) at ``s0`` and arrives at ``end1`` at ``s1`` (s0 < s1)."""
    L = s1 - s0
    u = (s - s0) / L
    u2, u3 = u * u, u * u * u
    h00, h10, h01, h11 = 2 * u3 - 3 * u2 + 1, u3 - 2 * u2 + u, -2 * u3 + 3 * u2, u3 - u2
    d00, d10, d01, d11 = (6 * u2 - 6 * u) / L, 3 * u2 - 4 * u + 1, (-6 * u2 + 6 * u) / L, 3 * u2 - 2 * u
    e0, n0, de0, dn0 = end0
    e1, n1, de1, dn1 = end1
    return (h00 * e0 + h10 * L * de0 + h01 * e1 + h11 * L * de1,
            h00 * n0 + h10 * L * dn0 + h01 * n1 + h11 * L * dn1,
            d00 * e0 + d10 * de0 + d01 * e1 + d11 * de1,
            d00 * n0 + d10 * dn0 + d01 * n1 + d11 * dn1)
