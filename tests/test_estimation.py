"""Half-car model, JDP estimator vs Kalman filter, and the corrected input observer (thesis ch. 3)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.linalg import expm

from onboard.errors import ObservabilityError
from onboard.estimation import EstimatorConfig, InputObserver, make_estimator
from onboard.estimation.base import augment
from onboard.estimation.discretize import foh, zoh
from onboard.estimation.jdp import jdp_gain
from onboard.halfcar import build_halfcar
from onboard.vehicle import Sensors

T = 0.01


def test_halfcar_matches_eq_3_1(vehicle):
    m = build_halfcar(vehicle, 2)
    mb, ix, ks, cs = vehicle.sprung_mass_kg / 2, vehicle.roll_inertia_kgm2 / 2, vehicle.spring_rate_n_per_m, 3000.0
    l1, l2 = vehicle.cg_to_left_m, vehicle.cg_to_right_m
    x = np.array([0.01, -0.02, 0.3, -0.1]); w = np.array([0.5, -0.2])
    xd = m.A @ x + m.Gamma @ w
    x1d = x[2] + l1 * x[3] - w[0]
    x2d = x[2] - l2 * x[3] - w[1]
    assert xd[0] == pytest.approx(x1d) and xd[1] == pytest.approx(x2d)
    assert xd[2] == pytest.approx((-ks * x[0] - cs * x1d - ks * x[1] - cs * x2d) / mb)
    assert xd[3] == pytest.approx((-l1 * ks * x[0] - l1 * cs * x1d + l2 * ks * x[1] + l2 * cs * x2d) / ix)
    # y = [x1, z̈, θ̇] (3.2); z̈ row carries the feed-through D w
    y = m.C @ x + m.D @ w
    assert m.outputs == ("SuspDeflFL", "BodyAccelZ", "RollRate")
    assert y[0] == x[0] and y[2] == x[3] and y[1] == pytest.approx(xd[2])
    # the damping mode in force sets c_s
    assert build_halfcar(vehicle, 4).damping_ns_per_m == 4500.0


def test_unobservable_sensor_sets_are_refused(vehicle):
    for sens in (Sensors(susp_defl=(), body_accel_z=True, roll_rate=False),
                 Sensors(susp_defl=("RL", "RR"), body_accel_z=False, roll_rate=True),
                 Sensors(susp_defl=("RL",), body_accel_z=False, roll_rate=False)):
        with pytest.raises(ObservabilityError, match="unobservable|none of the sensors"):
            build_halfcar(dataclasses.replace(vehicle, sensors=sens))
    # more deflections are used where present; accel + roll rate alone (the Ford case) is observable
    m = build_halfcar(dataclasses.replace(vehicle, sensors=Sensors(susp_defl=("FL", "FR", "RL"))))
    assert m.outputs == ("SuspDeflFL", "SuspDeflFR", "BodyAccelZ", "RollRate")
    build_halfcar(dataclasses.replace(vehicle, sensors=Sensors(susp_defl=())))


def test_jdp_gain_solves_theorem_3_1(vehicle):
    cfg = EstimatorConfig()
    am = augment(build_halfcar(vehicle, 2), cfg)
    F, Q = jdp_gain(am, cfg)
    assert np.all(np.linalg.eigvals(am.A + F @ am.C).real < 0)
    # residual of (3.13) in the form of (3.22): A Q + Q Aᵀ + Γ_e Σ̄ Γ_eᵀ − F V₂ Fᵀ = 0 (errata: F V₂ Fᵀ)
    mu = np.asarray(cfg.mu_eta)
    Sb_w = cfg.sigma_zeta**2 * np.eye(2) + cfg.lam * np.outer(mu, mu) + cfg.lam * cfg.sigma_eta * np.eye(2)
    nb = am.Gamma_b.shape[1]
    G = np.hstack([am.Gamma, am.Gamma_b])
    Sb = np.block([[Sb_w, np.zeros((2, nb))], [np.zeros((nb, 2)), np.eye(nb)]])
    D = np.hstack([am.D, np.zeros((am.D.shape[0], nb))])
    V2 = cfg.sigma_xi**2 * np.eye(am.C.shape[0]) + D @ Sb @ D.T
    S = G @ Sb @ D.T
    # the closed-loop error covariance equation (Lyapunov form of 3.21 with the cross term)
    Acl = am.A + F @ am.C
    res = Acl @ Q + Q @ Acl.T + (G + F @ D) @ Sb @ (G + F @ D).T + F @ (cfg.sigma_xi**2 * np.eye(len(V2))) @ F.T
    assert np.abs(res).max() < 1e-6 * np.abs(Q).max() * np.abs(Acl).max()


def test_foh_is_exact_for_ramp_inputs():
    A = np.array([[0.0, 1.0], [-4.0, -0.4]]); B = np.array([[0.0], [1.0]])
    Phi, G0, G1 = foh(A, B, 0.05)
    # exact solution for u(t) = 1 + 2t over one step from x0 via an augmented system
    M = np.zeros((4, 4)); M[:2, :2] = A; M[:2, 2] = B[:, 0]; M[2, 3] = 1.0
    x0 = np.array([0.1, -0.2])
    z = expm(M * 0.05) @ np.array([*x0, 1.0, 2.0])
    assert np.allclose(Phi @ x0 + G0[:, 0] * 1.0 + G1[:, 0] * (2.0 * 0.05), z[:2], atol=1e-12)


def _halfcar_truth(vehicle, w_fn, duration=6.0, dt=0.001, mode=2):
    """Simulate the thesis's half-car (as §3.3.2 does) with road inputs w_fn(t)."""
    m = build_halfcar(vehicle, mode)
    Phi, G = zoh(m.A, m.Gamma, dt)
    t = np.arange(0, duration, dt)
    w = np.array([w_fn(tt) for tt in t])
    x = np.zeros(4); X = np.empty((len(t), 4)); Y = np.empty((len(t), m.p))
    for k in range(len(t)):
        X[k] = x; Y[k] = m.C @ x + m.D @ w[k]
        x = Phi @ x + G @ w[k]
    s = int(round(T / dt))
    return t[::s], X[::s], Y[::s], w[::s]


def _pothole_inputs(t):   # Fig. 3.4: a left pothole at 2 s, a right one at 4 s
    return np.array([1.0 if 2.0 <= t < 2.1 else 0.0, -1.0 if 4.0 <= t < 4.1 else 0.0])


def _speed_bump_inputs(t):  # Fig. 3.7: both wheels jump together at 2 s
    a = 1.0 if 2.0 <= t < 2.1 else (-1.0 if 2.1 <= t < 2.2 else 0.0)
    return np.array([a, a])


def _run(vehicle, kind, Y, noise=(1e-4, 0.02, 1e-3), bias=(0.0, 0.0, 0.0), seed=0, **cfg_kw):
    rng = np.random.default_rng(seed)
    est = make_estimator(vehicle, EstimatorConfig(kind=kind, **cfg_kw), T)
    obs = InputObserver(vehicle, 60.0, T)
    Xh, Wh = [], []
    for y in Y:
        xh = est.step(y + np.asarray(bias) + rng.normal(0, noise), 2)
        Xh.append(xh.copy()); Wh.append(obs.step(xh, 2).copy())
    return np.array(Xh), np.array(Wh), est


@pytest.mark.parametrize("inputs", [_pothole_inputs, _speed_bump_inputs], ids=["potholes", "speed_bump"])
def test_jdp_beats_kf_on_thesis_scenarios(vehicle, inputs):
    t, X, Y, W = _halfcar_truth(vehicle, inputs)
    Xj, Wj, _ = _run(vehicle, "jdp", Y)
    Xk, Wk, _ = _run(vehicle, "kf", Y)
    ej = np.sqrt(((Xj - X) ** 2).mean(axis=0))
    ek = np.sqrt(((Xk - X) ** 2).mean(axis=0))
    # Figs. 3.5/3.8: the unmeasured states x2 (q2) and x3 (heave velocity)
    assert ej[1] < ek[1] / 3 and ej[2] < ek[2] / 2
    # Figs. 3.4/3.6/3.7/3.9: JDP-fed inputs track the jumps, KF-fed ones do not
    win = (t >= 1.95) & (t <= 2.5)
    assert np.abs(Wj[win, 0]).max() > 0.8
    err_j = np.sqrt(((Wj[win] - W[win]) ** 2).mean())
    err_k = np.sqrt(((Wk[win] - W[win]) ** 2).mean())
    assert err_j < 0.6 * err_k


def test_observer_recovers_road_velocity_pulse_from_true_states(vehicle):
    """Errata: corrected (3.5) is dŵ/dt = γS(w − ŵ); γ≈50–100 recovers a 1 m/s, 0.1 s pulse to 0.9–1.0."""
    t, X, Y, W = _halfcar_truth(vehicle, lambda tt: np.array([1.0 if 1.0 <= tt < 1.1 else 0.0, 0.0]), 3.0)
    for gamma in (50.0, 100.0):
        obs = InputObserver(vehicle, gamma, T)
        Wh = np.array([obs.step(x, 2).copy() for x in X])
        assert 0.88 <= Wh[:, 0].max() <= 1.02
        assert np.abs(Wh[:, 1]).max() < 0.05            # the other wheel stays flat
        # it is the first-order low-pass of w with bandwidth (γ+1)/2
        a = (gamma + 1) / 2
        ref = np.zeros(len(t)); r = 0.0
        for k in range(1, len(t)):
            r = r + (1 - np.exp(-a * T)) * (W[k - 1, 0] - r)
            ref[k] = r
        assert np.abs(Wh[:, 0] - ref).max() < 0.12
    assert InputObserver(vehicle, 60.0, T).bandwidth_rad_s == pytest.approx(30.5)


def test_printed_observer_3_5_is_wrong(vehicle):
    """With γSAx (as printed) instead of γSKAx the observer does not recover the pulse."""
    m = build_halfcar(vehicle, 2)
    assert (m.A).shape == (4, 4) and (np.linalg.pinv(m.Gamma) @ m.A).shape == (2, 4)
    # dimensionally γS (2×2) cannot multiply A x (4,): the printed form is not even computable
    with pytest.raises(ValueError):
        _ = (60.0 * (0.5 * np.eye(2) + np.eye(2) / 120.0)) @ (m.A @ np.ones(4))


def test_biased_accelerometer_does_not_make_estimates_drift(vehicle):
    """Errata ch. 3: a 0.02–0.1 m/s² accelerometer bias must not grow into a heave-velocity error."""
    t, X, Y, W = _halfcar_truth(vehicle, _pothole_inputs, 30.0)
    bias = (0.0, 0.1, 0.005)
    Xb, Wb, est = _run(vehicle, "jdp", Y, bias=bias)
    late = t > 10
    assert np.sqrt(((Xb[late, 2] - X[late, 2]) ** 2).mean()) < 0.03
    assert est.bias["BodyAccelZ"] == pytest.approx(0.1, abs=0.02)
    assert np.sqrt((Wb[late] ** 2).mean()) < 0.05
    # without the bias states the same bias drifts into the heave estimate
    Xn, Wn, _ = _run(vehicle, "jdp", Y, bias=bias, bias_states=False)
    assert np.sqrt(((Xn[late, 2] - X[late, 2]) ** 2).mean()) > 10 * np.sqrt(((Xb[late, 2] - X[late, 2]) ** 2).mean())


def test_estimator_switches_gain_with_damping_mode(vehicle):
    est = make_estimator(vehicle, EstimatorConfig(), T)
    assert not np.allclose(est.gains[0], est.gains[4])
    assert len(est.gains) == vehicle.n_modes


def test_foh_step_is_the_three_product_recursion_with_hand_over():
    """FohStep's one product is x[k+1] = Φx[k] + G0u[k] + G1(u[k+1] − u[k]); a filter that takes
    over (a damping-mode change) continues from the other's state and last input."""
    from onboard.estimation.discretize import FohStep, foh
    rng = np.random.default_rng(3)
    A1, A2 = -np.eye(3) + 0.3 * rng.normal(size=(3, 3)), -2 * np.eye(3) + 0.3 * rng.normal(size=(3, 3))
    B = rng.normal(size=(3, 2))
    mats = [foh(A1, B, 0.01), foh(A2, B, 0.01)]
    steps = [FohStep(*m) for m in mats]
    us = rng.normal(size=(40, 2))
    x_ref, u_prev = np.array([0.5, -0.2, 0.1]), None
    last = None
    for k, u in enumerate(us):
        mode = 0 if k < 20 else 1
        Phi, G0, G1 = mats[mode]
        up = u if u_prev is None else u_prev
        x_ref = Phi @ x_ref + G0 @ up + G1 @ (u - up)
        u_prev = u
        f = steps[mode]
        if f is not last:
            f.reset(np.array([0.5, -0.2, 0.1]) if last is None else last.state, None if last is None else last.u_prev)
            last = f
        f.u_slot[:] = u
        x = f.advance()
        np.testing.assert_allclose(x, x_ref, rtol=1e-12, atol=1e-14)
    assert not np.allclose(x_ref, 0.0)
