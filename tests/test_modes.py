"""Damping-mode cost evaluation (thesis chapter 5, corrected): exact vs RK4 vs Monte Carlo,
the §5.5 scenario, the physical pothole reset, hit probabilities, scenario files and the CLI."""
from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

from gateway.modes.cost import CostProblem, Pothole, cost_exact, cost_monte_carlo, cost_rk4, select_mode
from gateway.modes.quartercar import QuarterCar, pothole_geometry, pothole_reset, thesis_reset_5_10
from gateway.modes.scenario import THESIS_QC, load_scenario, thesis_5_5
from onboard.errors import ConfigError


def _rough(T=30.0, dt=0.01, seed=0):
    t = np.arange(int(round(T / dt)) + 1) * dt
    rng = np.random.default_rng(seed)
    return np.convolve(rng.normal(0, 0.05, len(t)), np.ones(5) / 5, "same")


@pytest.mark.parametrize("pothole", [False, True])
def test_exact_and_rk4_agree_on_the_thesis_scenario(pothole):
    prob = thesis_5_5(pothole)
    for m in range(5):
        ex, rk = cost_exact(prob, m), cost_rk4(prob, m)
        assert abs(ex - rk) / ex < 1e-6


def test_rk4_converges_to_the_exact_cost_at_fourth_order():
    J = tuple(pothole_reset(THESIS_QC, 0.3, 0.05, 15.0))
    prob = CostProblem(THESIS_QC, 1e6, 1e3, 30.0, 0.01, _rough(), 0.0075,
                       potholes=(Pothole(7.305, J, 0.6), Pothole(19.1, J, 0.8)))
    ex = cost_exact(prob, 1)
    e1 = abs(cost_rk4(prob, 1, h=0.01) - ex)
    e2 = abs(cost_rk4(prob, 1, h=0.0025) - ex)
    assert e2 / ex < 1e-6
    assert e1 / e2 > 50                 # at least fourth order (4⁴ = 256 asymptotically)


def test_monte_carlo_mean_is_within_its_99_percent_interval():
    prob = dataclasses.replace(thesis_5_5(True), horizon_s=4.0, rdot=thesis_5_5(True).rdot[:401],
                               sigma0=np.diag([1e-6, 1e-4, 1e-6, 1e-4]), mu0=np.array([0.001, 0.0, -0.002, 0.01]),
                               potholes=(Pothole(2.0, tuple(pothole_reset(THESIS_QC, 0.3, 0.05, 15.0)), 0.7),))
    for m in (0, 4):
        ex = cost_exact(prob, m)
        mc, se = cost_monte_carlo(prob, m, n_paths=3000, h=0.001, seed=m)
        assert abs(mc - ex) <= 2.576 * se + 1e-3 * ex


def test_thesis_5_5_selects_mode_5_without_the_pothole():
    costs, best = select_mode(thesis_5_5(False))
    assert best == 4 and costs == sorted(costs, reverse=True)
    # with the pothole the linear model still prefers mode 5 (errata: J_i − J_5 > 0 for every i)
    costs_p, best_p = select_mode(thesis_5_5(True))
    assert best_p == 4 and all(c > costs_p[4] for c in costs_p[:4])


def test_hit_probability_is_the_mixture_of_5_32():
    base = thesis_5_5(False)
    J = tuple(pothole_reset(THESIS_QC, 0.3, 0.05, 15.0))
    hit = dataclasses.replace(base, potholes=(Pothole(2.0, J, 1.0),))
    for p in (0.0, 0.3, 0.85):
        mix = dataclasses.replace(base, potholes=(Pothole(2.0, J, p),))
        for m in (0, 3):
            assert cost_exact(mix, m) == pytest.approx((1 - p) * cost_exact(base, m) + p * cost_exact(hit, m), rel=1e-9)
            assert cost_rk4(mix, m) == pytest.approx(cost_exact(mix, m), rel=1e-6)


def test_two_independent_potholes():
    base = thesis_5_5(False)
    J = tuple(pothole_reset(THESIS_QC, 0.3, 0.05, 15.0))
    prob = dataclasses.replace(base, potholes=(Pothole(2.0, J, 0.5), Pothole(2.4, J, 0.5)))
    # average of the four hit combinations
    combos = []
    for a in (0, 1):
        for b in (0, 1):
            pots = tuple(p for p, on in ((Pothole(2.0, J, 1.0), a), (Pothole(2.4, J, 1.0), b)) if on)
            combos.append(cost_exact(dataclasses.replace(base, potholes=pots), 2))
    assert cost_exact(prob, 2) == pytest.approx(np.mean(combos), rel=1e-9)


def test_pothole_geometry_5_7_5_8_and_the_physical_reset():
    l1, l2, r = pothole_geometry(0.3, 0.0, 0.3)
    assert l1 == pytest.approx(0.15) and l2 == pytest.approx(0.15) and r == pytest.approx(0.3 - np.sqrt(0.09 - 0.0225))
    l1, l2, r = pothole_geometry(0.3, 0.05, 0.3)
    R = 0.3
    assert l1 + l2 == pytest.approx(0.3) and np.sqrt(R * R - l1 * l1) - np.sqrt(R * R - l2 * l2) == pytest.approx(0.05)
    # (5.10) gives ≈ 10 m/s for this pothole at 15 m/s (errata): not a physical hub velocity change
    assert thesis_reset_5_10(THESIS_QC, 0.3, 0.05, 15.0) == pytest.approx(10.25, abs=0.05)
    J = pothole_reset(THESIS_QC, 0.3, 0.05, 15.0)
    a = 9.81 * (1 + 290 / 60)
    assert -J[1] <= np.sqrt(2 * a * r) + 1e-12                  # no faster than a free fall from r
    assert -J[1] == pytest.approx(a * 0.3 / 15.0, rel=1e-9)     # at 15 m/s the 20 ms crossing limits the fall
    assert J[0] == pytest.approx(-(J[2] + 0.05)) and J[3] == 0.0
    slow = pothole_reset(THESIS_QC, 0.3, 0.05, 2.0)             # slowly, the wheel falls the whole r
    assert slow[2] == pytest.approx(r) and -slow[1] == pytest.approx(np.sqrt(2 * a * r))
    assert np.allclose(pothole_reset(THESIS_QC, 1e-6, 0.0, 15.0), 0.0, atol=1e-5)


def test_quarter_car_from_the_vehicle_file(vehicle):
    qc = QuarterCar.from_vehicle(vehicle)
    assert qc.sprung_kg == vehicle.sprung_mass_kg / 4 and qc.damping == vehicle.damping_modes_ns_per_m
    assert np.all(np.linalg.eigvals(qc.A(0)).real < 0)


def test_scenario_file_and_cli(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text('horizon_s = 10.0\ndt = 0.01\nq1 = 1e6\nq2 = 1e3\n'
                 '[quarter_car]\nsprung_kg = 290.0\nunsprung_kg = 60.0\nk_s = 16800.0\nk_us = 19000.0\n'
                 'radius_m = 0.3\ndamping_ns_per_m = [200.0, 400.0, 800.0, 900.0, 1000.0]\n'
                 '[road]\nspeed_mps = 15.0\nv0_mps = 20.0\nnoise_b0 = 0.01\n'
                 'segments = [{t0 = 0.25, t1 = 0.75, kind = "cos", amp = -0.2}, '
                 '{t0 = 6.25, t1 = 6.75, kind = "sin", amp = 0.05}]\n'
                 '[[pothole]]\nt = 2.0\nlength_m = 0.3\nedge_diff_m = 0.05\n')
    prob = load_scenario(f)
    ref = thesis_5_5(True)
    assert [cost_exact(prob, m) for m in range(5)] == pytest.approx([cost_exact(ref, m) for m in range(5)], rel=1e-12)
    cp = subprocess.run([sys.executable, "-m", "onboard.cli", "modes", "evaluate", str(f)], capture_output=True,
                        text=True, timeout=60)
    out = json.loads(cp.stdout)
    assert out["best_mode"] == 4 and len(out["costs"]) == 5
    cp = subprocess.run([sys.executable, "-m", "onboard.cli", "modes", "evaluate", "--scenario", "thesis-5.5"],
                        capture_output=True, text=True, timeout=60)
    assert json.loads(cp.stdout)["best_mode_number"] == 5
    f.write_text(f.read_text().replace("q2 = 1e3", "q2 = 1e3\nq3 = 1.0"))
    with pytest.raises(ConfigError, match="q3: unknown key"):
        load_scenario(f)
    cp = subprocess.run([sys.executable, "-m", "onboard.cli", "modes", "evaluate", "--scenario", "nope"],
                        capture_output=True, text=True)
    assert cp.returncode == 2 and "--scenario must be one of" in cp.stderr
