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


class ResetTable:
    """Multi-phase resets on a grid of pothole length, depth and speed, interpolated (clipped to the grid):
    what a service evaluating many requests uses instead of a simulation per pothole."""

    def __init__(self, lengths, depths, speeds, values: np.ndarray, edge_diff_m: float = 0.0, source: str = ""):
        from scipy.interpolate import RegularGridInterpolator
        self.axes = tuple(np.asarray(a, float) for a in (lengths, depths, speeds))
        self.values = np.asarray(values, float)
        self.edge_diff_m, self.source = edge_diff_m, source
        self._f = RegularGridInterpolator(self.axes, self.values)

    @classmethod
    def build(cls, wheel: WheelParams, lengths=(0.2, 0.3, 0.45, 0.7, 1.0, 1.4), depths=(0.02, 0.04, 0.07, 0.1),
              speeds=(5.0, 10.0, 15.0, 20.0, 25.0), edge_diff_m: float = 0.0, progress=None) -> "ResetTable":
        vals = np.zeros((len(lengths), len(depths), len(speeds), 4))
        for i, L in enumerate(lengths):
            for j, d in enumerate(depths):
                for k, v in enumerate(speeds):
                    vals[i, j, k] = multiphase_reset(L, edge_diff_m, v, d, wheel)
                    if progress:
                        progress()
        return cls(lengths, depths, speeds, vals, edge_diff_m)

    def __call__(self, length_m: float, depth_m: float, speed_mps: float) -> np.ndarray:
        q = [float(np.clip(x, a[0], a[-1])) for x, a in zip((length_m, depth_m, speed_mps), self.axes)]
        return self._f(q)[0]

    def to_json(self) -> dict:
        return {"lengths_m": self.axes[0].tolist(), "depths_m": self.axes[1].tolist(), "speeds_mps": self.axes[2].tolist(),
                "edge_diff_m": self.edge_diff_m, "values": np.round(self.values, 6).tolist(), "source": self.source}

    @classmethod
    def from_json(cls, d: dict) -> "ResetTable":
        return cls(d["lengths_m"], d["depths_m"], d["speeds_mps"], np.array(d["values"]), d.get("edge_diff_m", 0.0),
                   d.get("source", ""))
