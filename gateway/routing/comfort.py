"""Ride-comfort metrics of map edges and turns (thesis chapter 7).  Pure.

* **Roughness-weighted time** (7.2)–(7.3): ``RWT = S(RI)·t`` with the roughness index RI
  (7.1) of the onboard code.  Per edge, RI is the mean of the crowdsourced roughness
  segments matched to it (midpoint within ``match_m`` of the edge, heading within 45°),
  else a prior from the OSM ``surface`` (:data:`SURFACE_RI`).  The sigmoid's midpoint and
  stiffness must match the RI scale the estimator produces (errata, ch. 7: the printed
  x₀ = 0.08, k = 80 against RI values of 0.62–1.03 saturates).  Our pipeline gives, at
  15 m/s, RI ≈ 0.040, 0.076 and 0.149 on ISO 8608 classes A, B and C (the three
  surfaces); :func:`calibrate_sigmoid` fits x₀ and k so that they sit, in the least-squares
  sense in logit space, at 12 %, 50 % and 88 % of the way from a to b.
* **Road anomaly cost** (7.4)–(7.5): ``RAC(e) = Σ p_hit · c_label`` over the main clusters
  within ``match_m`` of the edge, with Table 7.1's costs (large pothole 8, small 4, speed
  bump 8, road joint 2) and the in-lane hit probability of
  :mod:`gateway.preview.index`.  Clusters carry no direction, so both directions of a
  two-way street take them (conservative).
* **Intersection-induced cost** (Table 7.2) on each transition at an intersection (a
  junction with three or more neighbours): left 8, right 6, straight 4, U-turn 10 (not in
  the table: a left turn and more), plus stop-and-go 8 × P(stop): 1 at a stop sign, 0.5
  at traffic signals (a red light half the time; the thesis's example uses 0.3), 0
  otherwise.
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.special import ndtr

from gateway.preview.index import POTHOLE_GEOMETRY
from gateway.routing.graph import LEFT, RIGHT, STRAIGHT, UTURN, RoadGraph, Transitions
from gateway.routing.planner import Sigmoid

#: RI (7.1) of our pipeline at 15 m/s on ISO 8608 classes A, B, C (tests/test_routing_map.py re-derives them)
RI_ISO = {"A": 0.040, "B": 0.076, "C": 0.149, "D": 0.30}
SURFACE_RI = {"asphalt": RI_ISO["A"], "concrete": RI_ISO["B"], "paved": RI_ISO["A"], "": RI_ISO["B"],
              "paving_stones": RI_ISO["C"], "sett": RI_ISO["C"], "cobblestone": RI_ISO["D"],
              "unhewn_cobblestone": RI_ISO["D"], "compacted": RI_ISO["C"], "fine_gravel": RI_ISO["D"],
              "gravel": RI_ISO["D"], "unpaved": RI_ISO["D"], "dirt": RI_ISO["D"], "ground": RI_ISO["D"]}
ANOMALY_COST = {"large_pothole": 8.0, "small_pothole": 4.0, "speed_bump": 8.0, "road_joint": 2.0}    # Table 7.1
TURN_COST = {STRAIGHT: 4.0, RIGHT: 6.0, LEFT: 8.0, UTURN: 10.0}                                      # Table 7.2
STOP_AND_GO = 8.0
P_STOP = {"stop": 1.0, "signals": 0.5}


def calibrate_sigmoid(ri_smooth: float, ri_mid: float, ri_rough: float, a: float = 0.8, b: float = 1.2) -> Sigmoid:
    """(7.3) fitted to the three surfaces: in logit space ``k(x − x₀)`` is the least-squares line
    through the smooth, middle and rough surfaces' RI at 12 %, 50 % and 88 % of the way from a to b."""
    x = np.array([ri_smooth, ri_mid, ri_rough], float)
    if not np.all(np.diff(x) > 0):
        raise ValueError("RI of the three surfaces must increase")
    y = np.log(np.array([0.12, 0.5, 0.88]) / (1 - np.array([0.12, 0.5, 0.88])))
    k, c = np.polyfit(x, y, 1)
    return Sigmoid(a, b, float(-c / k), float(k))


COMFORT_SIGMOID = calibrate_sigmoid(RI_ISO["A"], RI_ISO["B"], RI_ISO["C"])


def _local(lat, lon, lat0):
    kx = 6_371_008.8 * math.cos(math.radians(lat0)) * math.pi / 180
    ky = 6_371_008.8 * math.pi / 180
    return np.asarray(lon) * kx, np.asarray(lat) * ky


@dataclass(frozen=True)
class _Segs:
    edge: np.ndarray
    ax: np.ndarray
    ay: np.ndarray
    bx: np.ndarray
    by: np.ndarray


def _segments(g: RoadGraph) -> _Segs:
    lat0 = float(np.mean(g.lat))
    e, ax, ay, bx, by = [], [], [], [], []
    for k, geo in enumerate(g.geometry):
        x, y = _local(geo[:, 0], geo[:, 1], lat0)
        e.append(np.full(len(x) - 1, k)); ax.append(x[:-1]); ay.append(y[:-1]); bx.append(x[1:]); by.append(y[1:])
    return _Segs(np.concatenate(e), np.concatenate(ax), np.concatenate(ay), np.concatenate(bx), np.concatenate(by))


def _dist(S: _Segs, px: float, py: float) -> np.ndarray:
    dx, dy = S.bx - S.ax, S.by - S.ay
    L2 = np.maximum(dx * dx + dy * dy, 1e-12)
    t = np.clip(((px - S.ax) * dx + (py - S.ay) * dy) / L2, 0.0, 1.0)
    return np.hypot(S.ax + t * dx - px, S.ay + t * dy - py)


class RoughnessSums:
    """The crowd's roughness per edge, summed segment by segment: (7.1)'s RI of each segment matched
    to the nearest edge piece within ``match_m`` and 45° of its heading.  :meth:`add` takes more
    segments (the route service adds what the store got since its last refresh), :meth:`ri` gives
    the mean per edge with the surface prior elsewhere.  Pure."""

    def __init__(self, g: RoadGraph, match_m: float = 15.0) -> None:
        self.g, self.match_m = g, match_m
        self.acc, self.cnt = np.zeros(g.n_edges), np.zeros(g.n_edges)
        self._S: _Segs | None = None
        self._lat0 = float(np.mean(g.lat))

    def copy(self) -> "RoughnessSums":
        """The same sums, to add to without changing these (the edge pieces are shared: read only)."""
        new = copy.copy(self)
        new.acc, new.cnt = self.acc.copy(), self.cnt.copy()
        return new

    def add(self, segments: Sequence[dict]) -> "RoughnessSums":
        if not len(segments):
            return self
        if self._S is None:
            self._S = _segments(self.g)
        S = self._S
        for s in segments:
            if s.get("lat") is None or s.get("lat_end") is None:
                continue
            x0, y0 = _local(s["lat"], s["lon"], self._lat0)
            x1, y1 = _local(s["lat_end"], s["lon_end"], self._lat0)
            hd = math.degrees(math.atan2(x1 - x0, y1 - y0)) % 360
            d = _dist(S, 0.5 * (x0 + x1), 0.5 * (y0 + y1))
            k = int(np.argmin(d))
            if d[k] > self.match_m:
                continue
            e = int(S.edge[k])
            seg_hd = math.degrees(math.atan2(S.bx[k] - S.ax[k], S.by[k] - S.ay[k])) % 360
            if abs((hd - seg_hd + 180) % 360 - 180) > 45:
                continue
            self.acc[e] += s["ri"]
            self.cnt[e] += 1
        return self

    def ri(self) -> tuple[np.ndarray, np.ndarray]:
        """(RI per edge, True where crowdsourced) — the surface prior elsewhere; new arrays."""
        ri = np.array([SURFACE_RI.get(s, RI_ISO["B"]) for s in self.g.surface], float)
        got = self.cnt > 0
        ri[got] = self.acc[got] / self.cnt[got]
        return ri, got


def edge_roughness(g: RoadGraph, segments: Sequence[dict] = (), match_m: float = 15.0) -> tuple[np.ndarray, np.ndarray]:
    """(RI per edge, True where crowdsourced) — the surface prior elsewhere."""
    return RoughnessSums(g, match_m).add(segments).ri()


def edge_anomaly_cost(g: RoadGraph, clusters: list[dict], match_m: float = 10.0, lane_sigma_m: float = 0.3,
                      tyre_width_m: float = 0.22) -> np.ndarray:
    """RAC (7.4)–(7.5) per edge from the main clusters near it."""
    rac = np.zeros(g.n_edges)
    if not clusters:
        return rac
    S = _segments(g)
    lat0 = float(np.mean(g.lat))
    for f in clusters:
        p = f.get("properties", {})
        if p.get("kind", "main") != "main":
            continue
        kind = p.get("label", "").replace("_left", "").replace("_right", "")
        if kind not in ANOMALY_COST:
            continue
        lon, lat = f["geometry"]["coordinates"][:2]
        d = _dist(S, *_local(lat, lon, lat0))
        near = np.unique(S.edge[d <= match_m])
        if kind in POTHOLE_GEOMETRY:
            h = 0.5 * (POTHOLE_GEOMETRY[kind]["width_m"] + tyre_width_m)
            hit = float(ndtr(h / lane_sigma_m) - ndtr(-h / lane_sigma_m))
        else:
            hit = 1.0                                  # bumps and joints span the lane
        rac[near] += hit * ANOMALY_COST[kind]
    return rac


def intersection_cost(g: RoadGraph, tr: Transitions) -> np.ndarray:
    """IIC (Table 7.2) per transition."""
    nb: list[set[int]] = [set() for _ in range(g.n_nodes)]
    for a, b in zip(g.u, g.v):
        nb[a].add(int(b)); nb[b].add(int(a))
    inter = np.array([len(s) >= 3 for s in nb])
    turn = np.array([TURN_COST[int(t)] for t in tr.turn])
    p_stop = np.where(g.stop, P_STOP["stop"], np.where(g.signals, P_STOP["signals"], 0.0))
    cost = np.where(inter[tr.via], turn + STOP_AND_GO * p_stop[tr.via], 0.0)
    # a U-turn is a manoeuvre wherever it happens
    return np.where(tr.turn == UTURN, np.maximum(cost, TURN_COST[UTURN]), cost)
