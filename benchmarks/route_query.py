"""Route query time on the Monaco OpenStreetMap graph (../shared/data/osm/monaco.osm.pbf) with turn
costs (IIC, Table 7.2) and per-request weights: the planner (edge-based Dijkstra, scipy csgraph) side
by side with networkx's Dijkstra on the same edge-based graph (a weight function evaluating the same
per-request costs), same queries, same answers checked.

Run: python benchmarks/route_query.py [--queries 300]
"""
from __future__ import annotations

import argparse
import logging
import time
from pathlib import Path

import networkx as nx
import numpy as np
from tqdm import tqdm

from gateway.routing.network import RoadNetwork
from gateway.routing.planner import RouteError, Sigmoid, Weights

MAP = Path(__file__).resolve().parents[2] / "shared" / "data" / "osm" / "monaco.osm.pbf"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--map", default=str(MAP))
    ap.add_argument("--queries", type=int, default=300)
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    if not Path(args.map).is_file():
        raise SystemExit(f"map not found at {args.map} (../shared/data/osm)")
    t0 = time.perf_counter()
    net = RoadNetwork.from_osm(args.map)
    t_load = time.perf_counter() - t0
    p = net.planner
    E = p.n_edges
    # the same edge-based graph for networkx: vertices = edges + a source per node, arcs = transitions
    L = nx.DiGraph()
    L.add_nodes_from(range(E))
    L.add_edges_from(zip(p.t_src.tolist(), p.t_dst.tolist(), ({"k": k} for k in range(len(p.t_src)))))
    rng = np.random.default_rng(1)
    has_out = np.zeros(p.n_nodes, bool); has_out[p.u] = True
    has_in = np.zeros(p.n_nodes, bool); has_in[p.v] = True
    cand = np.flatnonzero(has_out & has_in)
    ours, theirs, diffs, n_ok = [], [], [], 0
    for _ in tqdm(range(args.queries), desc="queries"):
        s, d = (int(x) for x in rng.choice(cand, 2, replace=False))
        w = Weights(1.0, float(rng.uniform(0, 300)), float(rng.uniform(0, 10)), float(rng.uniform(0, 3)),
                    Sigmoid(0.8, 1.2, 0.076, 36.5))
        t = time.perf_counter()
        try:
            r = p.route(s, d, w)
        except RouteError:
            r = None
        ours.append(time.perf_counter() - t)
        t = time.perf_counter()
        ec = p.edge_cost(w)
        turn = p.t_turn
        starts, ends = np.flatnonzero(p.u == s), set(np.flatnonzero(p.v == d).tolist())
        L.add_node("S"); L.add_node("T")
        L.add_edges_from(("S", int(e), {"k": -1}) for e in starts)
        L.add_edges_from((int(e), "T", {"k": -2}) for e in ends)

        def weight(a, b, data):
            k = data["k"]
            if k == -2:
                return 0.0
            return float(ec[b]) if k == -1 else float(ec[b] + w.turn * turn[k])
        try:
            ref = nx.dijkstra_path_length(L, "S", "T", weight=weight)
        except nx.NetworkXNoPath:
            ref = None
        theirs.append(time.perf_counter() - t)
        L.remove_node("S"); L.remove_node("T")
        if (r is None) != (ref is None):
            raise SystemExit(f"planner and networkx disagree on reachability for {s} → {d}")
        if r is not None:
            diffs.append(abs(r.cost - ref) / max(ref, 1e-9))
            n_ok += 1
    a, b = np.array(ours) * 1e3, np.array(theirs) * 1e3
    print(f"\nMonaco: {p.n_nodes} junctions, {E} directed edges, {len(p.t_src)} transitions (turns); map loaded in "
          f"{t_load:.2f} s; {args.queries} queries with per-request weights ({n_ok} reachable)")
    print(f"planner (edge-based Dijkstra, scipy csgraph): p50 {np.median(a):.2f} ms, p99 {np.percentile(a, 99):.2f} ms")
    print(f"networkx Dijkstra, same edge-based graph:     p50 {np.median(b):.2f} ms, p99 {np.percentile(b, 99):.2f} ms")
    print(f"speed-up p50: {np.median(b) / np.median(a):.1f}x; largest relative cost difference {max(diffs):.1e}")


if __name__ == "__main__":
    main()
