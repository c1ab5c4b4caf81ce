"""Town driving in the simulator (replay/sim/urban.py) and the plant's load transfer
(replay/sim/plant.py): the body pitches and rolls by what statics says, the car halts on its stop
lines and turns through right angles, and the onboard pipeline takes none of it for an anomaly."""
from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.config import PipelineConfig
from onboard.replay_run import make_tracker, replay_frames
from onboard.vehicle import load_vehicle
from replay.logs import drive_frames
from replay.sim.drive import DriveSpec, road_inputs, route, route_curvature, simulate_drive, stops
from replay.sim.plant import FullCarPlant, PlantStepper
from replay.sim.urban import UrbanSpec


def _steady(plant: FullCarPlant, accel_xy: tuple[float, float], seconds: float = 6.0):
    n = int(seconds / plant.dt)
    r = np.zeros((n, 4))
    return plant.simulate(r, r, plant.vehicle.default_mode, np.tile(accel_xy, (n, 1)))


def test_steady_cornering_rolls_the_body_by_the_moment_its_springs_hold():
    """A steady 3 m/s² to the left: the springs hold the roll moment m_s·h·a_y, so each corner
    extends (left) or compresses (right) by q = m_s·h·a_y / (k_s·Σ|y_i|) (for L1 = L2, each corner's
    arm the same), heave unchanged, and the tilted accelerometer reads −a_y·θ."""
    v = load_vehicle()
    plant = FullCarPlant(v, 0.001)
    a_y = 3.0
    out = _steady(plant, (0.0, a_y))
    q = v.sprung_mass_kg * plant.cg_height_m * a_y / (v.spring_rate_n_per_m * 2 * (v.cg_to_left_m + v.cg_to_right_m))
    end = out.defl[-1]
    assert end[0] == pytest.approx(q, rel=0.02) and end[2] == pytest.approx(q, rel=0.02)     # left extends
    assert end[1] == pytest.approx(-q, rel=0.02) and end[3] == pytest.approx(-q, rel=0.02)   # right compresses
    # the body's roll angle: the deflections' difference plus the tyres' (in series with the springs)
    kt = v.tire_stiffness_n_per_m
    theta = (2 * q + 2 * q * v.spring_rate_n_per_m / kt) / (v.cg_to_left_m + v.cg_to_right_m)
    assert out.accel_z[-1] == pytest.approx(-a_y * theta, rel=0.03)
    assert abs(out.roll_rate[-1]) < 1e-4                            # settled


def test_braking_dives_the_nose_and_pulling_away_squats_it():
    """Braking at 3 m/s²: the pitch moment m_s·h·a_x compresses the front and extends the rear by
    m_s·h·|a_x| / (2·k_s·wheelbase) each; pulling away does the opposite."""
    v = load_vehicle()
    plant = FullCarPlant(v, 0.001)
    q = v.sprung_mass_kg * plant.cg_height_m * 3.0 / (2 * v.spring_rate_n_per_m * v.wheelbase_m)
    brake = _steady(plant, (-3.0, 0.0)).defl[-1]
    assert brake[:2] == pytest.approx([-q, -q], rel=0.02) and brake[2:] == pytest.approx([q, q], rel=0.02)
    away = _steady(plant, (2.0, 0.0)).defl[-1]
    assert away[:2] == pytest.approx([q * 2 / 3] * 2, rel=0.02)


def test_no_acceleration_is_the_steady_drive_and_the_stepper_matches_the_batch_plant():
    v = load_vehicle()
    plant = FullCarPlant(v, 0.001)
    rng = np.random.default_rng(3)
    n = 2000
    r = np.cumsum(rng.normal(0, 1e-4, (n, 4)), axis=0)
    rdot = np.gradient(r, 0.001, axis=0)
    plain = plant.simulate(r, rdot, 2)
    zero = plant.simulate(r, rdot, 2, np.zeros((n, 2)))
    assert np.allclose(plain.defl, zero.defl, atol=1e-12) and np.allclose(plain.accel_z, zero.accel_z, atol=1e-9)
    axy = np.column_stack([np.linspace(-3, 2, n), 2.5 * np.sin(np.linspace(0, 6, n))])
    batch = plant.simulate(r, rdot, 2, axy)
    assert np.abs(batch.defl - plain.defl).max() > 0.005            # the manoeuvre moves the body
    st = PlantStepper(plant, r[0])
    for k in range(0, n - 10, 10):      # the block's end state is the batch's next step's
        out = st.advance(r[k:k + 10], rdot[k:k + 10], 2, axy[k:k + 10])
        assert out["defl"] == pytest.approx(batch.defl[k + 10], abs=1e-9)
    with pytest.raises(ValueError, match="accel_xy"):
        plant.simulate(r, rdot, 2, np.zeros((n, 3)))


def test_a_town_drive_halts_on_its_stop_lines_and_turns_through_right_angles():
    spec = DriveSpec(duration_s=150.0, seed=11, speed_range_mps=(8.0, 16.0), urban=UrbanSpec())
    v = load_vehicle()
    ri = road_inputs(spec, v, np.random.default_rng(spec.seed))
    plan = [st for st in stops(spec) if st.s_m < ri.s[-1] - 5.0]
    assert len(plan) >= 2 and any(st.turn for st in plan)
    dt = spec.sim_dt
    for st in plan:                      # stands still on the line for its dwell
        still = (ri.v == 0.0) & (np.abs(ri.s - st.s_m) < 0.5)
        assert still.sum() * dt == pytest.approx(st.dwell_s, abs=0.05)
    ax, ay = ri.accel_xy.T
    top_brake = max(st.brake_mps2 for st in plan)
    moving = ri.v > 0.05                 # the halt itself ends the braking at once
    assert ax[moving].min() > -(top_brake + 0.3) and ax.max() < 2.5 + 1e-6
    both = moving[1:] & moving[:-1] & (ri.v[1:] > 0.5)
    jerk = np.diff(ax)[both] / dt
    assert np.abs(jerk).max() < spec.urban.jerk_mps3 + 0.5     # brakes build up, no steps
    # through a turn the route's heading swings by 90° the turn's way, beyond the open road's gentle
    # bend there (the same road without the town: the same stream), at about 3 m/s² or less
    def swing(sp: DriveSpec, s0: float, s1: float) -> float:
        e, nn = route(sp, np.array([s0, s0 + 0.5, s1 - 0.5, s1]))
        h = math.atan2(e[3] - e[2], nn[3] - nn[2]) - math.atan2(e[1] - e[0], nn[1] - nn[0])
        return (h + math.pi) % (2 * math.pi) - math.pi
    open_road = DriveSpec(duration_s=spec.duration_s, seed=spec.seed, speed_range_mps=spec.speed_range_mps)
    for st in (st for st in plan if st.turn):
        s0, s1 = st.turn_from_m - 1.0, st.turn_from_m + st.turn_length_m(spec.urban.ramp_m) + 1.0
        turned = swing(spec, s0, s1) - swing(open_road, s0, s1)
        assert turned == pytest.approx(-st.turn * math.pi / 2, abs=0.01)     # heading clockwise: left is −
        inside = (ri.s > s0) & (ri.s < s1)
        v = ri.v[inside]
        ay_turn = ay[inside] + v * v * route_curvature(open_road, ri.s[inside])     # the turn's own share
        assert np.abs(ay_turn).max() == pytest.approx(spec.urban.turn_lateral_mps2, abs=0.1)
        assert np.sign(ay_turn[np.argmax(np.abs(ay_turn))]) == st.turn    # lateral acceleration towards the turn


def test_town_plans_are_the_roads_and_bad_plans_are_refused():
    a = DriveSpec(seed=1, road_seed=40, urban=UrbanSpec())
    b = DriveSpec(seed=2, road_seed=40, urban=UrbanSpec())
    assert stops(a) == stops(b) and stops(a) != stops(DriveSpec(seed=1, urban=UrbanSpec()))
    assert stops(DriveSpec(seed=1)) == []
    with pytest.raises(ValueError, match="brake_mps2"):
        UrbanSpec(brake_mps2=(3.0, 1.0))
    with pytest.raises(ValueError, match="turn_share"):
        UrbanSpec(turn_share=1.5)
    with pytest.raises(ValueError, match="constant speed"):
        simulate_drive(DriveSpec(duration_s=5.0, speed_mps=10.0, urban=UrbanSpec()), load_vehicle())


@pytest.mark.parametrize("mode", [0, 2])
def test_stops_and_turns_on_a_road_without_anomalies_raise_no_reports(mode):
    """Braking, waiting, pulling away and turning at junctions pitch and roll the body by several
    centimetres of deflection within a second or two; on a smooth road with no anomalies the
    pipeline (JDP, learned decision) reports none of it, in the softest mode as in the default."""
    v = load_vehicle()
    spec = DriveSpec(duration_s=120.0, seed=21, road_class="A", features=[], damping_mode=mode,
                     speed_range_mps=(8.0, 16.0), urban=UrbanSpec(stop_spacing_m=(150.0, 250.0), turn_share=0.6),
                     gps_outages=0)
    r = simulate_drive(spec, v)
    driven = float(np.sum(r.truth_traces["speed"]) * spec.sample_period_s)
    plan = [st for st in stops(spec) if st.s_m < driven]
    assert len(plan) >= 3 and any(st.turn for st in plan)
    d = r.signals["SuspDeflFL"]
    assert d.max() - d.min() > 0.03                                 # the manoeuvres do move the body
    assert (r.signals["VehicleSpeed"] < 0.1).sum() > 100            # and the car does stop
    cfg = PipelineConfig()
    res = replay_frames(drive_frames(r), v, cfg, make_tracker(v, cfg))
    assert [x.label for x in res.reports] == []


# ---- the load transfer as the estimator's known input (onboard/estimation/load_transfer.py)

def test_load_transfer_input_from_the_speed_and_the_rear_wheel_speeds():
    """Braking at 3 m/s² gives F = m_s·h·a_x / wheelbase on the front half-body; a left turn (the
    right rear wheel faster) gives M = ½·m_s·h·v·ψ̇ > 0 with ψ̇ = R·(ω_RR − ω_RL)/(L1 + L2); without
    wheel speeds the roll share is 0."""
    from onboard.estimation.load_transfer import LoadTransfer
    v = load_vehicle()
    T = 0.01
    lt = LoadTransfer(v, T)
    R, track = v.effective_radius_m, v.cg_to_left_m + v.cg_to_right_m
    yaw = 0.5                                                     # rad/s, turning left
    for k in range(300):
        speed = 15.0 - 3.0 * k * T
        u = lt.step(speed, (speed - yaw * track / 2) / R, (speed + yaw * track / 2) / R)
    mh = v.sprung_mass_kg * v.cg_height
    assert u[0] == pytest.approx(mh * -3.0 / v.wheelbase_m, rel=0.01)
    assert u[1] == pytest.approx(0.5 * mh * speed * yaw, rel=0.05)   # the filtered speed lags 0.1 s
    assert lt.step(speed - 0.03)[1] == 0.0                        # no wheel speeds: the pitch share alone
    lt.reset()
    assert lt.step(10.0)[0] == 0.0                                # after a reset a_x starts at 0
    with pytest.raises(ValueError):
        LoadTransfer(v, 0.0)


@pytest.mark.parametrize("kind", ["jdp", "kf"])
def test_a_braking_dive_runs_the_road_estimate_away_unless_the_load_transfer_is_known(kind):
    """The body dives under 3 s of 3 m/s² braking on a flat road (w = 0). The half-car (3.1) has no
    input for it: the JDP, whose road model (3.7) makes a ramp in w cheap, explains the steady
    deflection offset as a body accelerating against its accelerometer's bias state, and ŵ runs
    away; the KF (process noise on the states) errs by about 0.1 m/s. Given u = [F, M], ŵ stays
    near 0 for both."""
    import dataclasses
    from onboard.estimation import InputObserver, make_estimator
    from onboard.estimation.base import EstimatorConfig
    v = load_vehicle()
    dt, T = 0.001, 0.01
    plant = FullCarPlant(v, dt)
    n = int(8.0 / dt)
    ax = np.where((np.arange(n) * dt > 1.0) & (np.arange(n) * dt < 4.0), -3.0, 0.0)
    ax = np.convolve(ax, np.ones(300) / 300, mode="same")        # 0.3 s to build up and to release
    axy = np.column_stack([ax, np.zeros(n)])
    zero = np.zeros((n, 4))
    out = plant.simulate(zero, zero, 2, axy)
    idx = np.arange(9, n, 10)
    y = np.column_stack([out.defl[idx, 0], out.accel_z[idx], out.roll_rate[idx]])   # the FL, RL car's outputs
    u_true = np.column_stack([v.sprung_mass_kg * v.cg_height * ax[idx] / v.wheelbase_m, np.zeros(len(idx))])
    peaks = {}
    for known in (False, True):
        cfg = dataclasses.replace(EstimatorConfig(kind=kind), load_transfer=known, force_walk=0.0)
        est = make_estimator(v, cfg, T)
        obs = InputObserver(v, 60.0, T, known_inputs=known)
        w = []
        for k in range(len(idx)):
            x = est.step(y[k], 2, u_true[k])
            rerun = est.take_rerun()
            if rerun:           # the settling window's end: the observer goes over it again, as the pipeline's
                obs.reset()
                w = w[:len(w) - len(rerun) + 1] + [obs.step(xr, mr, ur) for xr, mr, ur, _ in rerun[:-1]]
            w.append(obs.step(x, 2, u_true[k]))
        peaks[known] = float(np.abs(np.array(w)).max())
    assert np.abs(out.defl[:, 0]).max() > 0.008                   # the dive is there
    assert peaks[True] < 0.15, peaks
    assert peaks[False] > (1.0 if kind == "jdp" else 2 * peaks[True]), peaks


@pytest.mark.parametrize("estimator", [{}, {"load_transfer": True, "force_walk": 0.0}],
                         ids=["defaults (force states)", "load transfer input alone"])
def test_a_town_drive_is_detected_by_the_default_estimator_and_by_the_load_transfer_input(estimator):
    """In town (stops, braking, turns) the default pipeline, whose estimator holds the steady forces
    on the front corners, finds most anomalies, and so does the thesis's estimator given the load
    transfer as a known input; without either the same drive's anomalies are nearly all lost."""
    import dataclasses
    from replay.sim.scoring import score
    v = load_vehicle()
    spec = DriveSpec(duration_s=120.0, seed=103, road_class="A", speed_range_mps=(5.0, 25.0), urban=UrbanSpec())
    r = simulate_drive(spec, v)
    base = PipelineConfig()
    frames = drive_frames(r)

    def run(**over):
        cfg = dataclasses.replace(base, estimator=dataclasses.replace(base.estimator, **over))
        res = replay_frames(frames, v, cfg, make_tracker(v, cfg))
        return score(r.truth_features, [x.to_dict() for x in res.reports])
    sc = run(**estimator)
    assert sc["n_true"] >= 10 and sc["tp"] >= 0.75 * sc["n_true"] and sc["fp"] <= 1, sc
    if estimator:
        assert "WheelSpeedRR" in make_tracker(v, dataclasses.replace(
            base, estimator=dataclasses.replace(base.estimator, **estimator))).conversions
    else:
        bare = run(force_walk=0.0)
        assert bare["tp"] <= 0.3 * sc["tp"], bare


def _manoeuvre_outputs(v, ax_level: float, ay_level: float, seconds: float = 16.0, start_s: float = 7.0):
    """The FL/RL car's outputs (SuspDeflFL, BodyAccelZ, RollRate) at 100 Hz on a flat road while it
    brakes (or turns) from ``start_s`` on (after the estimator's settling window, ``settle_s``), built
    up over 0.3 s."""
    dt = 0.001
    plant = FullCarPlant(v, dt)
    n = int(seconds / dt)
    on = (np.arange(n) * dt > start_s).astype(float)
    ramp = np.convolve(on, np.ones(300) / 300, mode="same")
    out = plant.simulate(np.zeros((n, 4)), np.zeros((n, 4)), 2, np.column_stack([ax_level * ramp, ay_level * ramp]))
    idx = np.arange(9, n, 10)
    return np.column_stack([out.defl[idx, 0], out.accel_z[idx], out.roll_rate[idx]])


@pytest.mark.parametrize("kind", ["jdp", "kf"])
@pytest.mark.parametrize("ax, ay", [(-1.2, 0.0), (0.0, 2.0)])
def test_force_states_hold_the_road_estimate_through_steady_braking_and_cornering(kind, ax, ay):
    """With ``estimator.force_walk`` the estimator also holds a slowly varying vertical force at each
    front corner it measures: a steady braking or cornering load is that force, not a road rising
    for ever, and ŵ stays within 0.15 m/s where without it the JDP's runs off by metres per second."""
    import dataclasses
    from onboard.estimation import InputObserver, make_estimator
    from onboard.estimation.base import EstimatorConfig
    v = load_vehicle()
    y = _manoeuvre_outputs(v, ax, ay)
    peaks = {}
    for fw in (0.0, 2.0):
        cfg = dataclasses.replace(EstimatorConfig(kind=kind), force_walk=fw)
        est = make_estimator(v, cfg, 0.01)
        obs = InputObserver(v, 60.0, 0.01, known_inputs=fw > 0)
        w = np.array([obs.step(est.step(yk, 2), 2, est.force if fw else None) for yk in y])
        peaks[fw] = float(np.abs(w).max())
    assert peaks[2.0] < 0.15, peaks
    if kind == "jdp":
        assert peaks[0.0] > 1.0, peaks


def test_force_states_are_one_per_measured_front_corner_and_bad_intensities_are_refused():
    import dataclasses
    from onboard.errors import ConfigError
    from onboard.estimation.base import EstimatorConfig, augment
    from onboard.halfcar import build_halfcar
    v = load_vehicle()
    cfg = EstimatorConfig(force_walk=2.0)
    assert augment(build_halfcar(v), cfg).n_force == 1                       # FL only
    front = dataclasses.replace(v, sensors=dataclasses.replace(v.sensors, susp_defl=("FL", "FR")))
    m = augment(build_halfcar(front), cfg)
    assert m.n_force == 2 and m.force_to_u.shape == (2, 2)
    assert m.force_to_u[1, 0] > 0 > m.force_to_u[1, 1]                       # a left force rolls left up
    assert augment(build_halfcar(v), EstimatorConfig(force_walk=0.0)).n_force == 0
    with pytest.raises(ConfigError, match="force_walk"):
        EstimatorConfig(force_walk=-1.0)


@pytest.mark.parametrize("name, says", [("jdp+xy", "suffixes"), ("jdp+fwabc", "a number"),
                                        ("jdp+fw-1", "force_walk"), ("foo", "estimator.kind")])
def test_detection_accuracy_refuses_a_bad_pipeline_name_before_it_runs(name, says):
    """``--estimators`` names with a bad +lt/+fwX suffix, a non-number or a negative intensity, or an
    unknown estimator, are refused by the benchmark with the reason, not in a worker's traceback."""
    import subprocess
    import sys
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    r = subprocess.run([sys.executable, str(root / "benchmarks" / "detection_accuracy.py"), "--drives", "1",
                        "--ceiling", "0", "--urban", "--estimators", f"jdp,{name}"],
                       capture_output=True, text=True, cwd=root, timeout=120)
    assert r.returncode == 2 and says in r.stderr and "Traceback" not in r.stderr, r.stderr
