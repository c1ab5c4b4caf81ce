"""A family of cars around one vehicle file (replay/sim/family.py) and the trainer's --family."""
from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.config import PipelineConfig
from onboard.detection.window import WindowDetector, WindowLayout
from onboard.errors import ConfigError
from onboard.pipeline import OnboardPipeline
from onboard.vehicle import load_vehicle
from replay.sim.family import FamilySpread, draw_car


def test_drawn_cars_lie_within_the_spread_keep_the_sensors_and_are_reproducible():
    base, spread = load_vehicle(), FamilySpread()
    cars = [draw_car(base, np.random.default_rng(s)) for s in range(40)]
    assert cars[7] == draw_car(base, np.random.default_rng(7))
    within = lambda x, r: r[0] - 1e-9 <= x <= r[1] + 1e-9
    for car in cars:
        assert car.sensors == base.sensors and car.n_modes == base.n_modes and car.default_mode == base.default_mode
        m = car.sprung_mass_kg / base.sprung_mass_kg
        assert within(m, spread.body_mass)
        assert within(car.spring_rate_n_per_m / base.spring_rate_n_per_m / m, spread.body_stiffness)
        ratio = [c / math.sqrt(car.spring_rate_n_per_m * car.sprung_mass_kg) for c in car.damping_modes_ns_per_m]
        base_ratio = [c / math.sqrt(base.spring_rate_n_per_m * base.sprung_mass_kg) for c in base.damping_modes_ns_per_m]
        assert within(ratio[0] / base_ratio[0], spread.damping)
        assert np.allclose(np.array(ratio) / ratio[0], np.array(base_ratio) / base_ratio[0])   # the modes keep their steps
        assert within(car.unsprung_mass_kg / base.unsprung_mass_kg, spread.unsprung_mass)
        assert within(car.tire_stiffness_n_per_m / base.tire_stiffness_n_per_m, spread.tire_stiffness)
        assert within(car.wheelbase_m, spread.wheelbase_m)
        assert within(car.front_axle_m / car.wheelbase_m, spread.front_share)
        assert car.cg_to_left_m == car.cg_to_right_m and within(car.cg_to_left_m / base.cg_to_left_m, spread.track)
    # the draws spread over the ranges, not stuck at one corner
    wbs = [c.wheelbase_m for c in cars]
    assert max(wbs) - min(wbs) > 0.4
    masses = [c.sprung_mass_kg for c in cars]
    assert max(masses) / min(masses) > 1.6


def test_every_drawn_car_gets_its_estimator_gains_and_observer():
    base = load_vehicle()
    for s in range(6):
        car = draw_car(base, np.random.default_rng(100 + s))
        OnboardPipeline(car, PipelineConfig())          # JDP gains (Theorem 3.1) per mode, observer (3.5)


@pytest.mark.parametrize("bad", [dict(body_mass=(1.3, 0.6)), dict(tire_stiffness=(0.0, 1.2)),
                                 dict(wheelbase_m=(2.6, math.inf)), dict(front_share=(0.4, 1.2))])
def test_a_bad_spread_is_refused(bad):
    with pytest.raises(ValueError, match="family spread"):
        FamilySpread(**bad)


def test_collect_mode_aligns_the_rear_axle_to_the_training_wheelbase():
    cfg = PipelineConfig().detector
    assert WindowDetector(cfg, None, WindowLayout(), wheelbase_m=3.1, trained_wheelbase_m=2.87).rear_shift_m \
        == pytest.approx(0.23)
    assert WindowDetector(cfg, None, WindowLayout(), wheelbase_m=3.1).rear_shift_m == 0.0
    with pytest.raises(ConfigError, match="training wheelbase"):
        WindowDetector(cfg, None, WindowLayout(), wheelbase_m=3.1, trained_wheelbase_m=-1.0)


def test_a_family_drive_is_its_own_car_on_the_same_road():
    from replay.sim.train_detector import _collect_job
    lay = WindowLayout()
    job = lambda k, fam: _collect_job((k, 7000, 40.0, 0.2, None, lay, ("envelope",), (1.0, 1.0), None, False, "ABC",
                                       (0.0, 0.0), None, fam, (), None, 0.0))
    same, drawn = job(0, None), job(0, FamilySpread())
    assert drawn.truth_kind == same.truth_kind and len(drawn.truth_s) > 0
    assert len(drawn.s) > 5 and not (drawn.X.shape == same.X.shape and np.allclose(drawn.X, same.X))
    assert np.array_equal(job(0, FamilySpread()).X, drawn.X)          # reproducible by seed
