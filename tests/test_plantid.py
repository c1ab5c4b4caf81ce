"""The car's wheel-hop bands (onboard/detection/plantid.py) and how the learned decision reads them."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from onboard.config import PipelineConfig
from onboard.detection.plantid import HopBands, hop_frequency_hz
from onboard.detection.select import plant_bands
from onboard.detection.window import WindowDetector, WindowLayout
from onboard.errors import ConfigError
from onboard.pipeline import OnboardPipeline
from onboard.replay_run import make_tracker, replay_frames
from replay.logs import drive_frames
from replay.sim.drive import DriveSpec, simulate_drive

EDGES = (0.5, 0.88, 1.25)
T = 0.01


def test_hop_frequency_of_the_file(vehicle):
    # √((k_s + k_t)/m_u)/2π from the file's numbers, and it moves as the tyre does
    k, kt, mu = vehicle.spring_rate_n_per_m, vehicle.tire_stiffness_n_per_m, vehicle.unsprung_mass_kg
    assert hop_frequency_hz(vehicle) == pytest.approx(np.sqrt((k + kt) / mu) / (2 * np.pi))
    assert hop_frequency_hz(vehicle.scaled(tire_stiffness_n_per_m=0.8)) < hop_frequency_hz(vehicle)


def test_a_tone_below_or_above_the_hop_frequency_tips_the_ratio_and_noise_does_not():
    rng = np.random.default_rng(3)
    n = 6000
    tt = T * np.arange(n)
    hop = 12.0
    low = np.sin(2 * np.pi * 0.7 * hop * tt)[:, None]
    high = np.sin(2 * np.pi * 1.05 * hop * tt)[:, None]
    white = rng.normal(size=(n, 1))
    out = {}
    for name, x in (("low", low), ("high", high), ("white", white), ("white x3", 3 * white)):
        b = HopBands(1, hop, EDGES, T, tau_s=20.0)
        for k in range(0, n, 100):
            b.push(x[k:k + 100])
        out[name] = b.features()           # [log P0, log P1/P0]
    assert out["low"][1] < -2.0 and out["high"][1] > 2.0      # power 7x or more in the tone's band
    assert abs(out["white"][1]) < 0.3                      # two bands of about the same width
    # scaling the signal moves the level by log 9, not the ratio
    assert out["white x3"][0] - out["white"][0] == pytest.approx(np.log(9.0), abs=1e-6)
    assert out["white x3"][1] == pytest.approx(out["white"][1], abs=1e-6)


def test_nothing_before_the_first_averaged_block_and_a_restart_keeps_the_averages():
    b = HopBands(2, 12.0, EDGES, T)
    x = np.random.default_rng(0).normal(size=(300, 2))
    assert np.isnan(b.features()).all() and len(b.features()) == b.n_features == 4
    b.push(x[:100])                          # the filters' start-up: not averaged
    assert np.isnan(b.features()).all()
    b.push(x[100:200])
    before = b.features()
    assert np.isfinite(before).all()
    b.restart()                              # an outage: the next block warms the filters again
    b.push(x[200:300])
    assert np.array_equal(b.features(), before)


def test_bad_bands_and_blocks_are_refused():
    with pytest.raises(ConfigError, match="must rise"):
        HopBands(1, 12.0, (0.9, 0.5, 1.2), T)
    with pytest.raises(ConfigError, match="Nyquist"):
        HopBands(1, 12.0, (0.5, 1.0, 4.5), T)
    with pytest.raises(ConfigError, match="at least 3 edges"):
        WindowLayout(plant_bands=(0.5, 1.0))
    with pytest.raises(ValueError, match="expected"):
        HopBands(2, 12.0, EDGES, T).push(np.zeros((10, 3)))


def test_the_detector_is_refused_bands_its_layout_does_not_read(vehicle):
    cfg = PipelineConfig().detector
    lay = WindowLayout(plant_bands=EDGES)
    with pytest.raises(ConfigError, match="wheel-hop band features"):
        WindowDetector(cfg, None, lay)                       # the layout reads them: the detector needs them
    with pytest.raises(ConfigError, match="wheel-hop band features"):
        WindowDetector(cfg, None, WindowLayout(), plant=plant_bands(lay, vehicle, T))
    assert plant_bands(WindowLayout(), vehicle, T) is None


def _collect(vehicle, plant, seed: int = 11):
    """A collecting detector that reads the bands, over one simulated drive of ``plant``."""
    cfg = PipelineConfig()
    lay = WindowLayout(channels=("SuspDeflFL", "SuspDeflRL", "BodyAccelZ", "RollRate"), plant_bands=EDGES)
    det = WindowDetector(cfg.detector, None, lay, plant=plant_bands(lay, vehicle, cfg.runtime.period_s))
    sim = simulate_drive(DriveSpec(duration_s=60.0, seed=seed, road_class="B", speed_range_mps=(8, 20)), plant,
                         vehicle)
    pipe = OnboardPipeline(vehicle, cfg, detector=det)
    replay_frames(drive_frames(sim), vehicle, cfg, make_tracker(vehicle, cfg), pipeline=pipe)
    return det, lay


def test_the_bands_see_a_softer_tyre_and_every_candidate_carries_them(vehicle):
    nominal, lay = _collect(vehicle, vehicle)
    soft, _ = _collect(vehicle, vehicle.scaled(tire_stiffness_n_per_m=0.8))
    stiff, _ = _collect(vehicle, vehicle.scaled(tire_stiffness_n_per_m=1.2))
    # the front deflection's high-band share: down for the softer tyre, up for the stiffer, same road
    ratio = lambda d: d.plant.features()[2]
    assert ratio(soft) < ratio(nominal) - 0.1 and ratio(stiff) > ratio(nominal) + 0.1
    X = np.array([c.features for c in nominal.collected])
    assert X.shape[1] == lay.n_features and lay.n_plant == 4
    tail = X[:, -lay.n_plant:]
    late = np.array([c.t for c in nominal.collected]) > nominal.collected[0].t + 10.0
    assert np.isfinite(tail[late]).all()                # averaged long before these candidates
