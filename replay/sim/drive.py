"""Simulated drives: a road with anomalies, a speed profile, the full-car plant,
sensors with bias/noise, GPS with error and outages, encoded as CAN frames
through the project's DBC by signal name, with ground truth.

The numerical part (:func:`simulate_drive`) is pure; :mod:`replay.sim.write`
turns its result into log files.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from onboard.vehicle import Vehicle
from replay.sim.plant import FullCarPlant
from replay.sim.road import Feature, Road, add_feature, envelope, iso8608_profile
from replay.sim.urban import UrbanSpec
from replay.sim import urban as town

EARTH_R = 6_378_137.0

#: relative frequency of each feature kind in generated drives
DEFAULT_MIX = {
    "large_pothole": 2.0, "small_pothole": 2.0, "speed_bump": 1.0, "road_joint": 1.0,
    "manhole": 1.0, "rough_patch": 0.5,
}


@dataclass(frozen=True)
class FeatureRanges:
    """Size ranges of generated features (m)."""

    large_pothole_len: tuple[float, float] = (0.6, 1.4)
    large_pothole_depth: tuple[float, float] = (0.05, 0.10)
    small_pothole_len: tuple[float, float] = (0.2, 0.45)
    small_pothole_depth: tuple[float, float] = (0.025, 0.045)


@dataclass
class DriveSpec:
    """What to simulate.  Every random choice comes from ``seed``."""

    duration_s: float = 120.0
    speed_range_mps: tuple[float, float] = (6.0, 20.0)
    road_class: str = "B"
    feature_spacing_m: tuple[float, float] = (35.0, 70.0)
    mix: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_MIX))
    features: list[Feature] | None = None     # explicit features instead of random ones
    speed_mps: float | None = None            # constant speed instead of a profile
    seed: int = 0
    #: the road (its profile, its random features, its route) from this seed instead of ``seed``: the
    #: same road driven again, by another drive (speed, sensor noise and biases, GPS error and outages
    #: from ``seed``); the road is then laid out for the longest drive the speeds allow
    road_seed: int | None = None
    sim_dt: float = 0.001
    sample_period_s: float = 0.01
    start_time: float = 1_765_523_000.0
    origin_latlon: tuple[float, float] = (42.3001, -83.2101)
    accel_bias_mps2: float | None = None      # None: random in ±0.3
    roll_bias_rps: float | None = None        # None: random in ±0.01
    accel_noise: float = 0.03
    roll_noise: float = 0.002
    defl_noise: float = 0.0003
    gps_sigma_m: float = 1.5                  # slowly varying GPS error (Gauss–Markov, τ = 20 s)
    gps_white_m: float = 0.5
    gps_outages: int | None = None            # None: random 0..2
    gps_outage_s: tuple[float, float] = (3.0, 12.0)   # each outage's length, uniform in this range
    damping_mode: int | None = None           # None: the vehicle's default
    undulation: tuple[float, ...] | None = None     # (amplitude m, wavelength m[, from m, to m]): a long-wave swell
    ranges: FeatureRanges = field(default_factory=FeatureRanges)
    pothole_model: str = "envelope"           # or "multiphase": pothole crossings by the chapter 2 model
    defl_delay_s: float = 0.0                 # deflections sampled (and their message sent) this long after the body sensors
    #: town driving (:mod:`replay.sim.urban`): stops, braking, pulling away and right-angle turns;
    #: None: the open road's cruise between random targets
    urban: UrbanSpec | None = None
    #: the body pitched and rolled by the car's own accelerations (the plant's load transfer, which
    #: reads ``cg_height_m``); always on for a town drive
    load_transfer: bool = False

    def __post_init__(self) -> None:
        lo, hi = self.gps_outage_s
        if not 0.0 < lo <= hi < math.inf:
            raise ValueError(f"gps_outage_s must be (min, max) seconds with 0 < min <= max, got {self.gps_outage_s}")

    @property
    def loads(self) -> bool:
        """Whether the plant takes this drive's load transfer."""
        return self.load_transfer or self.urban is not None


@dataclass
class DriveResult:
    """Sampled sensor signals at the sample period plus ground truth."""

    t: np.ndarray                  # (K,) sample times (epoch s)
    signals: dict[str, np.ndarray]  # contract signal name -> (K,) values at the sample period
    gps_t: np.ndarray              # (G,) GPS sample times
    gps: dict[str, np.ndarray]     # GpsLatitude, GpsLongitude, GpsFixValid at 10 Hz
    truth_features: list[dict]     # one dict per feature (anomalies and confounders)
    truth_traces: dict[str, np.ndarray]   # half-car truth at the sample period
    road: Road
    plant_vehicle: Vehicle
    mode: int
    #: per message, how much later than the others in its slot it is sent (its sensors sampled as late)
    delays_s: dict[str, float] = field(default_factory=dict)


def speed_profile(spec: DriveSpec, rng: np.random.Generator, n: int, dt: float) -> np.ndarray:
    """Speed at every simulation step: constant, or random targets with |a| ≤ 1.2 m/s²."""
    if spec.speed_mps is not None:
        return np.full(n, float(spec.speed_mps))
    lo, hi = spec.speed_range_mps
    v = np.empty(n)
    cur = rng.uniform(lo, hi)
    target = cur
    hold = 0
    for k in range(n):
        if hold <= 0:
            target = rng.uniform(lo, hi)
            hold = int(rng.uniform(8.0, 20.0) / dt)
        hold -= 1
        cur += min(max(target - cur, -1.2 * dt), 1.2 * dt)    # np.clip's result, without its per-call cost
        v[k] = cur
    return v


def random_features(spec: DriveSpec, length_m: float, rng: np.random.Generator, start_m: float = 30.0
                    ) -> list[Feature]:
    """Features spaced along the road, kinds drawn from ``spec.mix``."""
    kinds = list(spec.mix)
    w = np.array([spec.mix[k] for k in kinds], float)
    w /= w.sum()
    out: list[Feature] = []
    x = start_m
    while True:
        x += rng.uniform(*spec.feature_spacing_m)
        if x > length_m - 40.0:
            break
        kind = kinds[rng.choice(len(kinds), p=w)]
        side = rng.choice(["left", "right"])
        if kind == "large_pothole":
            out.append(Feature(f"large_pothole_{side}", x, rng.uniform(*spec.ranges.large_pothole_len), side,
                               -rng.uniform(*spec.ranges.large_pothole_depth),
                               {"edge_m": rng.uniform(0.02, 0.05)}))
        elif kind == "small_pothole":
            out.append(Feature(f"small_pothole_{side}", x, rng.uniform(*spec.ranges.small_pothole_len), side,
                               -rng.uniform(*spec.ranges.small_pothole_depth),
                               {"edge_m": rng.uniform(0.01, 0.03)}))
        elif kind == "speed_bump":
            out.append(Feature("speed_bump", x, rng.uniform(0.3, 0.9), "both", rng.uniform(0.04, 0.08)))
        elif kind == "road_joint":
            # an expansion joint: a narrow gap and a height step of 6–15 mm across it
            out.append(Feature("road_joint", x, rng.uniform(0.03, 0.08), "both", -rng.uniform(0.01, 0.025),
                               {"step_m": rng.choice([-1.0, 1.0]) * rng.uniform(0.006, 0.015)}))
        elif kind == "manhole":
            # a smooth sunk manhole cover: a 5–15 mm dip whose edges ramp over 20–35 cm
            out.append(Feature("manhole", x, rng.uniform(0.6, 0.8), side, -rng.uniform(0.005, 0.015),
                               {"edge_m": rng.uniform(0.2, 0.35)}))
        elif kind == "rough_patch":
            L = rng.uniform(10.0, 30.0)
            out.append(Feature("rough_patch", x, L, "both", 0.0, {"road_class": "D"}))
            x += L
        else:
            raise ValueError(f"unknown feature kind {kind!r} in mix")
    return out


def route(spec: DriveSpec, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """East/north (m) of the drive's gently curving route at distances ``s``: its own random
    stream, so every simulator of the same spec (offline drive, real-time ECU) puts the road in
    the same place."""
    grid, kappa, heading0 = _route_grid(spec, s)
    east, north = _integrate(grid, kappa, heading0)
    return np.interp(s, grid, east), np.interp(s, grid, north)


def route_curvature(spec: DriveSpec, s: np.ndarray) -> np.ndarray:
    """Signed curvature (1/m, positive turning right) of the route at distances ``s``: the car's
    lateral acceleration there is −v²·κ (positive to the left, ISO 8855)."""
    grid, kappa, _ = _route_grid(spec, s)
    return np.interp(np.asarray(s, float), grid, kappa)


def stops(spec: DriveSpec) -> list[town.Stop]:
    """A town drive's stops and turns (none on the open road): the road's, from its own stream."""
    if spec.urban is None:
        return []
    rng = np.random.default_rng([spec.seed if spec.road_seed is None else spec.road_seed, 3])
    return town.plan(spec.urban, 0.0, road_length_m(spec, 10.0), rng)


def _route_grid(spec: DriveSpec, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """The 0.5 m grid the route is laid out on as far as ``s`` reaches, its curvature there and its
    initial heading (the road's own stream)."""
    s = np.asarray(s, float)
    grid = np.arange(0.0, max(float(s.max()), 0.0) + 2.0, 0.5)
    if spec.road_seed is not None:      # the same road for every drive: laid out as far as any drive goes
        grid = np.arange(0.0, max(float(s.max()), road_length_m(spec, 0.0)) + 2.0, 0.5)
    heading0, kappa = _gentle(grid, np.random.default_rng([spec.seed if spec.road_seed is None else spec.road_seed, 1]))
    if spec.urban is not None:
        kappa = kappa + town.turn_curvature(stops(spec), spec.urban, grid)
    return grid, kappa, heading0


def road_length_m(spec: DriveSpec, start_m: float) -> float:
    """How far a drive of ``spec`` can go from ``start_m``, and 50 m more: the length of the road
    laid out for every drive of a ``road_seed``."""
    vmax = float(spec.speed_mps) if spec.speed_mps is not None else float(spec.speed_range_mps[1])
    return start_m + vmax * spec.duration_s + 50.0


def _gentle(s: np.ndarray, rng: np.random.Generator) -> tuple[float, np.ndarray]:
    """Initial heading and curvature (1/m) of a gently curving route at distances ``s``."""
    heading0 = rng.uniform(0, 2 * np.pi)
    knots = np.arange(0, s[-1] + 200.0, 200.0)
    curv = rng.normal(0, 1 / 400.0, len(knots))       # 1/m
    return heading0, np.interp(s, knots, curv)


def _integrate(s: np.ndarray, kappa: np.ndarray, heading0: float) -> tuple[np.ndarray, np.ndarray]:
    """East/north (m) of the route of curvature ``kappa`` at distances ``s`` (heading clockwise
    from north)."""
    ds = np.diff(s, prepend=s[0])
    heading = heading0 + np.cumsum(kappa * ds)
    east = np.cumsum(np.sin(heading) * ds)
    north = np.cumsum(np.cos(heading) * ds)
    return east, north


def enu_to_latlon(east: np.ndarray, north: np.ndarray, origin: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    lat0, lon0 = origin
    lat = lat0 + np.degrees(north / EARTH_R)
    lon = lon0 + np.degrees(east / (EARTH_R * math.cos(math.radians(lat0))))
    return lat, lon


@dataclass
class RoadInputs:
    """What the wheels meet, per simulation step: speed, odometer, enveloped road heights and rates."""

    v: np.ndarray        # (n,) speed
    s: np.ndarray        # (n,) front-axle odometer (m along the road)
    r: np.ndarray        # (n, 4) road height under FL FR RL RR (enveloped)
    rdot: np.ndarray     # (n, 4)
    road: Road
    #: (n, 2) longitudinal and lateral acceleration (m/s², lateral positive left) where the drive
    #: takes its load transfer (``DriveSpec.loads``), else None
    accel_xy: np.ndarray | None = None


def road_inputs(spec: DriveSpec, plant_vehicle: Vehicle, rng: np.random.Generator) -> RoadInputs:
    """Speed profile, road with features, tyre enveloping and the four wheel inputs for ``spec``."""
    dt = spec.sim_dt
    n = int(round(spec.duration_s / dt))
    start_m = plant_vehicle.wheelbase_m + 5.0
    if spec.urban is None:
        v = speed_profile(spec, rng, n, dt)
    elif spec.speed_mps is not None:
        raise ValueError("a town drive (urban) stops and turns: it takes a speed range, not a constant speed")
    else:
        v = town.speed_profile(stops(spec), spec.urban, spec.speed_range_mps, start_m, rng, n, dt)
    s = np.concatenate([[0.0], np.cumsum(v[:-1] * dt)]) + start_m
    length = s[-1] + 50.0
    road_rng = rng
    if spec.road_seed is not None:     # the same road whatever this drive's speeds
        length = road_length_m(spec, plant_vehicle.wheelbase_m + 5.0)
        road_rng = np.random.default_rng([spec.road_seed, 2])
    dx = 0.01
    left, right = iso8608_profile(length, dx, spec.road_class, road_rng)
    if spec.undulation is not None:
        amp, wl, *where = spec.undulation
        x = np.arange(len(left)) * dx
        swell = amp * np.sin(2 * np.pi * x / wl)
        if where:                                   # only on [from, to], faded in and out over a wavelength
            x0, x1 = where
            swell *= np.clip(np.minimum(x - x0, x1 - x) / wl, 0.0, 1.0)
        left, right = left + swell, right + swell
    road = Road(dx, left, right)
    feats = spec.features if spec.features is not None else random_features(spec, length - 50.0, road_rng)
    for f in feats:
        add_feature(road, f, road_rng)
    R = plant_vehicle.effective_radius_m
    envl = envelope(road.left, dx, R)
    envr = envelope(road.right, dx, R)
    xs = np.arange(len(envl)) * dx
    if spec.pothole_model == "multiphase":
        multiphase_potholes(road, {"left": envl, "right": envr}, xs, s, v, plant_vehicle)
    elif spec.pothole_model != "envelope":
        raise ValueError(f"pothole_model must be envelope or multiphase, got {spec.pothole_model!r}")
    wb = plant_vehicle.wheelbase_m
    r = np.column_stack([np.interp(s, xs, envl), np.interp(s, xs, envr),
                         np.interp(s - wb, xs, envl), np.interp(s - wb, xs, envr)])
    rdot = np.gradient(r, dt, axis=0)
    accel_xy = None
    if spec.loads:
        accel_xy = np.column_stack([np.gradient(v, dt), -v * v * route_curvature(spec, s)])
    return RoadInputs(v, s, r, rdot, road, accel_xy)


def multiphase_potholes(road: Road, env: dict[str, np.ndarray], xs: np.ndarray, s: np.ndarray, v: np.ndarray,
                        vehicle: Vehicle) -> None:
    """Replace the enveloped road over each pothole by the path of the multi-phase model's tyre ring
    (thesis ch. 2, :mod:`onboard.pothole.multiphase`) at the speed the car has there: the height its
    centre traces above its static height is the effective road the plant's wheel meets."""
    from onboard.pothole.geometry import Pothole
    from onboard.pothole.multiphase import WheelParams, equilibrium, simulate
    w = WheelParams.from_vehicle(vehicle)
    z_static = equilibrium(w, 10.0)[0][4]
    for f in road.features:
        if not f.kind.startswith(("large_pothole", "small_pothole")):
            continue
        speed = float(np.interp(f.x_start_m, s, v))
        tr = simulate(Pothole(f.x_start_m, f.length_m, max(-f.height_m, 0.0), 0.0), max(speed, 1.0), w, x_start=-0.5,
                      t_end=(0.5 + f.length_m + 1.0) / max(speed, 1.0))
        X, Z = tr.y[:, 3], tr.y[:, 4] - z_static
        sel = (xs >= X[0]) & (xs <= X[-1])
        for side in (("left", "right") if f.side == "both" else (f.side,)):
            base = env[side]
            base[sel] = np.interp(xs[sel], X, Z) + np.interp(xs[sel], [X[0], X[-1]], [base[sel][0], base[sel][-1]])


def simulate_drive(spec: DriveSpec, plant_vehicle: Vehicle, sensors_vehicle: Vehicle | None = None) -> DriveResult:
    """Simulate one drive of ``plant_vehicle``; ``sensors_vehicle`` says which sensors exist
    (default: the plant's own [sensors] table)."""
    rng = np.random.default_rng(spec.seed)
    sens = (sensors_vehicle or plant_vehicle).sensors
    dt = spec.sim_dt
    n = int(round(spec.duration_s / dt))
    ri = road_inputs(spec, plant_vehicle, rng)
    v, s, r, rdot, road = ri.v, ri.s, ri.r, ri.rdot, ri.road
    R = plant_vehicle.effective_radius_m
    mode = plant_vehicle.default_mode if spec.damping_mode is None else spec.damping_mode
    plant = FullCarPlant(plant_vehicle, dt)
    out = plant.simulate(r, rdot, mode, ri.accel_xy)

    # ---- sample at the sensor period (accelerometer: mean over the period, anti-aliasing)
    step = int(round(spec.sample_period_s / dt))
    K = n // step
    idx = np.arange(K) * step + step - 1
    t = spec.start_time + (idx + 1) * dt
    if not 0.0 <= spec.defl_delay_s < spec.sample_period_s:
        raise ValueError(f"defl_delay_s must be in [0, {spec.sample_period_s}), got {spec.defl_delay_s}")
    didx = np.minimum(idx + int(round(spec.defl_delay_s / dt)), n - 1)
    acc = out.accel_z[: K * step].reshape(K, step).mean(axis=1)
    accel_bias = spec.accel_bias_mps2 if spec.accel_bias_mps2 is not None else rng.uniform(-0.3, 0.3)
    roll_bias = spec.roll_bias_rps if spec.roll_bias_rps is not None else rng.uniform(-0.01, 0.01)
    sig: dict[str, np.ndarray] = {}
    speed = v[idx]
    wheel_v = wheel_ground_speeds(spec, plant_vehicle, speed, s[idx])
    sig["VehicleSpeed"] = np.clip(speed + rng.normal(0, 0.02, K), 0, 80)
    sig["BodyAccelZ"] = acc + accel_bias + rng.normal(0, spec.accel_noise, K) if sens.body_accel_z else np.zeros(K)
    sig["RollRate"] = out.roll_rate[idx] + roll_bias + rng.normal(0, spec.roll_noise, K) if sens.roll_rate else np.zeros(K)
    for j, c in enumerate(("FL", "FR", "RL", "RR")):
        if c in sens.susp_defl:
            sig[f"SuspDefl{c}"] = np.clip(out.defl[didx, j] + rng.normal(0, spec.defl_noise, K), -0.15, 0.15)
        else:
            sig[f"SuspDefl{c}"] = np.zeros(K)
        sig[f"WheelSpeed{c}"] = (np.clip(wheel_v[c] / R * (1 + rng.normal(0, 0.002, K)), 0, 300)
                                 if sens.wheel_speeds else np.zeros(K))
    sig["BodyAccelZ"] = np.clip(sig["BodyAccelZ"], -40, 40)
    sig["RollRate"] = np.clip(sig["RollRate"], -4, 4)
    sig["DampingModeActual"] = np.full(K, mode)

    # ---- GPS at 10 Hz with slowly varying error and outages
    east, north = route(spec, s)
    gstep = int(round(0.1 / dt))
    gidx = np.arange(gstep - 1, n, gstep)
    G = len(gidx)
    tau = 20.0
    a = math.exp(-0.1 / tau)
    err = np.zeros((G, 2))
    e = rng.normal(0, spec.gps_sigma_m, 2)
    for k in range(G):
        e = a * e + math.sqrt(1 - a * a) * spec.gps_sigma_m * rng.normal(0, 1, 2)
        err[k] = e
    err += rng.normal(0, spec.gps_white_m, (G, 2))
    lat, lon = enu_to_latlon(east[gidx] + err[:, 0], north[gidx] + err[:, 1], spec.origin_latlon)
    valid = np.ones(G, bool)
    n_out = spec.gps_outages if spec.gps_outages is not None else int(rng.integers(0, 3))
    for _ in range(n_out):
        dur = rng.uniform(*spec.gps_outage_s)
        t0 = rng.uniform(5.0, max(spec.duration_s - dur - 5.0, 6.0))
        valid[(gidx * dt >= t0) & (gidx * dt < t0 + dur)] = False
    gps = {"GpsLatitude": np.where(valid, lat, 0.0), "GpsLongitude": np.where(valid, lon, 0.0),
           "GpsFixValid": valid.astype(int)}
    gps_t = spec.start_time + (gidx + 1) * dt

    # ---- ground truth
    tlat, tlon = enu_to_latlon(east, north, spec.origin_latlon)
    xf = np.array([f.x_start_m for f in road.features], float)
    if spec.road_seed is not None:     # the whole road is laid out: every feature has its place
        flat, flon = enu_to_latlon(*route(spec, xf), spec.origin_latlon) if len(xf) else (xf, xf)
    else:                              # the drive's stretch of road (a feature beyond it: at its end)
        flat, flon = np.interp(xf, s, tlat), np.interp(xf, s, tlon)
    sim_t = spec.start_time + (np.arange(n) + 1) * dt
    truth = []
    for i, f in enumerate(road.features):
        k = int(np.searchsorted(s, f.x_start_m))
        inside = k < n and s[0] <= f.x_start_m
        truth.append({
            "kind": f.kind, "anomaly": f.is_anomaly, "side": f.side, "x_m": f.x_start_m,
            "length_m": f.length_m, "height_m": f.height_m,
            "time": float(sim_t[min(k, n - 1)]) if inside else None,
            # where the feature starts on the road (not where this drive's step first passed it): the
            # same place for every drive of a road_seed
            "lat": float(flat[i]), "lon": float(flon[i]),
            "speed_mps": float(v[min(k, n - 1)]),
        })
    traces = {
        "t": t, "q1": out.defl[idx, 0], "q2": out.defl[idx, 1],
        "zdot_front": _front_heave_velocity(out, plant_vehicle, dt)[idx], "thetadot": out.roll_rate[idx],
        "v1": out.hub_vel[idx, 0], "v2": out.hub_vel[idx, 1], "speed": speed,
        "r1dot": rdot[idx, 0], "r2dot": rdot[idx, 1],     # the (enveloped) road's velocity under FL, FR
        "accel_bias": np.full(K, accel_bias), "roll_bias": np.full(K, roll_bias),
    }
    return DriveResult(t=t, signals=sig, gps_t=gps_t, gps=gps, truth_features=truth, truth_traces=traces,
                       road=road, plant_vehicle=plant_vehicle, mode=mode,
                       delays_s={"SuspensionDeflection": spec.defl_delay_s} if spec.defl_delay_s else {})


def wheel_ground_speeds(spec: DriveSpec, vehicle: Vehicle, speed: np.ndarray, s: np.ndarray) -> dict[str, np.ndarray]:
    """Each wheel's speed over the ground where the car yaws along its route: ``v − ψ̇·y`` with the
    body's yaw rate ``ψ̇ = −v·κ`` (κ positive turning right) and ``y`` the wheel's lateral place (L1
    to the left, L2 to the right).  The body points where its rear axle rolls, and the rear axle
    passes a point of the route (the front axle's path, ``s``) a wheelbase after the front: κ is the
    route's a wheelbase behind the front axle.  (Until the fortieth session it was taken at the
    car's middle, half a wheelbase behind: a turn's yaw came a quarter of a second early at 6 m/s.)"""
    yaw = -speed * route_curvature(spec, np.asarray(s, float) - vehicle.wheelbase_m)
    left, right = speed - yaw * vehicle.cg_to_left_m, speed + yaw * vehicle.cg_to_right_m
    return {"FL": left, "RL": left, "FR": right, "RR": right}


def _front_heave_velocity(out, v: Vehicle, dt: float) -> np.ndarray:
    """ż of the front half-car's CG: mean of the two front body-tip velocities weighted by L1, L2."""
    # body-tip velocity = deflection rate + hub velocity at each front corner
    tip = np.gradient(out.defl[:, :2], dt, axis=0) + out.hub_vel[:, :2]
    l1, l2 = v.cg_to_left_m, v.cg_to_right_m
    return (l2 * tip[:, 0] + l1 * tip[:, 1]) / (l1 + l2)
