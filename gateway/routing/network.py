"""A planner on a real road map: the OSM graph with its risk (ch. 6) and comfort (ch. 7) metrics.

Edge metrics: travel time (length / speed limit), RRI (6.2) with the §6.4 corrections,
RI (crowdsourced or the surface prior) for RWT, RAC from the anomaly map; transition
cost: IIC.  The named profiles of Remark 6.2 weigh them (times in seconds: a unit of
RRI is worth ``risk`` seconds, a unit of RAC or IIC ``anomaly`` / ``turn`` seconds —
Table 7.1's large pothole (8) at α₁ = 0.1 min is 48 s).
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from gateway.routing.comfort import COMFORT_SIGMOID, RoughnessSums, edge_anomaly_cost, intersection_cost
from gateway.routing.graph import RoadGraph
from gateway.routing.planner import Planner, Route, Weights
from gateway.routing.risk import Conditions, SafetyModel, edge_risk

PROFILES = {
    "fastest": Weights(time=1.0),
    "balanced": Weights(time=1.0, risk=60.0, anomaly=3.0, turn=0.5, sigmoid=COMFORT_SIGMOID),
    "safe": Weights(time=1.0, risk=400.0, anomaly=3.0, turn=0.5),
    "comfortable": Weights(time=1.0, risk=20.0, anomaly=6.0, turn=2.0, sigmoid=COMFORT_SIGMOID),
}


def _rac_key(clusters: list[dict]) -> list[tuple]:
    """What RAC (7.4)–(7.5) reads of each cluster."""
    return sorted((tuple(f["geometry"]["coordinates"][:2]), f.get("properties", {}).get("kind", "main"),
                   f.get("properties", {}).get("label", "")) for f in clusters)


@dataclass
class RoadNetwork:
    graph: RoadGraph
    conditions: Conditions = field(default_factory=Conditions)
    segments: list = field(default_factory=list)
    clusters: list = field(default_factory=list)
    model: SafetyModel | None = None

    def __post_init__(self) -> None:
        g = self.graph
        self.model = self.model or SafetyModel.shipped()
        self.trans = g.transitions()
        pe, pl, ps, ph = g.pieces()
        self.risk = edge_risk(ph, pl, ps, self.model, self.conditions, pe, g.n_edges)      # (6.9)
        self.rough_sums = RoughnessSums(g).add(self.segments)
        self.roughness, self.crowd_rough = self.rough_sums.ri()
        self.anomaly = edge_anomaly_cost(g, self.clusters)
        self.iic = intersection_cost(g, self.trans)
        self.planner = Planner(g.n_nodes, g.u, g.v, g.time_s, self.trans.src, self.trans.dst, self.iic,
                               self.risk, self.anomaly, self.roughness)

    def with_crowd(self, new_segments: list[dict], clusters: list[dict]) -> "RoadNetwork":
        """The network with more roughness segments and the anomaly map's main clusters now: a new
        network sharing this one's graph, risk and turns (a route being planned on this one is
        undisturbed).  The segments are added to the running sums, so a refresh costs what came
        since; RAC is recomputed only when what it reads of the clusters (their kind, label and
        position, not their daily weight) changed; otherwise nothing new gives this network back."""
        same_rac = _rac_key(clusters) == _rac_key(self.clusters)
        if not new_segments and same_rac:
            return self
        new = copy.copy(self)
        if new_segments:
            new.rough_sums = self.rough_sums.copy().add(new_segments)
            new.segments = self.segments + list(new_segments)
            new.roughness, new.crowd_rough = new.rough_sums.ri()
        new.clusters = list(clusters)
        if not same_rac:
            new.anomaly = edge_anomaly_cost(self.graph, new.clusters)
        new.planner = self.planner.with_crowd(new.anomaly, new.roughness)
        return new

    @classmethod
    def from_osm(cls, path: str | Path, **kw) -> "RoadNetwork":
        from gateway.routing.osm import load_osm
        return cls(load_osm(path), **kw)

    def route(self, a: tuple[float, float], b: tuple[float, float], w: Weights,
              conditions: Conditions | None = None) -> Route:
        """The best route between the junctions nearest to ``a`` and ``b``.  ``conditions`` other than the
        network's scale every edge's RRI by the same factor (§6.4), which is the same as scaling the risk
        weight: no rebuild per request; the reported risk total is the corrected one."""
        s = self.graph.nearest_node(*a)
        d = self.graph.nearest_node(*b)
        ratio = 1.0 if conditions is None else conditions.factor() / self.conditions.factor()
        r = self.planner.route(s, d, replace(w, risk=w.risk * ratio) if ratio != 1.0 else w)
        if ratio != 1.0:
            r.totals["risk"] *= ratio
        return r

    def alternatives(self, a: tuple[float, float], b: tuple[float, float], conditions: Conditions | None = None,
                     alphas: tuple[float, ...] = (0.0, 20.0, 60.0, 150.0, 400.0, 1000.0)) -> list[tuple[float, Route]]:
        """Pareto-different routes in (time, risk): the time–risk trade-off swept over α (6.10); routes that
        repeat or are dominated by another are dropped."""
        found: list[tuple[float, Route]] = []
        for al in alphas:
            r = self.route(a, b, Weights(time=1.0, risk=al, anomaly=3.0, turn=0.5), conditions)
            if any(r.edges == x.edges for _, x in found):
                continue
            found.append((al, r))
        keep = []
        for al, r in found:
            t, k = r.totals["time"], r.totals["risk"]
            if not any((x.totals["time"] <= t and x.totals["risk"] <= k) and (x.totals["time"] < t or x.totals["risk"] < k)
                       for _, x in found):
                keep.append((al, r))
        return keep

    def geojson(self, r: Route, name: str = "") -> dict:
        g = self.graph
        coords: list[list[float]] = []
        for e in r.edges:
            pts = [[float(lo), float(la)] for la, lo in g.geometry[e]]
            coords.extend(pts if not coords else pts[1:])
        return {"type": "Feature", "geometry": {"type": "LineString", "coordinates": coords},
                "properties": {"profile": name, "nodes": [int(g.node_id[n]) for n in r.nodes], "cost": r.cost,
                               "totals": {"time_s": r.totals["time"], "rwt_s": r.totals["rwt"], "risk": r.totals["risk"],
                                          "anomaly": r.totals["anomaly"], "turn": r.totals["turn"],
                                          "length_m": float(g.length_m[r.edges].sum()) if r.edges else 0.0}}}
