"""Road roughness: the roughness index RI of thesis eq. (7.1) per road segment,
and the International Roughness Index (IRI, ASTM E1926) of a profile.

RI(i) = ½ (RMS(V̂_l,i) + RMS(V̂_r,i))                                     (7.1)

over the estimated road velocity inputs on segment ``i`` (every
``segment_m`` = 100 m of odometer by default).  The IRI is computed from the
road profile estimated by integrating ``v̂`` over time and resampling on
distance: the golden-car filter ignores the slow drift such an integral has.

IRI (ASTM E1926): the "golden car" quarter-car (per unit sprung mass
k₁ = 653, k₂ = 63.3, c = 6, μ = 0.15) driven at 80 km/h over the profile
smoothed by a 250 mm moving average; IRI = accumulated |ż_s − ż_u| per metre
travelled, reported in m/km.  We discretise the model exactly for the step
``dx/v`` with the profile linear between samples (first-order hold), which
is what the standard's slope-input formulation does; the initial state takes
the mean slope of the first 11 m.  Pure numerics.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from onboard.estimation.discretize import foh

GOLDEN_CAR = {"k1": 653.0, "k2": 63.3, "c": 6.0, "mu": 0.15}
IRI_SPEED = 80.0 / 3.6


def golden_car_matrices(k1: float = 653.0, k2: float = 63.3, c: float = 6.0, mu: float = 0.15
                        ) -> tuple[np.ndarray, np.ndarray]:
    """State ``[z_s, ż_s, z_u, ż_u]``, input road elevation (ASTM E1926 parameters per unit sprung mass)."""
    A = np.array([[0, 1, 0, 0],
                  [-k2, -c, k2, c],
                  [0, 0, 0, 1],
                  [k2 / mu, c / mu, -(k1 + k2) / mu, -c / mu]], float)
    B = np.array([[0.0], [0.0], [0.0], [k1 / mu]])
    return A, B


def iri(elevation_m: np.ndarray, dx_m: float, smooth_m: float = 0.25) -> float:
    """IRI in m/km of a profile sampled every ``dx_m`` metres (ASTM E1926 golden car)."""
    y = np.asarray(elevation_m, float)
    if y.ndim != 1 or len(y) < 3:
        raise ValueError("iri: need a 1-D profile of at least 3 points")
    if not np.all(np.isfinite(y)):
        raise ValueError("iri: profile contains NaN or inf")
    if not dx_m > 0:
        raise ValueError(f"iri: dx must be > 0, got {dx_m}")
    k = int(round(smooth_m / dx_m))
    if k > 1:
        y = np.convolve(y, np.ones(k) / k, mode="valid")
    A, B = golden_car_matrices()
    dt = dx_m / IRI_SPEED
    Phi, G0, G1 = foh(A, B, dt)
    n11 = min(int(round(11.0 / dx_m)), len(y) - 1)
    slope = (y[n11] - y[0]) / (n11 * dx_m)
    x = np.array([y[0], slope * IRI_SPEED, y[0], slope * IRI_SPEED])
    total = 0.0
    # accumulate |ż_s − ż_u| with the trapezoid rule over each step
    rs_prev = abs(x[1] - x[3])
    for i in range(len(y) - 1):
        x = Phi @ x + G0[:, 0] * y[i] + G1[:, 0] * (y[i + 1] - y[i])
        rs = abs(x[1] - x[3])
        total += 0.5 * (rs_prev + rs) * dt
        rs_prev = rs
    length = (len(y) - 1) * dx_m
    return 1000.0 * total / length


@dataclass(frozen=True)
class RoughnessSegment:
    """One segment's roughness (the ``--roughness-out`` record)."""

    index: int
    s_start_m: float
    s_end_m: float
    t_start: float
    t_end: float
    ri: float
    iri_m_per_km: float | None
    mean_speed_mps: float
    samples: int


class RoughnessAccumulator:
    """Collect ŵ per odometer segment; emit a :class:`RoughnessSegment` as each one ends."""

    def __init__(self, segment_m: float = 100.0, profile_dx_m: float = 0.25) -> None:
        if not segment_m > 0:
            raise ValueError(f"roughness segment length must be > 0, got {segment_m}")
        self.segment_m = segment_m
        self.profile_dx_m = profile_dx_m
        self._reset_segment(0, 0.0)
        self._elev = [0.0, 0.0]
        self._last_t: float | None = None

    def _reset_segment(self, index: int, s0: float) -> None:
        self._index = index
        self._s0 = s0
        self._t0: float | None = None
        self._sq = [0.0, 0.0]
        self._n = 0
        self._vsum = 0.0
        self._prof_s: list[float] = []
        self._prof_z: list[float] = []

    def step(self, t: float, s: float, v: float, w1: float, w2: float) -> list[RoughnessSegment]:
        out: list[RoughnessSegment] = []
        while s >= self._s0 + self.segment_m:
            seg = self._finish(self._s0 + self.segment_m, t)
            if seg is not None:
                out.append(seg)
            self._reset_segment(self._index + 1, self._s0 + self.segment_m)
        if self._last_t is not None:
            dt = t - self._last_t
            if 0 < dt < 1.0:
                self._elev[0] += w1 * dt
                self._elev[1] += w2 * dt
        self._last_t = t
        if self._t0 is None:
            self._t0 = t
        self._sq[0] += w1 * w1
        self._sq[1] += w2 * w2
        self._n += 1
        self._vsum += v
        self._prof_s.append(s)
        self._prof_z.append(0.5 * (self._elev[0] + self._elev[1]))
        self._t_last = t
        return out

    def gap(self) -> None:
        """A break in the data (stale sensors): the profile integral restarts."""
        self._last_t = None

    def _finish(self, s_end: float, t: float) -> RoughnessSegment | None:
        if self._n < 10:
            return None
        ri = 0.5 * (math.sqrt(self._sq[0] / self._n) + math.sqrt(self._sq[1] / self._n))
        iri_val = None
        S = np.asarray(self._prof_s)
        if len(S) > 10 and S[-1] - S[0] > 0.5 * self.segment_m and np.all(np.diff(S) >= 0):
            grid = np.arange(S[0], S[-1], self.profile_dx_m)
            if len(grid) > 50:
                Su, idx = np.unique(S, return_index=True)
                z = np.interp(grid, Su, np.asarray(self._prof_z)[idx])
                iri_val = iri(z, self.profile_dx_m)
        return RoughnessSegment(self._index, self._s0, s_end, float(self._t0), float(self._t_last), ri, iri_val,
                                self._vsum / self._n, self._n)

    def flush(self) -> list[RoughnessSegment]:
        seg = self._finish(self._prof_s[-1] if self._prof_s else self._s0, self._last_t or 0.0)
        return [seg] if seg is not None else []
