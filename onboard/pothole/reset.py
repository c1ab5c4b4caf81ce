"""The chapter 5 pothole reset from the multi-phase model (issue: replace the non-physical (5.10)).

At the instant the wheel meets the rear edge (the switch to mode 3), the multi-phase state is
compared with the same quarter car rolling on without the pothole; the difference, in the
quarter-car states of (5.1) — ``x1`` the tyre deflection against the road it now stands on (the
rear edge, ``r`` higher), ``x2`` the hub's vertical velocity, ``x3`` the suspension deflection,
``x4`` the body's vertical velocity — is the reset ``x(t_p⁺) − x(t_p⁻)`` for
:class:`gateway.modes.cost.Pothole`.  Pure (it runs a simulation, no I/O).
"""
from __future__ import annotations

import numpy as np

from onboard.pothole.geometry import Pothole
from onboard.pothole.multiphase import REAR_EDGE, WheelParams, simulate


def multiphase_reset(length_m: float, edge_diff_m: float, speed_mps: float, depth_m: float,
                     wheel: WheelParams | None = None) -> np.ndarray:
    w = wheel or WheelParams()
    pot = Pothole(0.0, length_m, depth_m, edge_diff_m)
    tr = simulate(pot, speed_mps, w, x_start=-0.5)
    hits = [t for t, _, b in tr.switches if b == REAR_EDGE]
    flat = simulate(None, speed_mps, w, x_start=-0.5, t_end=float(tr.t[-1]))
    if not hits:                                  # flew over or stepped down: no rear-edge impact
        return np.zeros(4)
    k = min(int(np.searchsorted(tr.t, hits[0])), len(flat.t) - 1)
    a, b = tr.y[k], flat.y[k]
    x1 = (a[4] - edge_diff_m) - b[4]              # ring height over the road it meets, against flat rolling
    x2 = a[8] - b[8]
    x3 = (a[1] - a[2]) - (b[1] - b[2])
    x4 = a[7] - b[7]
    return np.array([x1, x2, x3, x4])
