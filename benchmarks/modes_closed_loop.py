"""Closed-loop benefit of cloud-selected damping modes (thesis ch. 5) on the simulator.

For each road of a suite (ISO 8608 classes A–C, every other road with a long-wave swell near the
body mode on one half, 2–4 potholes, 8–18 m/s), an earlier car drives it through the onboard pipeline and its
roughness segments become the cloud's preview; the potholes are known as main clusters. Then the
7-DOF plant (replay.sim.plant, tyre lift-off, enveloping) drives the road again:

* with each fixed mode, and
* with the cloud choosing: every ``--period`` s a mode request (the true half-car state plus the
  JDP's measured error, the GPS position and heading) is answered by gateway.modes.service.decide
  with the preview ahead, and the answer takes effect after the uplink + downlink delay.

The realised cost is the quarter-car cost of (5.11) at the front-left corner, ½∫(q1·x1² + q2·x3² +
z̈²)dt, from the plant (x1 dynamic tyre deflection, x3 suspension deflection, z̈ the body's vertical
acceleration above that wheel), sampled every 10 ms in the same way for every policy. Printed: per road and in
total, each fixed mode's cost, the cloud's, and the cloud's ratio to the best single fixed mode
over the suite.

Run: python benchmarks/modes_closed_loop.py [--roads 10] [--horizon 5] [--period 1.0]
"""
from __future__ import annotations

import argparse
import logging
import time

import numpy as np
from tqdm import tqdm

from gateway.modes.quartercar import QuarterCar
from gateway.modes.service import ModeServiceConfig, decide, parse_request, preview_distance
from gateway.preview.index import PreviewIndex
from onboard.config import PipelineConfig
from onboard.replay_run import make_tracker, replay_frames
from onboard.vehicle import load_vehicle
from replay.logs import drive_frames
from replay.sim.drive import DriveSpec, enu_to_latlon, road_inputs, route, simulate_drive
from replay.sim.plant import FullCarPlant, PlantStepper
from replay.sim.road import Feature

Q1, Q2 = 1e6, 1e3
UPLINK_S, DOWNLINK_S = 0.08, 0.05


def suite(n: int) -> list[DriveSpec]:
    rng = np.random.default_rng(2026)
    out = []
    for i in range(n):
        v = float(rng.uniform(8.0, 18.0))
        dur = 40.0
        L = v * dur
        feats = []
        for x in np.sort(rng.uniform(60.0, L - 40.0, int(rng.integers(2, 5)))):
            side = str(rng.choice(["left", "right"]))
            if rng.random() < 0.5:
                feats.append(Feature(f"large_pothole_{side}", float(x), float(rng.uniform(0.6, 1.2)), side,
                                     -float(rng.uniform(0.05, 0.09))))
            else:
                feats.append(Feature(f"small_pothole_{side}", float(x), float(rng.uniform(0.25, 0.45)), side,
                                     -float(rng.uniform(0.025, 0.045))))
        swell = None
        if i % 2 == 1:                                    # a swell near the body mode (1.0–1.4 Hz at v) on half the road
            x0 = 0.0 if rng.random() < 0.5 else L / 2
            swell = (float(rng.uniform(0.01, 0.025)), v / float(rng.uniform(1.0, 1.4)), x0, x0 + L / 2)
        out.append(DriveSpec(duration_s=dur, speed_mps=v, road_class=str(rng.choice(["A", "B", "C"])), features=feats,
                             seed=100 + i, gps_outages=0, undulation=swell))
    return out


def crowd(spec: DriveSpec, vehicle) -> tuple[PreviewIndex, list[dict]]:
    """An earlier car's segments (through the onboard pipeline) and the potholes as main clusters."""
    sim = simulate_drive(spec, vehicle)
    cfg = PipelineConfig()
    segs = [g.to_dict("crowd") for g in replay_frames(drive_frames(sim), vehicle, cfg, make_tracker(vehicle, cfg)).segments]
    clusters = [{"type": "Feature", "geometry": {"type": "Point", "coordinates": [f["lon"], f["lat"]]},
                 "properties": {"cluster_id": f"c-{k}", "kind": "main", "label": f["kind"],
                                "cov_deg2": [[1e-11, 0], [0, 1e-11]], "report_count": 30}}
                for k, f in enumerate(sim.truth_features) if f["anomaly"]]
    return PreviewIndex(segs), clusters


def drive(spec: DriveSpec, vehicle, policy, rng: np.random.Generator) -> float:
    """Realised cost over the drive; ``policy(t, x, mode, s)`` → a new mode (or None) with its start time."""
    inputs = road_inputs(spec, vehicle, np.random.default_rng(spec.seed))
    plant = FullCarPlant(vehicle, spec.sim_dt)
    st = PlantStepper(plant, inputs.r[0])
    sub = int(round(0.01 / spec.sim_dt))
    kt = vehicle.tire_stiffness_n_per_m
    mode = policy.initial
    pending: list[tuple[float, int]] = []
    cost = 0.0
    n_blocks = len(inputs.v) // sub
    for b in range(n_blocks):
        t = b * 0.01
        while pending and pending[0][0] <= t + 1e-9:
            mode = pending.pop(0)[1]
        sl = slice(b * sub, (b + 1) * sub)
        out = st.advance(inputs.r[sl], inputs.rdot[sl], mode)
        x = st.x
        i = (b + 1) * sub - 1
        x1 = x[3] - inputs.r[i, 0]
        x3 = out["defl"][0]
        az = out["accel_corners"][0]
        cost += 0.5 * 0.01 * (Q1 * x1 * x1 + Q2 * x3 * x3 + az * az)
        nxt = policy(t, x, mode, inputs.s[i], i, inputs, rng)
        if nxt is not None:
            pending.append(nxt)
    return cost


class Fixed:
    def __init__(self, mode: int) -> None:
        self.initial = mode

    def __call__(self, *a):
        return None


class Cloud:
    """Every ``period`` s: a request with the true state (plus the JDP's error), answered by the service."""

    def __init__(self, spec, vehicle, index, clusters, cfg: ModeServiceConfig, period: float, reset_table=None) -> None:
        self.spec, self.vehicle, self.index, self.clusters, self.cfg, self.period = spec, vehicle, index, clusters, cfg, period
        self.reset_table = reset_table
        self.initial = vehicle.default_mode
        self.qc = QuarterCar.from_vehicle(vehicle)
        self.err = np.asarray(PipelineConfig().estimator.jdp_error_sd)
        self.next_t = 0.0
        self.modes: list[int] = []
        self.compute_s: list[float] = []

    def __call__(self, t, x, mode, s, i, inputs, rng):
        if t + 1e-9 < self.next_t:
            return None
        self.next_t = t + self.period
        v = self.vehicle
        a = v.front_axle_m
        xh = np.array([x[0] + a * x[1] + v.cg_to_left_m * x[2] - x[3], x[0] + a * x[1] - v.cg_to_right_m * x[2] - x[4],
                       x[7] + a * x[8], x[9]]) + rng.normal(0, self.err)
        east, north = route(self.spec, np.array([s - 0.5, s, s + 0.5]))
        lat, lon = enu_to_latlon(east[1:2], north[1:2], self.spec.origin_latlon)
        heading = float(np.degrees(np.arctan2(east[2] - east[0], north[2] - north[0])) % 360.0)
        req = parse_request({"schema": 1, "request_id": f"r{i}", "vehicle_id": "bench", "t_v2c": 1000.0 + t,
                             "x_hat": xh.tolist(), "sigma": np.diag(self.err ** 2).tolist(),
                             "speed_mps": float(inputs.v[i]), "lat": float(lat[0]), "lon": float(lon[0]),
                             "heading_deg": heading, "mode_now": int(mode), "odometer_m": float(s),
                             "w_hat": [float(x[10]), float(x[11])]})
        t0 = time.perf_counter()
        dist = preview_distance(self.cfg, req["speed_mps"], UPLINK_S)
        pv = self.index.query(req["lat"], req["lon"], heading, dist, self.clusters, self.cfg.gps_sigma_m)
        dec = decide(req, pv, self.qc, v.cg_to_left_m, 1000.0 + t + UPLINK_S, self.cfg, self.reset_table)
        self.compute_s.append(time.perf_counter() - t0)
        self.modes.append(dec.mode)
        return (t + UPLINK_S + DOWNLINK_S, dec.mode)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--roads", type=int, default=10)
    ap.add_argument("--horizon", type=float, default=5.0)
    ap.add_argument("--period", type=float, default=1.0)
    ap.add_argument("--reset-table", help="pothole resets of the multi-phase model (v2c2v pothole reset-table); "
                                          "default: the free-fall reset")
    args = ap.parse_args()
    table = None
    if args.reset_table:
        import json
        from onboard.pothole.reset import ResetTable
        table = ResetTable.from_json(json.loads(open(args.reset_table).read()))
    logging.basicConfig(level=logging.ERROR)
    vehicle = load_vehicle()
    cfg = ModeServiceConfig(horizon_s=args.horizon, downlink_s=DOWNLINK_S)
    n_modes = vehicle.n_modes
    specs = suite(args.roads)
    J = np.zeros((len(specs), n_modes + 1))
    picks = []
    compute = []
    for k, spec in enumerate(tqdm(specs, desc="roads", unit="road")):
        index, clusters = crowd(spec, vehicle)
        for m in range(n_modes):
            J[k, m] = drive(spec, vehicle, Fixed(m), np.random.default_rng(k))
        cloud = Cloud(spec, vehicle, index, clusters, cfg, args.period, table)
        J[k, n_modes] = drive(spec, vehicle, cloud, np.random.default_rng(k))
        picks.append(np.bincount(cloud.modes, minlength=n_modes))
        compute += cloud.compute_s
    head = " ".join(f"{'mode ' + str(m):>9}" for m in range(n_modes))
    print(f"\nrealised cost ½∫(q1·x1² + q2·x3² + z̈²)dt per road (front-left corner, q1={Q1:g}, q2={Q2:g})")
    print(f"{'road':<28}{head} {'cloud':>9}  cloud picks")
    for k, spec in enumerate(specs):
        name = f"{spec.road_class} {spec.speed_mps:4.1f} m/s {'swell' if spec.undulation else '':5} {len(spec.features)} pot"
        print(f"{name:<28}" + " ".join(f"{J[k, m]:9.2f}" for m in range(n_modes + 1)) + f"  {picks[k].tolist()}")
    tot = J.sum(axis=0)
    best = int(np.argmin(tot[:n_modes]))
    print(f"{'total':<28}" + " ".join(f"{v:9.2f}" for v in tot))
    print(f"\nbest single fixed mode over the suite: mode {best} (J = {tot[best]:.2f}); cloud-selected J = {tot[-1]:.2f}; "
          f"ratio cloud / best fixed = {tot[-1] / tot[best]:.3f}")
    print(f"cloud better than the best fixed mode on {int((J[:, -1] < J[np.arange(len(specs)), best]).sum())} of "
          f"{len(specs)} roads; per-road best fixed mode: {np.argmin(J[:, :n_modes], axis=1).tolist()}")
    c = np.sort(compute)
    print(f"service time per request (preview + decide, {args.horizon:g} s horizon, 6 scenarios × {n_modes} modes): "
          f"p50 {1000 * c[len(c) // 2]:.1f} ms, p99 {1000 * c[int(0.99 * (len(c) - 1))]:.1f} ms")


if __name__ == "__main__":
    main()
