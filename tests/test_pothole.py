"""The multi-phase pothole model (thesis (2.1)–(2.10)) and the UKF mode-confidence detector ((2.11)–(2.15))."""
from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from onboard.pothole.geometry import Pothole, geometry
from onboard.pothole.multiphase import (FLAT, FRONT_EDGE, REAR_EDGE, Road, WheelParams, _forces, accelerations,
                                        contact_force, energy, equilibrium, frictionless, simulate)
from onboard.pothole.ukf import DetectorConfig, ModeConfidenceDetector, sensor_samples

R = 0.3


def test_geometry_of_small_and_large_potholes():
    g = geometry(Pothole(0, 0.3, 0.1, 0.05), R)
    assert not g.large and g.l1 + g.l2 == pytest.approx(0.3)
    assert math.sqrt(R * R - g.l1 ** 2) - math.sqrt(R * R - g.l2 ** 2) == pytest.approx(0.05)        # (2.1)
    assert g.phi0 == pytest.approx(math.asin(g.l1 / R)) and g.theta0 == pytest.approx(math.asin(g.l2 / R))  # (2.2)–(2.3)
    sym = geometry(Pothole(0, 0.3, 0.1, 0.0), R)
    assert sym.l1 == pytest.approx(0.15) == pytest.approx(sym.l2)
    big = geometry(Pothole(0, 1.0, 0.05, 0.02), R)                                 # the wheel reaches the bottom
    assert big.large
    assert big.phi0 == pytest.approx(math.acos((R - 0.05) / R)) and big.theta0 == pytest.approx(math.acos((R - 0.07) / R))
    assert big.d == pytest.approx(1.0 - R * math.sin(big.phi0) - R * math.sin(big.theta0))            # (2.4c)
    assert geometry(Pothole(0, 0.3, 0.01, 0.0), R).large                           # shallow: the tyre touches the bottom
    with pytest.raises(ValueError):
        Pothole(0, 0.3, 0.02, -0.05)


def test_small_pothole_mode_sequence_and_response():
    tr = simulate(Pothole(0.0, 0.3, 0.1, 0.03), 10.0)
    assert tr.sequence == [FLAT, FRONT_EDGE, REAR_EDGE, FLAT]                      # Fig. 2.7
    t12, t23, t31 = (s[0] for s in tr.switches)
    assert t12 == pytest.approx(0.1, abs=2e-3)                                     # centre over the front edge at 1 m / 10 m/s
    assert 0 < t23 - t12 < 0.3 / 10.0 and 0 < t31 - t23 < 0.05
    assert tr.az.max() > 5.0 and tr.y[:, 11].min() < tr.y[0, 11] - 0.5            # the hit: a jolt and a slowed wheel
    assert tr.fx.min() < -1000                                                     # the rear edge pushes back


def test_the_run_up_in_closed_form_is_the_integrated_one():
    """The flat run-up from steady rolling is taken in closed form; integrated by RK45 instead, the
    crossing has the same samples, modes and switches: the switch times within the event finder's
    1e-7 s, the positions within 1e-5 m, the speeds within 1e-3 m/s (RK45 places the first switch ~1e-8 s off, which the
    impact that follows spreads), the contact forces within 0.1 N."""
    for pot, v, xs in ((Pothole(0.0, 0.3, 0.05, 0.0), 5.0, -1.0), (Pothole(0.0, 0.8, 0.1, 0.0), 25.0, -0.5),
                       (Pothole(0.0, 1.5, 0.12, 0.02), 12.0, -1.0), (Pothole(0.0, 0.4, 0.0, 0.03), 8.0, -0.5)):
        a = simulate(pot, v, x_start=xs)
        b = simulate(pot, v, x_start=xs, closed_run_up=False)
        assert np.array_equal(a.t, b.t) and np.array_equal(a.mode, b.mode)
        assert [s[1:] for s in a.switches] == [s[1:] for s in b.switches] and len(a.switches) >= 2
        assert np.allclose([s[0] for s in a.switches], [s[0] for s in b.switches], rtol=0, atol=1e-7)
        assert np.abs(a.y[:, :6] - b.y[:, :6]).max() < 1e-5 and np.abs(a.y[:, 6:11] - b.y[:, 6:11]).max() < 1e-3
        assert np.abs(a.fz - b.fz).max() < 0.1 and np.abs(a.az - b.az).max() < 1e-3
    flat = simulate(Pothole(0.0, 0.3, 0.05, 0.0), 10.0, x_start=-1.0, t_end=0.05)      # never reaches the edge
    assert flat.switches == [] and np.allclose(flat.y[:, 3], flat.y[0, 3] + 10.0 * flat.t)
    assert np.allclose(flat.y[:, [1, 2, 4]], flat.y[0, [1, 2, 4]]) and np.abs(flat.az).max() < 1e-9


def test_large_pothole_reaches_the_bottom_and_either_edge_may_be_higher():
    assert simulate(Pothole(0.0, 1.0, 0.06, 0.0), 10.0).sequence == [1, 2, 1, 3, 1]
    assert simulate(Pothole(0.0, 1.0, 0.06, -0.03), 10.0).sequence == [1, 2, 1, 3, 1]   # rear edge lower
    assert simulate(Pothole(0.0, 0.3, 0.1, -0.02), 8.0).sequence == [1, 2, 3, 1]


def test_energy_is_conserved_without_damping_friction_or_drag():
    p = frictionless(WheelParams())
    for pot in (Pothole(0.0, 0.3, 0.1, 0.03), Pothole(0.0, 1.0, 0.06, 0.0)):
        E = energy(simulate(pot, 10.0, p))
        assert (E.max() - E.min()) / E.mean() < 1e-6


def test_a_vanishing_pothole_leaves_the_flat_road_response_unchanged():
    flat = simulate(None, 13.4, x_start=-1.0, t_end=0.25)
    prev = None
    for depth in (1e-3, 1e-4, 1e-5):
        tr = simulate(Pothole(0.0, 0.3, depth, 0.0), 13.4, t_end=0.25)
        n = min(len(tr.t), len(flat.t))
        diff = float(np.abs(tr.az[:n] - flat.az[:n]).max())
        if prev is not None:
            assert diff < 0.2 * prev                                                # → 0 with the depth
        prev = diff
    assert prev < 0.01


def test_vectorised_and_scalar_dynamics_agree():
    p = WheelParams()
    road = Road(Pothole(0.0, 0.3, 0.1, 0.03))
    y0, tau = equilibrium(p, 10.0)
    rng = np.random.default_rng(0)
    for _ in range(20):
        y = y0 + rng.normal(0, 1, 12) * np.array([0.01, 0.01, 0.01, 0.2, 0.01, 0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 1.0])
        acc, Fx, Fz, _ = _forces(y, p, road, tau)
        c = road.contacts(y[3:5], p.radius)
        if c:
            n, a, _ = c[0]
            fx, fz, f = contact_force(n[None], np.array([a]), y[None, 9:11], y[None, 11], p)
            A = accelerations(y[None], fx, fz, f, np.array([a]), p, tau)[0]
            assert np.allclose(A, acc, rtol=1e-9, atol=1e-9) and fx[0] == pytest.approx(Fx)


def test_float_contact_is_the_array_contacts():
    """Road.contact (the integrator's plain-float path) finds what Road.contacts finds, at every ring
    centre across a pothole with a raised rear edge and a sunk one: flats, walls, both corners, none."""
    R = 0.31
    for pothole in (Pothole(0.0, 0.3, 0.1, 0.03), Pothole(0.0, 0.5, 0.05, -0.02), None):
        road = Road(pothole)
        seen = set()
        for X in np.linspace(-0.6, 1.2, 181):
            for Z in np.linspace(R - 0.16, R + 0.05, 43):
                arr = road.contacts(np.array([X, Z]), R)
                got = road.contact(float(X), float(Z), R)
                assert (got is None) == (not arr)
                if arr:
                    n, a, kind = arr[0]
                    seen.add(kind)
                    assert got == pytest.approx((n[0], n[1], a), rel=1e-12, abs=1e-15)
        assert FLAT in seen and (pothole is None or FRONT_EDGE in seen)


def test_ukf_mode_confidence_detects_a_small_pothole_at_1khz_with_noise():
    """Fig. 2.14: at 1 kHz the interval modes run 1 → 2 → 3 → 1 at the crossing (most noise draws); a flat
    road gives no detection; at 100 Hz the crossing falls inside one or two intervals and is missed (§2.5)."""
    p = WheelParams()
    tr = simulate(Pothole(0.0, 0.3, 0.1, 0.03), 10.0, p, x_start=-0.5, t_end=0.2)
    flat = simulate(None, 10.0, p, x_start=-0.5, t_end=0.2)
    t2, t31 = tr.switches[0][0], tr.switches[-1][0]
    hits = {1000.0: 0, 100.0: 0}
    for seed in range(5):
        rng = np.random.default_rng(seed)
        for rate in hits:
            cfg = DetectorConfig(rate_hz=rate)
            t, Y = sensor_samples(tr, rate, rng, cfg)
            res = ModeConfidenceDetector(p, 10.0, cfg).run(t, Y)
            ok = [d for d in res.detections if t2 - 0.005 <= d[0] <= t2 + 0.03 and d[1] <= t31 + 0.03]
            hits[rate] += bool(ok)
            if rate == 1000.0 and ok:
                i = next(k for k, (tt, m, _) in enumerate(res.modes) if tt >= ok[0][0] - 1e-9)
                seg = [m for _, m, _ in res.modes[i - 3:]]
                assert seg[:3] == [1, 1, 1] and 3 in seg                     # from steady rolling, through mode 3
            tf, Yf = sensor_samples(flat, rate, rng, cfg)
            assert ModeConfidenceDetector(p, 10.0, cfg).run(tf, Yf).detections == []
    assert hits[1000.0] >= 3 and hits[100.0] < hits[1000.0]


def test_pothole_cli(tmp_path):
    out = tmp_path / "p.csv"
    r = subprocess.run([sys.executable, "-m", "onboard.cli", "pothole", "simulate", "--diameter", "0.3", "--edge-drop",
                        "0.1", "--edge-diff", "0.03", "--speed", "10", "--out", str(out), "--plot", str(tmp_path / "p.png")],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["modes"] == [1, 2, 3, 1] and not res["pothole"]["large"] and (tmp_path / "p.png").stat().st_size > 5000
    d = subprocess.run([sys.executable, "-m", "onboard.cli", "pothole", "detect", str(out)], capture_output=True, text=True)
    assert d.returncode == 0, d.stderr
    det = json.loads(d.stdout)
    assert det["rate_hz"] == pytest.approx(1000.0) and len(det["detections"]) == 1
    (tmp_path / "bad.csv").write_text("t,vx\n0,1\n")
    b = subprocess.run([sys.executable, "-m", "onboard.cli", "pothole", "detect", str(tmp_path / "bad.csv")],
                       capture_output=True, text=True)
    assert b.returncode == 2 and "columns" in b.stderr


def test_the_simulator_renders_potholes_with_the_multiphase_model(vehicle):
    """``sim drive --pothole-model multiphase``: the crossing is the multi-phase ring's path, the rest of the
    road unchanged, and the onboard pipeline still finds the pothole."""
    from onboard.config import PipelineConfig
    from onboard.replay_run import make_tracker, replay_frames
    from replay.logs import drive_frames
    from replay.sim.drive import DriveSpec, simulate_drive
    from replay.sim.road import Feature
    out = {}
    for model in ("envelope", "multiphase"):
        spec = DriveSpec(duration_s=10, speed_mps=10.0, road_class="A", seed=2, gps_outages=0, pothole_model=model,
                         features=[Feature("large_pothole_left", 50.0, 0.8, "left", -0.07)])
        out[model] = simulate_drive(spec, vehicle)
    a, b = (out[m].signals["SuspDeflFL"] for m in ("envelope", "multiphase"))
    far = out["envelope"].truth_traces["t"] < out["envelope"].truth_features[0]["time"] - 1.0
    assert np.allclose(a[far], b[far], atol=1e-9)                         # identical away from the pothole
    assert np.abs(a - b).max() > 1e-3                                       # different over it
    cfg = PipelineConfig()
    res = replay_frames(drive_frames(out["multiphase"]), vehicle, cfg, make_tracker(vehicle, cfg))
    assert any("pothole" in r.label for r in res.reports)
    with pytest.raises(ValueError, match="pothole_model"):
        simulate_drive(DriveSpec(duration_s=2, pothole_model="ftire"), vehicle)


def test_reset_table_for_the_mode_service(vehicle):
    """The chapter 5 reset from the multi-phase model: tabulated, interpolated, and used by the service."""
    from onboard.pothole.reset import ResetTable, multiphase_reset
    w = WheelParams.from_vehicle(vehicle)
    tab = ResetTable.build(w, lengths=(0.3, 0.6), depths=(0.05, 0.1), speeds=(8.0, 14.0))
    assert np.allclose(tab(0.3, 0.1, 8.0), multiphase_reset(0.3, 0.0, 8.0, 0.1, w))
    mid = tab(0.45, 0.075, 11.0)
    assert np.allclose(mid, tab.values.mean(axis=(0, 1, 2)))                # trilinear at the centre
    assert np.allclose(tab(5.0, 1.0, 90.0), tab.values[-1, -1, -1])        # clipped to the grid
    back = ResetTable.from_json(json.loads(json.dumps(tab.to_json())))
    assert np.allclose(back(0.4, 0.06, 9.0), tab(0.4, 0.06, 9.0), atol=1e-6)
    from gateway.modes.quartercar import QuarterCar, pothole_reset
    free = pothole_reset(QuarterCar.from_vehicle(vehicle), 0.3, 0.0, 8.0, 0.1)
    assert abs(tab(0.3, 0.1, 8.0)[1]) < abs(free[1])                        # no free fall past the front edge
