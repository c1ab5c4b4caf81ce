"""Where the front axle was at a given time: GPS fixes against the odometer.

The runtime integrates ``VehicleSpeed`` into an odometer ``s(t)`` and keeps the
valid GPS fixes as ``(s, east, north)`` in a local tangent plane.  The position
at a past time is found by odometer, not by clock:

* between fixes (the common case) a local straight-line fit of east/north
  against ``s`` over the fixes within ``fit_half_window_m`` — it averages GPS
  white noise and stays right through a speed change;
* across an outage up to ``max_bridge_m`` long, the same fit over the fixes on
  both sides (interpolation);
* after the last fix (outage not yet over, or longer than that), dead
  reckoning along the heading of the last fixes by the distance travelled.

A query can say how long to wait for a later fix (:meth:`GpsTrack.resolvable`):
the runtime holds a report until its position can be interpolated or the wait
ran out.  Pure numerics; time is passed in.
"""
from __future__ import annotations

import math
from bisect import bisect_left
from collections import deque
from dataclasses import dataclass

import numpy as np

EARTH_R = 6_378_137.0


@dataclass(frozen=True)
class Position:
    lat: float
    lon: float
    method: str          # "fit", "bridge", "dead_reckoning"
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

    def __init__(self, fit_half_window_m: float = 15.0, max_bridge_m: float = 400.0, keep_m: float = 2000.0) -> None:
        self.fit_half_window_m = fit_half_window_m
        self.max_bridge_m = max_bridge_m
        self.keep_m = keep_m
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
        """True when a fix exists after ``s`` (so ``s`` can be interpolated, not extrapolated)."""
        return bool(self._s) and self._s[-1] >= s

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
            if gap <= self.max_bridge_m:
                lo = np.searchsorted(S, s - max(w, 0.5 * gap + w * 0.5))
                hi = np.searchsorted(S, s + max(w, 0.5 * gap + w * 0.5))
                lo, hi = min(lo, i - 1), max(hi, i + 1)
                return self._fit(lo, hi, s, "fit" if gap < 2 * w else "bridge")
        # extrapolate from the fixes before (or after) s
        if len(before):
            hi = i
            lo = int(np.searchsorted(S, S[hi - 1] - 2 * w))
            return self._fit(lo, hi, s, "dead_reckoning")
        lo = 0
        hi = int(np.searchsorted(S, S[0] + 2 * w)) + 1
        return self._fit(lo, hi, s, "dead_reckoning")

    def _fit(self, lo: int, hi: int, s: float, method: str) -> Position:
        S = np.asarray(self._s[lo:hi]); E = np.asarray(self._e[lo:hi]); N = np.asarray(self._n[lo:hi])
        heading = None
        if len(S) == 1 or np.ptp(S) < 0.5:
            e, n = float(E.mean()), float(N.mean())
        else:
            A = np.column_stack([np.ones_like(S), S - s])
            ce, *_ = np.linalg.lstsq(A, E, rcond=None)
            cn, *_ = np.linalg.lstsq(A, N, rcond=None)
            e, n = float(ce[0]), float(cn[0])
            if math.hypot(ce[1], cn[1]) > 0.2:      # metres of track per metre of odometer: a usable direction
                heading = math.degrees(math.atan2(ce[1], cn[1])) % 360.0
        lat, lon = self._to_latlon(e, n)
        return Position(lat, lon, method, heading)
