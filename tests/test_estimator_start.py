"""The JDP's (re)start (``estimator.settle_s``): it averages the first window of measurements, starts
again from the steady state they imply (biases, the forces that hold the deflections:
:func:`onboard.estimation.base.equilibrium`) and re-runs the window, so that an accelerometer bias,
a car already braking or a restart on a rough road does not excite the slow heave-velocity mode; the
observer (3.5) goes over the window again, and detection starts on the settled estimate."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from onboard.config import PipelineConfig, RuntimeConfig
from onboard.errors import ConfigError
from onboard.estimation import InputObserver, make_estimator
from onboard.estimation.base import EstimatorConfig, augment, equilibrium, sigma_xi_diag
from onboard.halfcar import build_halfcar
from onboard.replay_run import make_tracker, replay_frames
from onboard.vehicle import load_vehicle
from replay.logs import drive_frames
from replay.sim.drive import DriveSpec, simulate_drive
from replay.sim.plant import FullCarPlant

T = 0.01


def _run(v, cfg: EstimatorConfig, Y: np.ndarray, mode: int) -> tuple[np.ndarray, np.ndarray]:
    """x̂ and ŵ per tick, with the observer going over the settling window again as the pipeline does."""
    est = make_estimator(v, cfg, T)
    obs = InputObserver(v, 60.0, T, known_inputs=bool(cfg.force_walk))
    X, W = [], []
    for y in Y:
        x = est.step(y, mode)
        rerun = est.take_rerun()
        if rerun:
            obs.reset()
            W = W[:len(W) - len(rerun) + 1]
            for xr, mr, _, fr in rerun[:-1]:
                W.append(obs.step(xr, mr, fr))
            X = X[:len(X) - len(rerun) + 1] + [xr for xr, *_ in rerun[:-1]]
        X.append(x)
        W.append(obs.step(x, mode, est.force if cfg.force_walk else None))
    return np.array(X), np.array(W)


def test_equilibrium_is_the_biases_and_the_force_that_hold_a_still_cars_readings():
    """A still car whose accelerometer and gyro read a bias and whose front-left corner is held down
    by a steady force: the equilibrium of the augmented half-car gives back those biases and that
    force exactly. Without force states the springs cannot hold a deflection: only the biases are set."""
    v = load_vehicle()
    cfg = EstimatorConfig()
    m = augment(build_halfcar(v, 2), cfg)
    assert m.bias_outputs == ("BodyAccelZ", "RollRate") and m.n_force == 1
    z = np.zeros(m.A.shape[0])
    z[4:7] = [0.2, 0.004, -0.6]                           # biases, then the force (heave m/s²)
    z[:4] = -np.linalg.solve(m.A[:4, :4], m.A[:4, 4:] @ z[4:])     # the deflections it holds, at rest
    y = m.C @ z
    assert abs(y[0]) > 0.005                                # a deflection of some millimetres
    sd = sigma_xi_diag(m.base.outputs, cfg)
    assert np.allclose(equilibrium(m, y, None, sd), z, atol=1e-9)
    plain = augment(build_halfcar(v, 2), dataclasses.replace(cfg, force_walk=0.0))
    zp = equilibrium(plain, y, None, sd)
    assert np.allclose(zp[4:], [0.2, 0.004]) and np.allclose(zp[:4], 0.0, atol=1e-12)


def _braking(v, ax_level: float, from_s: float, bias: float, seconds: float = 14.0) -> np.ndarray:
    """The FL/RL car's outputs on a flat road, braking at ``ax_level`` from ``from_s`` on (before
    the start if negative), its accelerometer reading ``bias``."""
    dt = 0.001
    n = int(seconds / dt)
    t = np.arange(n) * dt
    ax = ax_level * np.convolve((t > from_s).astype(float), np.ones(300) / 300, mode="same")
    out = FullCarPlant(v, dt).simulate(np.zeros((n, 4)), np.zeros((n, 4)), 2, np.column_stack([ax, np.zeros(n)]))
    idx = np.arange(9, n, 10)
    return np.column_stack([out.defl[idx, 0], out.accel_z[idx] + bias, out.roll_rate[idx]])


@pytest.mark.parametrize("ax, from_s, bias", [(0.0, 0.0, 0.3), (-2.0, -1.0, -0.3), (-3.0, 1.0, 0.3)],
                         ids=["still, biased", "braking from the start", "braking in the window"])
def test_a_start_biased_or_braking_settles_where_one_from_zero_runs_off(ax, from_s, bias):
    """From the end of the warm-up on, ŵ (the road's velocity: zero on this flat road) stays within
    0.1 m/s; the same estimator started from zero (``settle_s = 0``) splits the bias between its bias
    and force states and runs ŵ off by more than 0.2 m/s for seconds."""
    v = load_vehicle()
    Y = _braking(v, ax, from_s, bias)
    warm = int(RuntimeConfig().warmup_s / T)
    _, W = _run(v, EstimatorConfig(), Y, 2)
    _, W0 = _run(v, EstimatorConfig(settle_s=0.0), Y, 2)
    settled, from_zero = np.abs(W[warm:]).max(), np.abs(W0[warm:]).max()
    assert settled < 0.1 and from_zero > 0.2, (settled, from_zero)


def test_a_restart_on_a_rough_road_joins_the_running_estimate():
    """Started 20 s into a drive on a class-B road, the heave-velocity estimate is within 0.06 m/s
    RMS of the truth from the end of the warm-up on, as the one that ran from the drive's start is;
    started from zero it errs by over 0.2 m/s."""
    v = load_vehicle()
    errs = {}
    for seed in (5, 6):
        r = simulate_drive(DriveSpec(duration_s=32.0, seed=seed, road_class="B", speed_mps=20.0), v)
        Y = np.column_stack([r.signals[o] for o in ("SuspDeflFL", "BodyAccelZ", "RollRate")])
        truth = r.truth_traces["zdot_front"]
        k0, a, b = 2000, 200, 700                            # restart at 20 s; score 22–27 s
        for name, cfg, start in (("running", EstimatorConfig(), 0), ("settled", EstimatorConfig(), k0),
                                 ("from zero", EstimatorConfig(settle_s=0.0), k0)):
            X, _ = _run(v, cfg, Y[start:], r.mode)
            xs = X[k0 - start + a:k0 - start + b, 2]
            errs.setdefault(name, []).append(float(np.sqrt(np.mean((xs - truth[k0 + a:k0 + b]) ** 2))))
    mean = {k: float(np.mean(e)) for k, e in errs.items()}
    assert mean["running"] < 0.03 and mean["settled"] < 0.06 and mean["from zero"] > 0.2, errs


def test_detection_starts_on_the_estimate_a_running_car_has():
    """The pipeline replayed from 20 s into a drive: at the end of its warm-up (the first tick
    detection sees) its ŵ is that of the pipeline that has run since the drive's start, to 0.05 m/s
    — the observer went over the settling window again, so no jump reaches the detector."""
    v = load_vehicle()
    r = simulate_drive(DriveSpec(duration_s=30.0, seed=11, road_class="B", speed_mps=15.0), v)
    frames = list(drive_frames(r))
    cfg = PipelineConfig()
    full = replay_frames(frames, v, cfg, make_tracker(v, cfg), keep_traces=True).traces
    t_cut = frames[0].timestamp + 20.0
    late = replay_frames([f for f in frames if f.timestamp >= t_cut], v, cfg, make_tracker(v, cfg),
                         keep_traces=True).traces
    t_first = late["t"][0] + cfg.runtime.warmup_s
    for k in np.flatnonzero((late["t"] >= t_first) & (late["t"] < t_first + 0.2)):
        j = int(np.argmin(np.abs(full["t"] - late["t"][k])))
        assert abs(full["t"][j] - late["t"][k]) < 1e-6
        assert np.abs(late["w"][k] - full["w"][j]).max() < 0.05, (late["t"][k] - late["t"][0], late["w"][k], full["w"][j])


def test_the_settling_window_is_checked_against_the_warm_up():
    """``settle_s`` out of [0, 10] s, or longer than ``runtime.warmup_s`` (detection would start
    before the JDP restarts from its settled state), is refused with the reason; the KF has no
    window, so its config is not held to it."""
    with pytest.raises(ConfigError, match="settle_s"):
        EstimatorConfig(settle_s=-1.0)
    with pytest.raises(ConfigError, match="must not exceed runtime.warmup_s"):
        PipelineConfig(runtime=RuntimeConfig(warmup_s=1.0), estimator=EstimatorConfig(settle_s=1.5))
    PipelineConfig(runtime=RuntimeConfig(warmup_s=1.0), estimator=EstimatorConfig(kind="kf", settle_s=1.5))
    PipelineConfig(runtime=RuntimeConfig(warmup_s=1.0), estimator=EstimatorConfig(settle_s=1.0))


def test_a_config_with_the_hold_it_replaced_is_told_what_took_its_place(tmp_path):
    """``estimator.force_after_s`` (the 5 s hold without force states, which the settled start
    replaced) is refused, naming ``settle_s``; the settling window is read from a config file."""
    from onboard.config import load_config
    bad = tmp_path / "old.toml"
    bad.write_text("[estimator]\nforce_after_s = 5.0\n")
    with pytest.raises(ConfigError, match="force_after_s: unknown key .replaced by settle_s"):
        load_config(bad)
    good = tmp_path / "new.toml"
    good.write_text("[estimator]\nsettle_s = 1.5\n")
    assert load_config(good).estimator.settle_s == 1.5
    late = tmp_path / "late.toml"
    late.write_text("[estimator]\nsettle_s = 3.0\n")
    with pytest.raises(ConfigError, match="must not exceed runtime.warmup_s"):
        load_config(late)
