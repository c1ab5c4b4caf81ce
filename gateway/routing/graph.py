"""The directed road graph and its edge-based (turn) structure.  Pure: arrays in, arrays out.

Nodes are junctions (OSM nodes where ways meet or end); an edge is a stretch of one way
between two junctions, with its geometry, length, speed limit, travel time, lanes,
highway class, surface and curvature.  A *transition* is a pair of edges (e into a
node, f out of it); the planner searches over edges with transitions as its arcs, so
turn costs (the intersection-induced cost, Table 7.2) are exact.

Turns are classified from the bearings at the junction: the change of heading
``Δ = bearing_in(f) − bearing_out(e)`` wrapped to (−180°, 180°]: ``|Δ| < 30°``
straight, ``Δ ≥ 30°`` right (bearings run clockwise), ``Δ ≤ −30°`` left, and a
U-turn when ``|Δ| ≥ 150°`` or f leads back to where e came from.

Curvature of an edge: the sum of absolute heading changes along its polyline per
metre (rad/m), the mean absolute curvature.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

EARTH_R = 6_371_008.8

STRAIGHT, RIGHT, LEFT, UTURN = 0, 1, 2, 3
TURN_NAMES = ("straight", "right", "left", "uturn")


def haversine_m(lat1, lon1, lat2, lon2):
    p1, p2 = np.radians(lat1), np.radians(lat2)
    dp, dl = p2 - p1, np.radians(np.asarray(lon2) - np.asarray(lon1))
    a = np.sin(dp / 2) ** 2 + np.cos(p1) * np.cos(p2) * np.sin(dl / 2) ** 2
    return 2 * EARTH_R * np.arcsin(np.sqrt(np.minimum(a, 1.0)))


def bearing_deg(lat1, lon1, lat2, lon2):
    """Initial bearing from point 1 to point 2, clockwise from north."""
    p1, p2 = np.radians(lat1), np.radians(lat2)
    dl = np.radians(np.asarray(lon2) - np.asarray(lon1))
    y = np.sin(dl) * np.cos(p2)
    x = np.cos(p1) * np.sin(p2) - np.sin(p1) * np.cos(p2) * np.cos(dl)
    return np.degrees(np.arctan2(y, x)) % 360.0


@dataclass
class RoadGraph:
    """Junction nodes and directed edges (index arrays), plus the per-edge attributes."""

    node_id: np.ndarray            # (N,) OSM node ids (or any ids)
    lat: np.ndarray
    lon: np.ndarray
    signals: np.ndarray            # (N,) bool: traffic signals at the junction
    stop: np.ndarray               # (N,) bool: stop sign
    u: np.ndarray                  # (E,) from-node index
    v: np.ndarray                  # (E,) to-node index
    length_m: np.ndarray
    speed_mps: np.ndarray
    lanes: np.ndarray
    highway: list[str]
    surface: list[str]
    curvature: np.ndarray          # (E,) rad/m
    bearing_out: np.ndarray        # (E,) heading leaving u
    bearing_in: np.ndarray         # (E,) heading arriving at v
    geometry: list[np.ndarray]     # (k, 2) lat, lon per edge
    name: list[str] = field(default_factory=list)
    way_id: np.ndarray | None = None
    piece_edge: np.ndarray | None = None   # (K,) for the homogeneous pieces an edge was merged from (6.9):
    piece_length_m: np.ndarray | None = None   # the edge each belongs to, its length, speed and class
    piece_speed_mps: np.ndarray | None = None
    piece_highway: list[str] | None = None

    def pieces(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[str]]:
        """(edge index, length, speed, class) of every homogeneous piece (an edge is one when not merged)."""
        if (self.piece_edge is None or self.piece_length_m is None or self.piece_speed_mps is None
                or self.piece_highway is None):
            return np.arange(self.n_edges), self.length_m, self.speed_mps, list(self.highway)
        return self.piece_edge, self.piece_length_m, self.piece_speed_mps, list(self.piece_highway)

    @property
    def time_s(self) -> np.ndarray:
        return self.length_m / self.speed_mps

    @property
    def n_nodes(self) -> int:
        return len(self.lat)

    @property
    def n_edges(self) -> int:
        return len(self.u)

    def transitions(self, allow_uturn: bool = True) -> "Transitions":
        return build_transitions(self, allow_uturn)

    def nearest_node(self, lat: float, lon: float, with_edges: bool = True) -> int:
        """The junction nearest to (lat, lon) (that has an edge out and one in, when asked)."""
        d = haversine_m(lat, lon, self.lat, self.lon)
        if with_edges:
            ok = np.zeros(self.n_nodes, bool)
            ok[self.u] = True
            has_in = np.zeros(self.n_nodes, bool)
            has_in[self.v] = True
            d = np.where(ok & has_in, d, np.inf)
        return int(np.argmin(d))


@dataclass(frozen=True)
class Transitions:
    """Edge-to-edge moves at junctions: ``src[k] → dst[k]`` through node ``via[k]``."""

    src: np.ndarray
    dst: np.ndarray
    via: np.ndarray
    turn: np.ndarray               # STRAIGHT / RIGHT / LEFT / UTURN
    delta_deg: np.ndarray


def classify_turn(delta_deg: np.ndarray, back: np.ndarray) -> np.ndarray:
    d = np.asarray(delta_deg, float)
    out = np.full(d.shape, STRAIGHT, int)
    out[d >= 30.0] = RIGHT
    out[d <= -30.0] = LEFT
    out[(np.abs(d) >= 150.0) | np.asarray(back, bool)] = UTURN
    return out


def build_transitions(g: RoadGraph, allow_uturn: bool = True) -> Transitions:
    order = np.argsort(g.u, kind="stable")
    starts = np.searchsorted(g.u[order], np.arange(g.n_nodes + 1))
    srcs: list[np.ndarray] = []
    dsts: list[np.ndarray] = []
    for e in range(g.n_edges):
        outs = order[starts[g.v[e]]:starts[g.v[e] + 1]]
        srcs.append(np.full(len(outs), e))
        dsts.append(outs)
    src = np.concatenate(srcs) if srcs else np.zeros(0, int)
    dst = np.concatenate(dsts) if dsts else np.zeros(0, int)
    delta = (g.bearing_out[dst] - g.bearing_in[src] + 180.0) % 360.0 - 180.0
    delta[delta == -180.0] = 180.0
    back = g.v[dst] == g.u[src]
    turn = classify_turn(delta, back)
    if not allow_uturn:
        keep = turn != UTURN
        src, dst, delta, turn = src[keep], dst[keep], delta[keep], turn[keep]
    return Transitions(src.astype(np.int64), dst.astype(np.int64), g.v[src].astype(np.int64), turn, delta)


def polyline_stats(lat: np.ndarray, lon: np.ndarray) -> tuple[float, float, float, float]:
    """(length m, mean |curvature| rad/m, bearing leaving the start, bearing arriving at the end)."""
    seg = haversine_m(lat[:-1], lon[:-1], lat[1:], lon[1:])
    L = float(seg.sum())
    keep = seg > 0.05
    if not keep.any():
        return max(L, 0.1), 0.0, 0.0, 0.0
    br = bearing_deg(lat[:-1], lon[:-1], lat[1:], lon[1:])[keep]
    turn = np.abs((np.diff(br) + 180.0) % 360.0 - 180.0)
    curv = float(np.radians(turn).sum()) / max(L, 1.0)
    return max(L, 0.1), curv, float(br[0]), float(br[-1])


def graph_from_ways(ways: list[dict], node_tags: dict[int, dict], control_reach_m: float = 30.0) -> RoadGraph:
    """Split ways at junctions into directed edges.  ``ways``: dicts with ``id``, ``nodes``
    [(node id, lat, lon)], ``oneway`` (0 both, 1 forward, -1 backward), ``speed_mps``,
    ``lanes``, ``highway``, ``surface``, ``name``.  A node tagged ``highway=traffic_signals`` or
    ``stop`` controls the nearest junction along its way within ``control_reach_m``."""
    use: dict[int, int] = {}
    for w in ways:
        ids = [n[0] for n in w["nodes"]]
        for k, nid in enumerate(ids):
            use[nid] = use.get(nid, 0) + (2 if k in (0, len(ids) - 1) else 1)
    idx: dict[int, int] = {}
    lat: list[float] = []
    lon: list[float] = []
    nids: list[int] = []
    cols: dict[str, list[Any]] = {k: [] for k in ("u", "v", "length", "speed", "lanes", "highway", "surface", "curv", "b_out", "b_in",
                            "geom", "name", "way")}

    def node(nid, la, lo):
        if nid not in idx:
            idx[nid] = len(nids)
            nids.append(nid); lat.append(la); lon.append(lo)
        return idx[nid]

    for w in ways:
        pts = w["nodes"]
        if len(pts) < 2:
            continue
        cut = [0] + [k for k in range(1, len(pts) - 1) if use[pts[k][0]] > 1] + [len(pts) - 1]
        for a, b in zip(cut[:-1], cut[1:]):
            piece = pts[a:b + 1]
            la = np.array([p[1] for p in piece]); lo = np.array([p[2] for p in piece])
            L, curv, b0, b1 = polyline_stats(la, lo)
            ia, ib = node(*piece[0]), node(*piece[-1])
            if ia == ib:
                continue
            dirs = [(ia, ib, la, lo, b0, b1)] if w["oneway"] >= 0 else []
            if w["oneway"] <= 0:
                rb0, rb1 = (b1 + 180.0) % 360.0, (b0 + 180.0) % 360.0
                dirs.append((ib, ia, la[::-1], lo[::-1], rb0, rb1))
            for uu, vv, gla, glo, bo, bi in dirs:
                cols["u"].append(uu); cols["v"].append(vv); cols["length"].append(L)
                cols["speed"].append(w["speed_mps"]); cols["lanes"].append(w["lanes"])
                cols["highway"].append(w["highway"]); cols["surface"].append(w.get("surface", ""))
                cols["curv"].append(curv); cols["b_out"].append(bo); cols["b_in"].append(bi)
                cols["geom"].append(np.column_stack([gla, glo])); cols["name"].append(w.get("name", ""))
                cols["way"].append(w["id"])
    N = len(nids)
    sig = np.zeros(N, bool)
    stop = np.zeros(N, bool)
    flagged = {nid: (t.get("highway") == "traffic_signals", t.get("highway") == "stop") for nid, t in node_tags.items()
               if t.get("highway") in ("traffic_signals", "stop")}
    # a signal or stop line is usually mapped on the approach, a few metres before the junction
    for w in ways:
        pts = w["nodes"]
        for k, (nid, la, lo) in enumerate(pts):
            if nid not in flagged:
                continue
            best, dist = None, control_reach_m
            for j in (range(k, len(pts)), range(k, -1, -1)):
                acc = 0.0
                prev = pts[k]
                for m in j:
                    acc += float(haversine_m(prev[1], prev[2], pts[m][1], pts[m][2]))
                    prev = pts[m]
                    if acc > dist:
                        break
                    if pts[m][0] in idx and (m in (0, len(pts) - 1) or use[pts[m][0]] > 1):
                        best, dist = idx[pts[m][0]], acc
                        break
            if best is not None:
                sig[best] |= flagged[nid][0]
                stop[best] |= flagged[nid][1]
    return RoadGraph(np.array(nids, np.int64), np.array(lat), np.array(lon), sig, stop,
                     np.array(cols["u"], np.int64), np.array(cols["v"], np.int64), np.array(cols["length"]),
                     np.array(cols["speed"]), np.array(cols["lanes"], float), cols["highway"], cols["surface"],
                     np.array(cols["curv"]), np.array(cols["b_out"]), np.array(cols["b_in"]), cols["geom"],
                     cols["name"], np.array(cols["way"], np.int64))


def contract(g: RoadGraph) -> RoadGraph:
    """Merge chains through nodes that are not junctions: exactly two neighbours, no signal or stop,
    and the same number of ways in as out (a one-way or a two-way street continuing) — where two
    OSM ways meet end to end.  Lengths and times add (speed = length / time), the lanes are the
    fewest, class and surface those of the longest piece, curvature counts the turns at the joints;
    the pieces are kept (``pieces()``) so an edge's risk index sums theirs (6.9)."""
    nb: list[set[int]] = [set() for _ in range(g.n_nodes)]
    for a, b in zip(g.u, g.v):
        nb[a].add(int(b)); nb[b].add(int(a))
    n_in = np.bincount(g.v, minlength=g.n_nodes)
    n_out = np.bincount(g.u, minlength=g.n_nodes)
    through = np.array([len(nb[m]) == 2 for m in range(g.n_nodes)]) & ~g.signals & ~g.stop & (n_in == n_out)
    outs: list[list[int]] = [[] for _ in range(g.n_nodes)]
    for e in range(g.n_edges):
        outs[g.u[e]].append(e)
    used = np.zeros(g.n_edges, bool)
    chains = []

    def follow(e):
        chain = [e]
        used[e] = True
        cur = e
        while through[g.v[cur]]:
            nxt = [f for f in outs[g.v[cur]] if g.v[f] != g.u[cur] and not used[f]]
            if len(nxt) != 1:
                break
            cur = nxt[0]
            used[cur] = True
            chain.append(cur)
        return chain

    for e in range(g.n_edges):
        if not used[e] and not through[g.u[e]]:
            chains.append(follow(e))
    for e in range(g.n_edges):                 # rings of through-nodes: start anywhere
        if not used[e]:
            chains.append(follow(e))
    keep_nodes = sorted({int(g.u[c[0]]) for c in chains} | {int(g.v[c[-1]]) for c in chains})
    remap = {n: i for i, n in enumerate(keep_nodes)}
    cols: dict[str, list[Any]] = {k: [] for k in ("u", "v", "L", "t", "lanes", "hw", "surf", "curv", "bo", "bi", "geom", "name", "way")}
    for c in chains:
        c = np.asarray(c)
        L = g.length_m[c]
        joints = np.abs((g.bearing_out[c[1:]] - g.bearing_in[c[:-1]] + 180.0) % 360.0 - 180.0)
        main = int(c[np.argmax(L)])
        cols["u"].append(remap[int(g.u[c[0]])]); cols["v"].append(remap[int(g.v[c[-1]])])
        cols["L"].append(float(L.sum())); cols["t"].append(float((L / g.speed_mps[c]).sum()))
        cols["lanes"].append(float(g.lanes[c].min())); cols["hw"].append(g.highway[main])
        cols["surf"].append(g.surface[main])
        cols["curv"].append(float((g.curvature[c] * L).sum() + np.radians(joints).sum()) / max(float(L.sum()), 1.0))
        cols["bo"].append(float(g.bearing_out[c[0]])); cols["bi"].append(float(g.bearing_in[c[-1]]))
        cols["geom"].append(np.vstack([g.geometry[c[0]]] + [g.geometry[x][1:] for x in c[1:]]))
        cols["name"].append(g.name[main] if g.name else ""); cols["way"].append(int(g.way_id[main]) if g.way_id is not None else 0)
    kn = np.array(keep_nodes, np.int64)
    L = np.array(cols["L"])
    pe, pl, ps, ph = g.pieces()
    new_of_old = np.empty(g.n_edges, np.int64)
    for k, c in enumerate(chains):
        new_of_old[np.asarray(c)] = k
    return RoadGraph(g.node_id[kn], g.lat[kn], g.lon[kn], g.signals[kn], g.stop[kn], np.array(cols["u"], np.int64),
                     np.array(cols["v"], np.int64), L, L / np.array(cols["t"]), np.array(cols["lanes"]), cols["hw"],
                     cols["surf"], np.array(cols["curv"]), np.array(cols["bo"]), np.array(cols["bi"]), cols["geom"],
                     cols["name"], np.array(cols["way"], np.int64), new_of_old[pe], np.asarray(pl), np.asarray(ps),
                     list(ph))
