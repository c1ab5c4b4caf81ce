"""Exact route planning with turn costs and per-request weights (thesis (6.10), (7.8)).

Minimise ``Σ_e [w_t·RWT(e) + w_r·RRI(e) + w_a·RAC(e)] + w_turn·Σ IIC(e_i, e_{i+1})`` over
paths from node ``s`` to node ``d``, with ``RWT(e) = S(RI(e))·t(e)`` (7.2)–(7.3) — the plain
travel time when ``a = b = 1`` — and ``IIC`` a cost on each transition between edges
(Table 7.2).  Exactly: Dijkstra on the *edge-based* graph, whose vertices are the road
edges and whose arcs are the transitions, so a turn's cost belongs to the arc that makes
it.  An arc ``e → f`` costs leaving ``e`` (its own cost and the turn), so all edges out
of ``s`` start at 0 in one multi-source run and the answer is the cheapest
``dist(e) + cost(e)`` over the edges into ``d``.  The structure (CSR of transitions) is
built once; a request only rewrites the arc weights in place (one vectorised expression)
and runs scipy's compiled Dijkstra, so per-request weights cost nothing extra.  Costs must be ≥ 0 (RRI,
RAC, IIC and times are); an arc of cost 0 is stored as 1e-12 (scipy drops explicit
zeros) and every reported cost is summed from the metrics, not from that.

Pure: arrays in, a :class:`Route` out.
"""
from __future__ import annotations

import copy

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra


class RouteError(ValueError):
    """No route: an unknown node, or the target cannot be reached."""


@dataclass(frozen=True)
class Sigmoid:
    """``S(x) = a + (b − a)/(1 + e^{−k(x − x0)})`` (7.3); ``a = b = 1`` makes RWT the plain time."""

    a: float = 1.0
    b: float = 1.0
    x0: float = 0.0
    k: float = 1.0

    def __call__(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, float)
        if self.a == self.b:
            return np.full(x.shape, self.a)
        return self.a + (self.b - self.a) / (1.0 + np.exp(-self.k * (x - self.x0)))


@dataclass(frozen=True)
class Weights:
    time: float = 1.0
    risk: float = 0.0
    anomaly: float = 0.0
    turn: float = 0.0
    sigmoid: Sigmoid = field(default_factory=Sigmoid)

    def __post_init__(self) -> None:
        for k in ("time", "risk", "anomaly", "turn"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"weight {k} must be finite and >= 0, got {v}")


@dataclass(frozen=True)
class Route:
    nodes: list[int]
    edges: list[int]
    cost: float
    totals: dict[str, float]


class Planner:
    """Edge metrics ``time`` (s), ``risk``, ``anomaly``, ``roughness`` (RI; NaN where unknown: plain time)
    and transition costs ``turn`` over a directed multigraph (``u[e] → v[e]``)."""

    def __init__(self, n_nodes: int, u: np.ndarray, v: np.ndarray, time: np.ndarray,
                 trans_src: np.ndarray, trans_dst: np.ndarray, turn: np.ndarray | None = None,
                 risk: np.ndarray | None = None, anomaly: np.ndarray | None = None,
                 roughness: np.ndarray | None = None) -> None:
        self.n_nodes = int(n_nodes)
        self.u, self.v = np.asarray(u, np.int64), np.asarray(v, np.int64)
        E = len(self.u)
        z = np.zeros(E)
        self.time = np.asarray(time, float)
        self.risk = z if risk is None else np.asarray(risk, float)
        self.anomaly = z if anomaly is None else np.asarray(anomaly, float)
        self.roughness = np.full(E, np.nan) if roughness is None else np.asarray(roughness, float)
        for name in ("time", "risk", "anomaly"):
            a = getattr(self, name)
            if len(a) != E or not np.all(np.isfinite(a)) or np.any(a < 0):
                raise ValueError(f"edge metric {name}: {E} finite values >= 0 needed")
        src, dst = np.asarray(trans_src, np.int64), np.asarray(trans_dst, np.int64)
        tc = np.zeros(len(src)) if turn is None else np.asarray(turn, float)
        if len(tc) != len(src) or np.any(tc < 0) or not np.all(np.isfinite(tc)):
            raise ValueError("transition costs must be finite and >= 0")
        if len(src) and (np.any(self.v[src] != self.u[dst])):
            raise ValueError("a transition must join an edge to one that leaves where it ends")
        order = np.lexsort((dst, src))
        self.t_src, self.t_dst, self.t_turn = src[order], dst[order], tc[order]
        counts = np.bincount(self.t_src, minlength=E)
        self._indptr = np.concatenate([[0], np.cumsum(counts)])
        out_order = np.argsort(self.u, kind="stable")
        self._out = np.split(out_order, np.searchsorted(self.u[out_order], np.arange(1, self.n_nodes)))
        in_order = np.argsort(self.v, kind="stable")
        self._in = np.split(in_order, np.searchsorted(self.v[in_order], np.arange(1, self.n_nodes)))
        self._pair = {(int(a), int(b)): k for k, (a, b) in enumerate(zip(self.t_src, self.t_dst))}
        # int32 indices and float64 data: what csgraph works in, so a query converts nothing
        self._rwt_cache: dict[Sigmoid, np.ndarray] = {}
        self._A = csr_matrix((np.ones(len(self.t_src)), self.t_dst.astype(np.int32), self._indptr.astype(np.int32)),
                             shape=(E, E))

    @property
    def n_edges(self) -> int:
        return len(self.u)

    def with_crowd(self, anomaly: np.ndarray, roughness: np.ndarray) -> "Planner":
        """The same graph and transitions with new RAC and RI per edge (the crowd's data refreshed):
        a new planner, this one unchanged, without redoing the graph's structure."""
        E = self.n_edges
        anomaly, roughness = np.asarray(anomaly, float), np.asarray(roughness, float)
        if len(anomaly) != E or not np.all(np.isfinite(anomaly)) or np.any(anomaly < 0):
            raise ValueError(f"edge metric anomaly: {E} finite values >= 0 needed")
        if len(roughness) != E:
            raise ValueError(f"edge metric roughness: {E} values needed")
        new = copy.copy(self)
        new.anomaly, new.roughness = anomaly, roughness
        new._rwt_cache = {}
        return new

    def rwt(self, sigmoid: Sigmoid) -> np.ndarray:
        """RWT (7.2) per edge for this sigmoid (cached: requests reuse a few profiles' sigmoids)."""
        got = self._rwt_cache.get(sigmoid)
        if got is None:
            factor = np.ones(self.n_edges) if sigmoid.a == sigmoid.b == 1.0 else \
                np.where(np.isnan(self.roughness), 1.0, sigmoid(np.nan_to_num(self.roughness)))
            got = self.time * factor
            if len(self._rwt_cache) > 64:
                self._rwt_cache.clear()
            self._rwt_cache[sigmoid] = got
        return got

    def edge_cost(self, w: Weights) -> np.ndarray:
        return w.time * self.rwt(w.sigmoid) + w.risk * self.risk + w.anomaly * self.anomaly

    def route(self, s: int, d: int, w: Weights | None = None) -> Route:
        w = w or Weights()
        for name, n in (("from", s), ("to", d)):
            if not (isinstance(n, (int, np.integer)) and 0 <= n < self.n_nodes):
                raise RouteError(f"unknown {name} node {n!r}")
        if s == d:
            return Route([int(s)], [], 0.0, {"time": 0.0, "risk": 0.0, "anomaly": 0.0, "turn": 0.0})
        ec = self.edge_cost(w)
        starts, ends = self._out[s], self._in[d]
        if len(starts) == 0 or len(ends) == 0:
            raise RouteError(f"node {d} cannot be reached from node {s}")
        # an arc e → f costs what leaving e costs: e's own cost and the turn; the last edge's cost
        # is added at the end, so every start edge begins at 0 and one multi-source run suffices
        self._A.data[:] = np.maximum(ec[self.t_src] + w.turn * self.t_turn, 1e-12)
        dist, pred, _ = dijkstra(self._A, directed=True, indices=starts, min_only=True, return_predecessors=True)
        tot = dist[ends] + ec[ends]
        if not np.isfinite(tot).any():
            raise RouteError(f"node {d} cannot be reached from node {s}")
        edges = [int(ends[np.argmin(tot)])]
        while pred[edges[-1]] >= 0:
            edges.append(int(pred[edges[-1]]))
        edges.reverse()
        return self._route_of(edges, w)

    def _route_of(self, edges: list[int], w: Weights) -> Route:
        e = np.asarray(edges, np.int64)
        ks = [self._pair[(a, b)] for a, b in zip(edges[:-1], edges[1:])]
        rwt = self.rwt(w.sigmoid)[e]
        totals = {"time": float(self.time[e].sum()), "risk": float(self.risk[e].sum()),
                  "anomaly": float(self.anomaly[e].sum()), "turn": float(self.t_turn[ks].sum()) if ks else 0.0,
                  "rwt": float(rwt.sum())}
        cost = (w.time * totals["rwt"] + w.risk * totals["risk"] + w.anomaly * totals["anomaly"]
                + w.turn * totals["turn"])
        nodes = [int(self.u[edges[0]])] + [int(self.v[x]) for x in edges]
        return Route(nodes, [int(x) for x in edges], float(cost), totals)

    def path_cost(self, edges: list[int], w: Weights) -> float:
        """The cost of a given edge path (for checks)."""
        return self._route_of(list(edges), w).cost
