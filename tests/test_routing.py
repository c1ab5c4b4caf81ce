"""Route planning with turn costs (thesis (6.10), (7.8)): exact on generated graphs against an
independent networkx reference on the edge-based graph, and a brute-force search on small ones."""
from __future__ import annotations

import itertools
import json
import math
import subprocess
import sys

import networkx as nx
import numpy as np
import pytest

from gateway.routing.generic import GraphFileError, load_generic
from gateway.routing.planner import RouteError, Sigmoid, Weights


def random_graph(rng, n=30, p=0.12, undirected=False):
    G = nx.gnp_random_graph(n, p, seed=int(rng.integers(1 << 30)), directed=not undirected)
    G = nx.MultiDiGraph(G) if not undirected else nx.Graph(G)
    if not undirected and rng.random() < 0.5:             # a parallel edge or two
        for a, b in list(G.edges())[:2]:
            G.add_edge(a, b)
    for e in (G.edges(keys=True) if G.is_multigraph() else G.edges()):
        d = G.edges[e]
        d["time"] = float(rng.uniform(5, 120))
        d["risk"] = float(rng.uniform(0, 10))
        d["anomaly"] = float(rng.choice([0.0, 0.0, rng.uniform(0, 20)]))
        if rng.random() < 0.7:
            d["roughness"] = float(rng.uniform(0.3, 1.3))
    G = nx.relabel_nodes(G, {i: f"n{i}" for i in G.nodes})
    turns = []
    for via in G.nodes:
        preds = list(G.predecessors(via)) if G.is_directed() else list(G.neighbors(via))
        succs = list(G.successors(via)) if G.is_directed() else list(G.neighbors(via))
        for a in preds:
            for b in succs:
                if rng.random() < 0.6:
                    turns.append((a, via, b, float(rng.choice([0.0, rng.uniform(0, 16)]))))
    return G, turns


def write(tmp_path, G, turns, k):
    gp = tmp_path / f"g{k}.graphml"
    nx.write_graphml(G, gp)
    tp = tmp_path / f"t{k}.csv"
    tp.write_text("from,via,to,cost\n" + "".join(f"{a},{v},{b},{c}\n" for a, v, b, c in turns))
    return gp, tp


def reference(G, turns, s, d, w: Weights):
    """networkx Dijkstra on the line graph built here, independently of the planner."""
    tc = {(a, v, b): c for a, v, b, c in turns}
    arcs = []
    if G.is_multigraph():
        arcs = [(a, b, k, dd) for a, b, k, dd in G.edges(keys=True, data=True)]
    else:
        for a, b, dd in G.edges(data=True):
            arcs += [(a, b, 0, dd), (b, a, 0, dd)] if not G.is_directed() else [(a, b, 0, dd)]

    def ecost(dd):
        s_ = w.sigmoid(dd["roughness"]) if "roughness" in dd else 1.0
        return w.time * dd["time"] * float(s_) + w.risk * dd.get("risk", 0) + w.anomaly * dd.get("anomaly", 0)
    L = nx.DiGraph()
    for i, (a, b, k, dd) in enumerate(arcs):
        if a == s:
            L.add_edge("S", i, weight=ecost(dd))
        if b == d:
            L.add_edge(i, "T", weight=0.0)
        for j, (a2, b2, k2, dd2) in enumerate(arcs):
            if a2 == b:
                L.add_edge(i, j, weight=ecost(dd2) + w.turn * tc.get((a, b, b2), 0.0))
    try:
        return nx.dijkstra_path_length(L, "S", "T")
    except (nx.NetworkXNoPath, nx.NodeNotFound):
        return None


WEIGHTS = [Weights(), Weights(1.0, 0.2, 0.1, 1.0), Weights(0.5, 2.0, 0.0, 3.0, Sigmoid(0.8, 1.2, 0.8, 8.0)),
           Weights(0.0, 1.0, 1.0, 0.5)]


def test_planner_equals_an_independent_reference_on_generated_graphs(tmp_path):
    rng = np.random.default_rng(20261212)
    checked = 0
    for k in range(12):
        G, turns = random_graph(rng, n=int(rng.integers(8, 30)), undirected=bool(k % 4 == 3))
        gp, tp = write(tmp_path, G, turns, k)
        planner, names = load_generic(gp, tp)
        idx = {n: i for i, n in enumerate(names)}
        for _ in range(6):
            s, d = rng.choice(names, 2, replace=False)
            w = WEIGHTS[int(rng.integers(len(WEIGHTS)))]
            ref = reference(G, turns, s, d, w)
            if ref is None:
                with pytest.raises(RouteError, match="cannot be reached"):
                    planner.route(idx[s], idx[d], w)
                continue
            r = planner.route(idx[s], idx[d], w)
            assert r.cost == pytest.approx(ref, rel=1e-9, abs=1e-9)
            assert names[r.nodes[0]] == s and names[r.nodes[-1]] == d
            assert planner.path_cost(r.edges, w) == pytest.approx(r.cost, rel=1e-12)
            checked += 1
    assert checked > 40


def brute_force(planner, s, d, w, max_len=7):
    """Every edge walk of up to max_len edges from s to d (turn costs make walks, not paths, the search space)."""
    best = math.inf
    frontier = [[e] for e in range(planner.n_edges) if planner.u[e] == s]
    for _ in range(max_len):
        nxt = []
        for p in frontier:
            if planner.v[p[-1]] == d:
                best = min(best, planner.path_cost(p, w))
            for f in range(planner.n_edges):
                if planner.u[f] == planner.v[p[-1]] and (p[-1], f) in planner._pair:
                    nxt.append(p + [f])
        frontier = nxt
    return best


def test_planner_equals_brute_force_on_small_graphs_with_turn_costs(tmp_path):
    rng = np.random.default_rng(7)
    for k in range(6):
        G, turns = random_graph(rng, n=6, p=0.4)
        gp, tp = write(tmp_path, G, turns, k)
        planner, names = load_generic(gp, tp)
        for s, d in itertools.permutations(range(len(names)), 2):
            w = WEIGHTS[(s + d) % len(WEIGHTS)]
            bf = brute_force(planner, s, d, w)
            try:
                r = planner.route(s, d, w)
            except RouteError:
                assert bf == math.inf
                continue
            assert r.cost <= bf + 1e-9                         # never worse than any walk of ≤ 7 edges
            if len(r.edges) <= 7:
                assert r.cost == pytest.approx(bf, rel=1e-9, abs=1e-9)


def test_a_turn_cost_changes_the_route(tmp_path):
    """A square with a diagonal shortcut that needs a left turn: expensive turns send the route round."""
    G = nx.DiGraph()
    for a, b, t in [("a", "b", 10), ("b", "c", 10), ("a", "x", 10), ("x", "c", 12), ("b", "x", 1)]:
        G.add_edge(a, b, time=float(t))
    gp, tp = write(tmp_path, G, [("a", "b", "x", 50.0)], 0)
    planner, names = load_generic(gp, tp)
    i = {n: k for k, n in enumerate(names)}
    assert [names[n] for n in planner.route(i["a"], i["c"], Weights(turn=0.0)).nodes] == ["a", "b", "c"]
    G.add_edge("b", "c", time=30.0)
    gp, tp = write(tmp_path, G, [("a", "b", "c", 50.0)], 1)
    planner, names = load_generic(gp, tp)
    assert [names[n] for n in planner.route(i["a"], i["c"], Weights(turn=1.0)).nodes] == ["a", "x", "c"]
    assert [names[n] for n in planner.route(i["a"], i["c"], Weights(turn=0.0)).nodes] == ["a", "x", "c"]


def test_route_cli_prints_json_and_refuses_bad_input(tmp_path):
    rng = np.random.default_rng(3)
    G, turns = random_graph(rng, n=12, p=0.3)
    gp, tp = write(tmp_path, G, turns, 0)
    planner, names = load_generic(gp, tp)
    s, d = names[0], names[-1]
    w = Weights(1.0, 0.2, 0.1, 1.0, Sigmoid(0.8, 1.2, 0.8, 8.0))
    args = [sys.executable, "-m", "onboard.cli", "route", "--graph", str(gp), "--turn-costs", str(tp), "--from", s,
            "--to", d, "--weights", "time=1,risk=0.2,anomaly=0.1,turn=1", "--sigmoid", "0.8,1.2,0.8,8"]
    p = subprocess.run(args, capture_output=True, text=True)
    ref = reference(G, turns, s, d, w)
    if ref is None:
        assert p.returncode != 0 and "cannot be reached" in p.stderr
    else:
        out = json.loads(p.stdout)
        assert p.returncode == 0 and out["nodes"][0] == s and out["nodes"][-1] == d
        assert out["cost"] == pytest.approx(ref, rel=1e-9)
        assert set(out["totals"]) >= {"time", "risk", "anomaly", "turn"}
    bad = subprocess.run(args[:6] + ["--from", "nope", "--to", d], capture_output=True, text=True)
    assert bad.returncode == 2 and "unknown node" in bad.stderr
    wbad = subprocess.run(args[:-4] + ["--weights", "time=1,speed=3"], capture_output=True, text=True)
    assert wbad.returncode == 2 and "speed" in wbad.stderr
    (tmp_path / "broken.graphml").write_text("<graphml><oops")
    fb = subprocess.run(args[:5] + [str(tmp_path / "broken.graphml"), "--from", s, "--to", d], capture_output=True, text=True)
    assert fb.returncode == 2 and "GraphML" in fb.stderr


def test_bad_turn_cost_files_are_refused(tmp_path):
    G = nx.DiGraph()
    G.add_edge("a", "b", time=1.0)
    G.add_edge("b", "c", time=1.0)
    gp = tmp_path / "g.graphml"
    nx.write_graphml(G, gp)
    for text, why in [("a,b,zz,1\n", "unknown node"), ("a,b,c\n", "from,via,to,cost"), ("a,b,c,-1\n", ">= 0"),
                      ("a,b,c,x\n", "not a number")]:
        (tmp_path / "t.csv").write_text(text)
        with pytest.raises(GraphFileError, match=why):
            load_generic(gp, tmp_path / "t.csv")
    G.add_edge("c", "a", time=-3.0)
    nx.write_graphml(G, gp)
    with pytest.raises(GraphFileError, match="time"):
        load_generic(gp)


def test_the_route_mip_agrees_with_the_planner(tmp_path):
    """(6.11)–(6.14), corrected, on the edge-based graph with scipy's HiGHS: the same optimal cost."""
    from gateway.routing.mip import mip_cost
    rng = np.random.default_rng(11)
    n_checked = 0
    for k in range(4):
        G, turns = random_graph(rng, n=10, p=0.3)
        gp, tp = write(tmp_path, G, turns, k)
        planner, names = load_generic(gp, tp)
        for _ in range(5):
            s, d = (int(x) for x in rng.choice(len(names), 2, replace=False))
            w = WEIGHTS[int(rng.integers(len(WEIGHTS)))]
            try:
                r = planner.route(s, d, w)
            except RouteError:
                with pytest.raises(RouteError):
                    mip_cost(planner, s, d, w)
                continue
            assert mip_cost(planner, s, d, w) == pytest.approx(r.cost, rel=1e-7, abs=1e-7)
            n_checked += 1
    assert n_checked >= 10
