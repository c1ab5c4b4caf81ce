"""A planner from a generic graph file (benchmarks, outside tools): GraphML edges with ``time`` (s),
``risk`` (RRI), ``anomaly`` (RAC), optional ``roughness`` (RI); a CSV of transition costs
``from,via,to,cost`` (IIC).  Every pair of edges meeting at a node is a transition (cost 0
unless the CSV gives one); an undirected graph has both directions of each edge.  Bad
files, missing attributes, negative or non-numeric values and unknown nodes in the CSV are
refused with their line or edge named."""
from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from gateway.routing.planner import Planner


class GraphFileError(ValueError):
    pass


def _num(d: dict, key: str, where: str, default: float | None = None) -> float:
    if key not in d:
        if default is None:
            raise GraphFileError(f"{where}: missing edge attribute {key!r}")
        return default
    try:
        v = float(d[key])
    except (TypeError, ValueError):
        raise GraphFileError(f"{where}: {key}={d[key]!r} is not a number") from None
    if not math.isfinite(v) or v < 0:
        raise GraphFileError(f"{where}: {key}={v} must be finite and >= 0")
    return v


def load_generic(graph_path: str | Path, turn_costs: str | Path | None = None) -> tuple[Planner, list[str]]:
    """``(planner, node names)``; node ``i`` of the planner is ``names[i]``."""
    import networkx as nx
    gp = Path(graph_path)
    try:
        G = nx.read_graphml(gp)
    except FileNotFoundError:
        raise GraphFileError(f"{gp}: no such file") from None
    except Exception as exc:            # networkx raises several kinds for bad XML / GraphML
        raise GraphFileError(f"{gp}: not a readable GraphML file: {exc}") from None
    names = [str(n) for n in G.nodes]
    index = {n: i for i, n in enumerate(names)}
    rows = []
    items = G.edges(keys=True, data=True) if G.is_multigraph() else ((a, b, 0, d) for a, b, d in G.edges(data=True))
    for a, b, _, d in items:
        where = f"{gp}: edge {a}→{b}"
        t = _num(d, "time", where)
        r = _num(d, "risk", where, 0.0)
        an = _num(d, "anomaly", where, 0.0)
        ri = _num(d, "roughness", where, float("nan")) if "roughness" in d else float("nan")
        rows.append((index[str(a)], index[str(b)], t, r, an, ri))
        if not G.is_directed():
            rows.append((index[str(b)], index[str(a)], t, r, an, ri))
    if not rows:
        raise GraphFileError(f"{gp}: no edges")
    arr = np.array(rows, float)
    u, v = arr[:, 0].astype(np.int64), arr[:, 1].astype(np.int64)
    extra: dict[tuple[int, int, int], float] = {}
    if turn_costs is not None:
        tp = Path(turn_costs)
        try:
            fh = tp.open(newline="")
        except OSError as exc:
            raise GraphFileError(f"{tp}: {exc.strerror}") from None
        with fh:
            for k, row in enumerate(csv.reader(fh), start=1):
                if not row or (k == 1 and row[0].strip().lower() == "from"):
                    continue
                if len(row) != 4:
                    raise GraphFileError(f"{tp}:{k}: want from,via,to,cost, got {row!r}")
                a, via, b, c = (x.strip() for x in row)
                for n in (a, via, b):
                    if n not in index:
                        raise GraphFileError(f"{tp}:{k}: unknown node {n!r}")
                try:
                    cost = float(c)
                except ValueError:
                    raise GraphFileError(f"{tp}:{k}: cost {c!r} is not a number") from None
                if not math.isfinite(cost) or cost < 0:
                    raise GraphFileError(f"{tp}:{k}: cost must be finite and >= 0")
                extra[(index[a], index[via], index[b])] = cost
    order = np.argsort(u, kind="stable")
    starts = np.searchsorted(u[order], np.arange(len(names) + 1))
    src, dst, tc = [], [], []
    for e in range(len(u)):
        for f in order[starts[v[e]]:starts[v[e] + 1]]:
            src.append(e); dst.append(int(f))
            tc.append(extra.get((int(u[e]), int(v[e]), int(v[f])), 0.0))
    planner = Planner(len(names), u, v, arr[:, 2], np.array(src, np.int64), np.array(dst, np.int64), np.array(tc),
                      arr[:, 3], arr[:, 4], arr[:, 5])
    return planner, names
