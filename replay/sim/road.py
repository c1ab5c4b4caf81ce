"""Road profiles: ISO 8608 random roads, anomalies and confounders, tyre enveloping.

A :class:`Road` holds the elevation of the left and right wheel tracks on a
uniform grid of distance along the route.  Anomalies are edits of that grid;
each returns the ground truth the benchmarks score against.  Pure numerics.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: ISO 8608 geometric-mean displacement PSD Gd(n0) in m³ at n0 = 0.1 cycle/m, classes A–E
ISO8608_GD0 = {"A": 16e-6, "B": 64e-6, "C": 256e-6, "D": 1024e-6, "E": 4096e-6}

LABELS = ("large_pothole_left", "large_pothole_right", "small_pothole_left", "small_pothole_right",
          "speed_bump", "road_joint")
CONFOUNDERS = ("manhole", "rough_patch")


@dataclass
class Feature:
    """One road feature: an anomaly (``label`` in :data:`LABELS`) or a confounder."""

    kind: str
    x_start_m: float          # leading edge along the route
    length_m: float
    side: str                 # "left", "right" or "both"
    height_m: float           # depth (negative) or height (positive) of the edit
    extra: dict = field(default_factory=dict)

    @property
    def is_anomaly(self) -> bool:
        return self.kind in LABELS


@dataclass
class Road:
    """Track elevations on a grid ``x = i·dx`` (m)."""

    dx: float
    left: np.ndarray
    right: np.ndarray
    features: list[Feature] = field(default_factory=list)

    @property
    def length_m(self) -> float:
        return (len(self.left) - 1) * self.dx

    def track(self, side: str) -> np.ndarray:
        return self.left if side == "left" else self.right


def iso8608_profile(length_m: float, dx: float, road_class: str, rng: np.random.Generator,
                    n_min: float = 0.01, n_max: float | None = None, track_width_m: float = 1.6
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Two wheel tracks of an ISO 8608 road of ``road_class`` (A–E), waviness w = 2.

    Spectral synthesis: ``Gd(n) = Gd(n0)(n/n0)^-2``; the tracks share their long
    waves and decorrelate at short ones (coherence ``exp(-n·track/0.6)``).
    """
    if road_class not in ISO8608_GD0:
        raise ValueError(f"road class must be one of {', '.join(ISO8608_GD0)}, got {road_class!r}")
    n = int(round(length_m / dx)) + 1
    nfft = 1 << int(np.ceil(np.log2(n)))
    freqs = np.fft.rfftfreq(nfft, dx)
    n_max = n_max or 0.5 / dx
    gd = np.zeros_like(freqs)
    band = (freqs >= n_min) & (freqs <= n_max)
    gd[band] = ISO8608_GD0[road_class] * (freqs[band] / 0.1) ** -2.0
    dn = freqs[1] - freqs[0]
    amp = np.sqrt(gd * dn / 2.0) * nfft   # numpy irfft normalisation
    rho = np.exp(-freqs * track_width_m / 0.6)

    def spectrum() -> np.ndarray:
        return amp * np.exp(1j * rng.uniform(0, 2 * np.pi, len(freqs)))

    a, b = spectrum(), spectrum()
    left = np.fft.irfft(a, nfft)[:n]
    right = np.fft.irfft(rho * a + np.sqrt(1 - rho**2) * b, nfft)[:n]
    return left - left[0], right - right[0]


def _ramp_shape(x: np.ndarray, x0: float, length: float, edge: float) -> np.ndarray:
    """1 inside [x0, x0+length] with linear ramps of ``edge`` m at both ends, 0 outside."""
    edge = max(min(edge, length / 2), 1e-6)
    up = np.clip((x - x0) / edge, 0, 1)
    down = np.clip((x0 + length - x) / edge, 0, 1)
    return np.minimum(up, down)


def add_feature(road: Road, f: Feature, rng: np.random.Generator | None = None) -> None:
    """Apply feature ``f`` to the road grid and record it."""
    x = np.arange(len(road.left)) * road.dx
    i0 = max(int((f.x_start_m - 1.0) / road.dx), 0)
    i1 = min(int((f.x_start_m + f.length_m + 1.0) / road.dx) + 1, len(x))
    xs = x[i0:i1]
    sides = ("left", "right") if f.side == "both" else (f.side,)
    kind = f.kind
    if kind.startswith(("large_pothole", "small_pothole")):
        shape = _ramp_shape(xs, f.x_start_m, f.length_m, f.extra.get("edge_m", 0.02))
        profile = f.height_m * shape
        if rng is not None:   # ragged bottom
            profile = profile + shape * rng.normal(0, 0.003, len(xs))
    elif kind == "speed_bump":
        u = np.clip((xs - f.x_start_m) / f.length_m, 0, 1)
        profile = f.height_m * np.sin(np.pi * u) ** 2 * ((xs >= f.x_start_m) & (xs <= f.x_start_m + f.length_m))
    elif kind == "road_joint":
        # an expansion joint: a gap with a small height step across it
        gap = _ramp_shape(xs, f.x_start_m, f.length_m, 0.005)
        step = f.extra.get("step_m", 0.0) * (xs > f.x_start_m + f.length_m)
        profile = f.height_m * gap + step
        if f.extra.get("step_m", 0.0):
            profile = profile - f.extra["step_m"] * np.clip((xs - f.x_start_m - f.length_m - 0.5) / 0.5, 0, 1)
    elif kind == "manhole":
        profile = f.height_m * _ramp_shape(xs, f.x_start_m, f.length_m, f.extra.get("edge_m", 0.15))
    elif kind == "rough_patch":
        cls = f.extra.get("road_class", "D")
        gen = rng or np.random.default_rng(0)
        l, r = iso8608_profile(f.length_m + 2.0, road.dx, cls, gen, n_min=0.5)
        win = _ramp_shape(xs, f.x_start_m, f.length_m, 1.0)
        seg = slice(0, len(xs))
        pad = lambda a: np.pad(a, (0, max(0, len(xs) - len(a))))[seg]
        for side, arr in (("left", l), ("right", r)):
            tr = road.track(side)
            tr[i0:i1] += win * pad(arr - arr.mean())
        road.features.append(f)
        return
    else:
        raise ValueError(f"unknown road feature {kind!r}")
    for side in sides:
        road.track(side)[i0:i1] += profile
    road.features.append(f)


def envelope(profile: np.ndarray, dx: float, radius_m: float, patch_m: float = 0.12) -> np.ndarray:
    """Effective road height seen by the wheel centre (tyre enveloping).

    A rigid ring of radius R rolled over the profile: the hub height above the
    road at x is ``max_u [r(x+u) + √(R² − u²)] − R`` over |u| ≤ R, so a short
    pothole is bridged and the wheel meets its edges rather than its floor;
    then a moving average over the contact patch length models the tyre's
    flexibility on short bumps.
    """
    k = int(radius_m / dx)
    n = len(profile)
    padded = np.pad(profile, (k, k), mode="edge")
    out = np.full(n, -np.inf)
    for j in range(-k, k + 1):
        u = j * dx
        lift = np.sqrt(max(radius_m**2 - u**2, 0.0)) - radius_m
        np.maximum(out, padded[k + j:k + j + n] + lift, out=out)
    m = max(int(patch_m / dx), 1)
    if m > 1:
        kern = np.ones(m) / m
        out = np.convolve(np.pad(out, (m // 2, m - 1 - m // 2), mode="edge"), kern, mode="valid")
    return out
