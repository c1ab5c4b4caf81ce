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
the mean slope of the first 11 m.

Road preview for the cloud (thesis chapter 5): each segment also carries the
deterministic part of its profile — the road slope ``dr/ds`` averaged over
``preview_dx_m`` (1 m) bins of the estimated profile, the segment's mean grade
removed — and the road's noise intensity ``b0`` at ``v_car,0 = 20 m/s``.  A road
whose slope is white (ISO 8608, waviness w = 2) with two-sided spatial PSD ``S``
gives a white road velocity ``ṙ = v·r'`` of intensity ``b² = v·S``; the variance
of 1 m bin means of a white slope is ``S/dx``, and a sixth of the mean square of
second differences estimates it without the long waves (a swell, the grade):
``b0 = √(v0 · mean(Δ²slope²)/6 · dx)``.
(The residual of ŵ about the binned slope would underestimate it threefold: the
observer's bandwidth cuts the wheel-hop band.)  Pure numerics.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter, ss2tf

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
    x0 = np.array([y[0], slope * IRI_SPEED, y[0], slope * IRI_SPEED])
    # x[k+1] = Φ x[k] + (G0 − G1) y[k] + G1 y[k+1], x[0] = x0; output ż_s − ż_u = C x[k].
    # Run as a zero-state system one sample ahead (its state at m+1 is x[m]; x0 enters as a unit
    # pulse on a third input), each input through its transfer function with lfilter (C loop).
    n = len(y)
    C = np.array([[0.0, 1.0, 0.0, -1.0]])
    Bx = np.column_stack([G0[:, 0] - G1[:, 0], G1[:, 0], x0])
    u = np.zeros((n + 1, 3))
    u[1:n, 0] = y[:-1]
    u[1:n, 1] = y[1:]
    u[0, 2] = 1.0
    out = np.zeros(n + 1)
    for i in range(3):
        num, den = ss2tf(Phi, Bx[:, i:i + 1], C, np.zeros((1, 1)))
        out += lfilter(num[0], den, u[:, i])
    rs = np.abs(out[1:])
    total = float(np.sum(0.5 * (rs[:-1] + rs[1:])) * dt)      # trapezoid rule over each step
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
    slope_dx_m: float = 1.0
    slope: tuple[float, ...] = ()          # road slope per slope_dx_m bin from s_start_m, mean grade removed
    noise_b0: float | None = None          # road-velocity noise intensity at v0_mps (module docstring)
    v0_mps: float = 20.0
    lat: float | None = None               # front-axle position at s_start_m / s_end_m (set by the pipeline)
    lon: float | None = None
    lat_end: float | None = None
    lon_end: float | None = None
    heading_deg: float | None = None

    def to_dict(self, vehicle_id: str) -> dict:
        """The roughness-segment payload of the link (docs/link.md)."""
        r = lambda x, n: None if x is None else round(float(x), n)
        return {"schema": 1, "vehicle_id": vehicle_id, "segment_id": f"{vehicle_id}-seg-{self.t_start:.2f}",
                "index": self.index, "t_start": self.t_start, "t_end": self.t_end,
                "s_start_m": round(self.s_start_m, 2), "s_end_m": round(self.s_end_m, 2),
                "lat": r(self.lat, 7), "lon": r(self.lon, 7), "lat_end": r(self.lat_end, 7),
                "lon_end": r(self.lon_end, 7), "heading_deg": r(self.heading_deg, 2),
                "ri": round(self.ri, 5), "iri_m_per_km": r(self.iri_m_per_km, 3),
                "mean_speed_mps": round(self.mean_speed_mps, 3), "slope_dx_m": self.slope_dx_m,
                "slope": [round(x, 6) for x in self.slope], "noise_b0": r(self.noise_b0, 6), "v0_mps": self.v0_mps}


class RoughnessAccumulator:
    """Collect ŵ per odometer segment; emit a :class:`RoughnessSegment` as each one ends."""

    def __init__(self, segment_m: float = 100.0, profile_dx_m: float = 0.25, slope_dx_m: float = 1.0,
                 v0_mps: float = 20.0) -> None:
        if not segment_m > 0:
            raise ValueError(f"roughness segment length must be > 0, got {segment_m}")
        self.segment_m = segment_m
        self.profile_dx_m = profile_dx_m
        self.slope_dx_m = slope_dx_m
        self.v0_mps = v0_mps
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
        self._w: list[float] = []
        self._v: list[float] = []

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
        self._w.append(0.5 * (w1 + w2))
        self._v.append(v)
        self._t_last = t
        return out

    def gap(self) -> None:
        """A break in the data (stale sensors): the profile integral restarts."""
        self._last_t = None

    def _finish(self, s_end: float, t: float) -> RoughnessSegment | None:
        if self._n < 10:
            return None
        assert self._t0 is not None             # set by the segment's first sample
        ri = 0.5 * (math.sqrt(self._sq[0] / self._n) + math.sqrt(self._sq[1] / self._n))
        iri_val = None
        S = np.asarray(self._prof_s)
        if len(S) > 10 and S[-1] - S[0] > 0.5 * self.segment_m and np.all(np.diff(S) >= 0):
            grid = np.arange(S[0], S[-1], self.profile_dx_m)
            if len(grid) > 50:
                Su, idx = np.unique(S, return_index=True)
                z = np.interp(grid, Su, np.asarray(self._prof_z)[idx])
                iri_val = iri(z, self.profile_dx_m)
        slope, b0 = self._preview(S, s_end)
        return RoughnessSegment(self._index, self._s0, s_end, float(self._t0), float(self._t_last), ri, iri_val,
                                self._vsum / self._n, self._n, self.slope_dx_m, slope, b0, self.v0_mps)

    def _preview(self, S: np.ndarray, s_end: float) -> tuple[tuple[float, ...], float | None]:
        """Slope per bin (mean grade removed) and the noise intensity b0 (module docstring)."""
        W, V = np.asarray(self._w), np.asarray(self._v)
        ok = V > 0.5
        if ok.sum() < 20 or len(S) != len(W):
            return (), None
        dx = self.slope_dx_m
        nb = max(1, int(math.ceil((s_end - self._s0) / dx - 1e-9)))
        k = np.clip(((S - self._s0) / dx).astype(int), 0, nb - 1)
        raw = np.bincount(k[ok], weights=W[ok] / V[ok], minlength=nb)
        cnt = np.bincount(k[ok], minlength=nb)
        filled = cnt > 0
        if filled.sum() < 2:
            return (), None
        idx = np.arange(nb)
        slope_raw = np.interp(idx, idx[filled], raw[filled] / cnt[filled])
        b0 = None
        d2 = np.diff(slope_raw, 2)[filled[2:] & filled[1:-1] & filled[:-2]]
        if len(d2) > 10:
            # white slope: var of 1-bin means = S/dx; second differences (var = 6·var) ignore long waves
            psd = float(np.mean(d2 * d2)) / 6.0 * dx
            b0 = math.sqrt(self.v0_mps * psd)
        slope = slope_raw - slope_raw[filled].mean()
        slope[~filled] = 0.0
        return tuple(float(x) for x in slope), b0

    def flush(self) -> list[RoughnessSegment]:
        seg = self._finish(self._prof_s[-1] if self._prof_s else self._s0, self._last_t or 0.0)
        return [seg] if seg is not None else []
