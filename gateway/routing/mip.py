"""The route MIP of thesis (6.11)–(6.14) with scipy's HiGHS (a cross-check on small graphs).

Corrected (errata, ch. 6): (6.12) and (6.13) are printed alike; the second must be the flow
*into* ``d``.  With turn costs the variables are on the edge-based graph: ``x_e`` (edge e
used) and ``y_t`` (transition t used), minimising ``Σ c_e x_e + w_turn Σ IIC_t y_t``
subject to: one edge out of ``s`` and one into ``d`` (6.12)–(6.13 corrected); for every
edge, flow in = flow out at its ends — ``x_e = [u_e = s] start_e + Σ_{t→e} y_t`` and
``x_e = [v_e = d] end_e + Σ_{t from e} y_t`` — the edge form of (6.14).  With costs ≥ 0
no subtour elimination is needed for the optimal value (a detached cycle only adds cost;
a zero-cost one does not change the value, which is what the check compares).
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import Bounds, LinearConstraint, milp
from scipy.sparse import lil_matrix

from gateway.routing.planner import Planner, RouteError, Weights


def mip_cost(p: Planner, s: int, d: int, w: Weights) -> float:
    E, T = p.n_edges, len(p.t_src)
    ec = p.edge_cost(w)
    starts = np.flatnonzero(p.u == s)
    ends = np.flatnonzero(p.v == d)
    nS, nD = len(starts), len(ends)
    # variables: x (E), y (T), start (nS), end (nD)
    n = E + T + nS + nD
    c = np.concatenate([ec, w.turn * p.t_turn, np.zeros(nS + nD)])
    A = lil_matrix((2 * E + 2, n))
    for e in range(E):
        A[e, e] = 1.0                                   # x_e − (start_e) − Σ_{t→e} y_t = 0
        A[E + e, e] = 1.0                               # x_e − (end_e) − Σ_{t from e} y_t = 0
    for k in range(T):
        A[p.t_dst[k], E + k] = -1.0
        A[E + p.t_src[k], E + k] = -1.0
    for j, es in enumerate(starts):
        A[es, E + T + j] = -1.0
        A[2 * E, E + T + j] = 1.0                        # (6.12): one edge out of s
    for j, ed in enumerate(ends):
        A[E + ed, E + T + nS + j] = -1.0
        A[2 * E + 1, E + T + nS + j] = 1.0               # (6.13) corrected: one edge into d
    b = np.zeros(2 * E + 2)
    b[2 * E:] = 1.0
    res = milp(c, constraints=LinearConstraint(A.tocsr(), b, b), integrality=np.ones(n),
               bounds=Bounds(0, 1))
    if res.status != 0 or res.x is None:
        raise RouteError(f"MIP: no route from {s} to {d} ({res.message})")
    return float(res.fun)
