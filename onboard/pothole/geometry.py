"""Pothole geometry, thesis (2.1)–(2.4).  Pure.

A pothole of length ``l`` (front edge ``w1`` to rear edge ``w2``, along the direction of
travel) whose bottom lies ``h1`` below the front edge and whose rear edge is ``r`` higher
than the front one (``r < 0``: lower).  A wheel of radius ``R`` resting on both edges
(the instant it hits the rear edge, Fig. 2.1) touches ``w1`` at horizontal distance
``l1`` and ``w2`` at ``l2``:

    l = l1 + l2,   r = √(R² − l1²) − √(R² − l2²)                         (2.1)
    φ₀ = asin(l1/R),   θ₀ = asin(l2/R)                                   (2.2), (2.3)

It is *small* when the wheel so placed stays above the bottom (it dips ``R − √(R² −
l1²)`` below the front edge); otherwise *large*: it drops onto the bottom and

    φ₀ = acos((R − r1)/R),   θ₀ = acos((R − r2)/R),   d = l − R sin φ₀ − R sin θ₀   (2.4)

with ``r1 = h1`` and ``r2 = h1 + r`` the front and rear edges above the bottom and ``d``
the distance rolled on the bottom.  (The thesis calls ``r`` both the edge difference of
(2.1) and, in chapter 5, the drop; here ``r`` is the edge difference and ``drop`` the dip.)
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from scipy.optimize import brentq


@dataclass(frozen=True)
class Pothole:
    x_m: float              # front edge position along the road
    length_m: float         # l
    depth_m: float          # h1: bottom below the front edge (0: no pothole)
    edge_diff_m: float = 0.0   # r: rear edge height minus front edge height

    def __post_init__(self) -> None:
        if not (self.length_m > 0 and self.depth_m >= 0 and math.isfinite(self.x_m)):
            raise ValueError("pothole: length > 0, depth >= 0 and a finite position")
        if self.edge_diff_m < -self.depth_m:
            raise ValueError("pothole: the rear edge cannot lie below the bottom")


@dataclass(frozen=True)
class Geometry:
    large: bool
    l1: float
    l2: float
    phi0: float             # rad, (2.2) or (2.4a)
    theta0: float           # rad, (2.3) or (2.4b)
    d: float                # distance rolled on the bottom (0 for a small pothole), (2.4c)
    drop: float             # how far the wheel centre falls below its flat-road height


def geometry(p: Pothole, radius_m: float) -> Geometry:
    R, l, r, h1 = radius_m, p.length_m, p.edge_diff_m, p.depth_m
    if not R > 0:
        raise ValueError("wheel radius must be > 0")
    small = None
    if l < 2 * R:
        f = lambda l1: math.sqrt(R * R - l1 * l1) - math.sqrt(R * R - (l - l1) ** 2) - r
        lo, hi = max(0.0, l - R), min(l, R)
        if f(lo) * f(hi) <= 0:
            l1 = brentq(f, lo, hi) if f(lo) != 0 else lo
            l2 = l - l1
            dip = R - math.sqrt(R * R - l1 * l1)
            if dip < h1:
                small = Geometry(False, l1, l2, math.asin(l1 / R), math.asin(l2 / R), 0.0, dip)
    if small is not None:
        return small
    r1, r2 = h1, h1 + r
    phi0 = math.acos(max(-1.0, (R - r1) / R)) if r1 < R else math.pi / 2
    theta0 = math.acos(max(-1.0, (R - r2) / R)) if r2 < R else math.pi / 2
    d = l - R * math.sin(phi0) - R * math.sin(theta0)
    return Geometry(True, R * math.sin(phi0), R * math.sin(theta0), phi0, theta0, max(d, 0.0), h1)
