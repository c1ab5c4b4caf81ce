"""The full-car plant's closed form (replay/sim/plant.py: the steps where the tyres hold, in Φ's
eigenbasis) is the step-by-step recursion it replaces: the same states on a rough town drive whose
tyres lift off, across damping-mode changes (one of them a single step long), with and without the
load transfer."""
from __future__ import annotations

import numpy as np
import pytest

from onboard.vehicle import load_vehicle
from replay.sim.drive import DriveSpec, road_inputs
from replay.sim.plant import FullCarPlant
from replay.sim.urban import UrbanSpec


@pytest.fixture(scope="module")
def rough_town():
    v = load_vehicle(None)
    spec = DriveSpec(duration_s=40, seed=3, road_class="C", urban=UrbanSpec())
    return v, road_inputs(spec, v, np.random.default_rng(spec.seed))


@pytest.mark.parametrize("loaded", [True, False])
def test_the_closed_form_is_the_step_by_step_recursion(rough_town, loaded):
    v, ri = rough_town
    plant = FullCarPlant(v, 0.001)
    n = len(ri.r)
    modes = (np.arange(n) // 7000) % v.n_modes
    modes[15000] = (modes[15000] + 2) % v.n_modes            # a mode in force for one step
    axy = ri.accel_xy if loaded else None
    out = plant.simulate(ri.r, ri.rdot, modes, axy)
    X = plant.simulate_stepwise(ri.r, ri.rdot, modes, axy)
    lifted = (out.tyre_force + plant.static_load < 1e-9).any(axis=1)
    assert lifted.sum() > 20                                  # the stepwise path was taken, more than once
    assert np.flatnonzero(np.diff(lifted.astype(int)) == 1).size >= 2
    scale = np.abs(X).max(axis=0)
    assert np.abs(out.defl - (X[:, :3] @ plant.T.T - X[:, 3:7])).max() < 1e-9
    assert (np.abs(out.hub_vel - X[:, 10:14]).max(axis=0) < 1e-9 * scale[10:14] + 1e-12).all()
    assert np.abs(out.roll_rate - X[:, 9]).max() < 1e-9 * scale[9] + 1e-12


def test_a_transition_matrix_without_a_trustworthy_eigenbasis_is_refused():
    defective = np.array([[1.0, 1.0], [0.0, 1.0]])            # a Jordan block: one eigenvector
    with pytest.raises(ValueError, match="eigenbasis"):
        FullCarPlant._eigen(defective)
