"""Road preview for mode selection (thesis ch. 5): roughness segments carry the road's slope and
noise intensity, the cloud walks them ahead of a car, finds the potholes it will meet with their hit
probabilities, and the mode service turns a request into a command."""
from __future__ import annotations

import math

import numpy as np
import pytest

from gateway.modes.cost import CostProblem, Pothole, cost_exact, predict_state
from gateway.modes.quartercar import QuarterCar, pothole_reset
from gateway.modes.service import (ModeRequestError, ModeServiceConfig, decide, parse_request, preview_distance,
                                   quarter_state)
from gateway.preview.index import EARTH_R, PreviewConfig, PreviewIndex, RoadPreview
from gateway.preview.records import SegmentError, validate_segment
from onboard.config import PipelineConfig
from onboard.replay_run import make_tracker, replay_frames
from replay.logs import drive_frames
from replay.sim.drive import DriveSpec, simulate_drive

LAT0, LON0 = 42.30, -83.21


def _ll(e, n):
    return LAT0 + math.degrees(n / EARTH_R), LON0 + math.degrees(e / (EARTH_R * math.cos(math.radians(LAT0))))


def _segment(vid, k, a, b, slope, b0=0.005, t=1_765_523_000.0):
    (la, lo), (lb, lob) = _ll(*a), _ll(*b)
    return {"schema": 1, "vehicle_id": vid, "segment_id": f"{vid}-{k}", "t_start": t + k, "t_end": t + k + 7,
            "lat": la, "lon": lo, "lat_end": lb, "lon_end": lob, "heading_deg": None, "ri": 0.01,
            "iri_m_per_km": 2.0, "mean_speed_mps": 14.0, "s_start_m": 100.0 * k, "s_end_m": 100.0 * (k + 1),
            "slope_dx_m": 1.0, "slope": list(slope), "noise_b0": b0, "v0_mps": 20.0}


def _l_road(rng, n_vehicles=3, gps=1.5):
    """An L-shaped road: 300 m north, then 300 m east; the true slope per metre along it."""
    truth = 0.004 * np.sin(2 * np.pi * np.arange(600) / 15.0) + 0.001 * rng.standard_normal(600)
    pts = [np.array([0.0, 100.0 * k]) for k in range(4)] + [np.array([100.0 * k, 300.0]) for k in range(1, 4)]
    segs = []
    for v in range(n_vehicles):
        for k in range(6):
            a = pts[k] + rng.normal(0, gps, 2)
            b = pts[k + 1] + rng.normal(0, gps, 2)
            segs.append(_segment(f"veh-{v}", k, a, b, truth[100 * k:100 * (k + 1)] + 0.0005 * rng.standard_normal(100),
                                 b0=0.004 + 0.001 * v))
    return truth, segs


def test_segment_records_are_validated_with_reasons():
    good = _segment("veh-1", 0, (0, 0), (0, 100), np.zeros(100))
    assert validate_segment(dict(good)) == good
    for bad, why in [({**good, "slope": [0.0] * 150}, "do not fit"), ({**good, "lat": 95.0}, "lat"),
                     ({**good, "ri": float("nan")}, "ri"), ({**good, "lat_end": None}, "pairs"),
                     ({**good, "slope": [0.0, "x"]}, r"slope\[1\]"), ({**good, "schema": 2}, "schema"),
                     ({**good, "vehicle_id": "a/b"}, "vehicle_id"), ("[]", "object")]:
        with pytest.raises(SegmentError, match=why):
            validate_segment(bad)


def test_preview_follows_the_crowds_road_round_a_corner():
    rng = np.random.default_rng(5)
    truth, segs = _l_road(rng, gps=0.5)      # wavelengths a few times the GPS error survive the crowd's average
    idx = PreviewIndex(segs)
    lat, lon = _ll(0.4, 150.0)
    pv = idx.query(lat, lon, 2.0, 300.0)               # heading north, 150 m before the corner
    assert pv.coverage > 0.97                          # a metre or two at the corner, between noisy ends
    assert np.hypot(*(pv.path_en[-1] - np.array([150.0, 300.0]))) < 15.0    # round the corner (GPS-limited lengths)
    for a in range(0, 250, 50):        # the crowd's profile, aligned to within a few metres (GPS-limited)
        best = max(np.corrcoef(pv.slope[a:a + 50], truth[150 + a + sh:200 + a + sh])[0, 1] for sh in range(-3, 4))
        assert best > 0.85, a
    assert abs(pv.b0 - 0.005) < 1e-4                   # about the mean of the covering vehicles (0.004 … 0.006)
    # the other way along the road is another road: no segment has that direction
    back = idx.query(lat, lon, 182.0, 100.0)
    assert back.coverage == 0.0 and back.b0 == PreviewConfig().default_b0
    assert not back.slope.any()


def test_preview_walks_on_past_a_bend_where_one_segment_ends_exactly_where_the_next_starts():
    """One car's segments, each end exactly the next one's start, the road bending 20° at each join:
    the walk takes its line from the segment going on, not from the mean with the one ending there
    (which turned it 10° off the road, 17 m off within a segment, and lost the road)."""
    pts, heading = [np.zeros(2)], math.radians(80.0)
    for k in range(4):
        pts.append(pts[-1] + 100.0 * np.array([math.sin(heading), math.cos(heading)]))
        heading -= math.radians(20.0)
    slope = 0.004 * np.sin(2 * np.pi * np.arange(400) / 15.0)
    segs = [_segment("veh-1", k, pts[k], pts[k + 1], slope[100 * k:100 * (k + 1)]) for k in range(4)]
    idx = PreviewIndex(segs)
    la, lo = _ll(*pts[1])
    pv = idx.query(la, lo, 60.0, 250.0)
    assert pv.coverage > 0.95
    assert np.corrcoef(pv.slope[10:240], slope[110:340])[0, 1] > 0.9


def test_potholes_ahead_with_hit_probabilities():
    rng = np.random.default_rng(6)
    _, segs = _l_road(rng, gps=0.2)
    idx = PreviewIndex(segs)

    def cluster(e, n, label="small_pothole_left", kind="main", cov=1e-11, count=20):
        la, lo = _ll(e, n)
        return {"type": "Feature", "geometry": {"type": "Point", "coordinates": [lo, la]},
                "properties": {"cluster_id": f"c-{e}-{n}", "kind": kind, "label": label, "weight": 30.0,
                               "created": 0.0, "cov_deg2": [[cov, 0], [0, cov]], "report_count": count}}
    clusters = [cluster(0.0, 120.0), cluster(3.0, 160.0), cluster(0.0, 40.0), cluster(40.0, 300.5, "large_pothole_right"),
                cluster(0.0, 170.0, kind="outlier"), cluster(0.0, 180.0, label="speed_bump")]
    lat, lon = _ll(0.0, 50.0)
    pv = idx.query(lat, lon, 0.0, 400.0, clusters, gps_sigma_m=0.5)
    got = {p.cluster_id: p for p in pv.potholes}
    assert set(got) == {"c-0.0-120.0", "c-3.0-160.0", "c-40.0-300.5"}    # behind, outliers and bumps are not
    on, off, corner = got["c-0.0-120.0"], got["c-3.0-160.0"], got["c-40.0-300.5"]
    assert abs(on.distance_m - 70.0) < 1.5 and abs(corner.distance_m - 290.0) < 6.0
    h = 0.5 * (0.35 + 0.22)
    in_lane = math.erf(h / 0.3 / math.sqrt(2))            # lane keeping σ 0.3 m; the cluster centre is sharp
    assert on.prob == pytest.approx(in_lane, abs=0.03)     # on our path: in our lane for certain
    assert off.prob < 0.01 < on.prob
    assert corner.length_m > on.length_m                # large pothole geometry
    assert [p.distance_m for p in pv.potholes] == sorted(p.distance_m for p in pv.potholes)


def test_uploaded_segments_carry_the_road_and_its_roughness(vehicle):
    """Through the onboard pipeline: each segment ends where the next starts (its end placed once a GPS
    fix after it is in, not dead-reckoned past the last one), its slope follows the simulated road,
    the noise intensity doubles with each ISO 8608 class, and the cloud's preview from them follows
    the road."""
    b0 = {}
    for cls in "AC":
        sim = simulate_drive(DriveSpec(duration_s=45, speed_mps=15.0, road_class=cls, seed=3, features=[],
                                       gps_outages=0), vehicle)
        cfg = PipelineConfig()
        res = replay_frames(drive_frames(sim), vehicle, cfg, make_tracker(vehicle, cfg))
        segs = [s.to_dict("veh-9") for s in res.segments]
        assert len(segs) >= 5 and all(validate_segment(s) for s in segs)
        for s0, s1 in zip(segs, segs[1:]):      # an end waits for a fix after it: where the next starts
            assert math.hypot((s0["lat_end"] - s1["lat"]) * EARTH_R * math.pi / 180,
                              (s0["lon_end"] - s1["lon"]) * EARTH_R * math.pi / 180 * math.cos(math.radians(LAT0))) < 0.5
        b0[cls] = np.median([s["noise_b0"] for s in segs])
        road = sim.road
        z = 0.5 * (road.left + road.right)
        xs = np.arange(len(z)) * road.dx
        offset = vehicle.wheelbase_m + 5.0                 # the simulator's road coordinate of odometer 0
        for s in segs[1:-1]:
            grid = s["s_start_m"] + offset + np.arange(len(s["slope"]) + 1) * s["slope_dx_m"]
            true = np.diff(np.interp(grid, xs, z)) / s["slope_dx_m"]
            assert np.corrcoef(true - true.mean(), s["slope"])[0, 1] > 0.6
        if cls == "C":
            idx = PreviewIndex(segs)
            s = segs[1]
            pv = idx.query(s["lat"], s["lon"], s["heading_deg"], 250.0)
            grid = s["s_start_m"] + offset + np.arange(len(pv.slope) + 1)
            true = np.diff(np.interp(grid, xs, z))
            assert pv.coverage > 0.95
            assert np.corrcoef(true[:240] - true[:240].mean(), pv.slope[:240])[0, 1] > 0.5
    assert 3.0 < b0["C"] / b0["A"] < 5.5


def _flat_preview(slope, b0=0.004, potholes=()):
    slope = np.asarray(slope, float)
    return RoadPreview(1.0, slope, np.ones(len(slope), bool), b0, 20.0, tuple(potholes), np.zeros((len(slope), 2)))


def _request(t=1000.0, **kw):
    req = {"schema": 1, "request_id": "r-1", "vehicle_id": "veh-1", "t_v2c": t, "x_hat": [0.004, -0.002, 0.05, 0.01],
           "sigma": (np.eye(4) * 1e-6).tolist(), "speed_mps": 15.0, "lat": LAT0, "lon": LON0, "heading_deg": 0.0,
           "mode_now": 2, "odometer_m": 500.0, "w_hat": [0.03, -0.01]}
    req.update(kw)
    return req


def test_decide_is_the_exact_cost_of_each_scenario(vehicle):
    """decide = the weighted mean, over delay and GPS scenarios, of (5.25)–(5.26) prediction under the
    mode in force followed by the exact cost (5.11)–(5.32) of each mode from there."""
    qc = QuarterCar.from_vehicle(vehicle)
    rng = np.random.default_rng(1)
    slope = 0.003 * np.sin(2 * np.pi * np.arange(400) / 9.0) + 0.001 * rng.standard_normal(400)
    from gateway.preview.index import PotholeAhead
    pot = PotholeAhead("c-1", "small_pothole_left", 80.0, 0.0, 0.6, 0.33, 0.035, 0.005)
    pv = _flat_preview(slope, potholes=[pot])
    cfg = ModeServiceConfig(horizon_s=10.0, downlink_s=0.05, delay_factors=(1.0, 3.0), gps_sigma_m=1.0)
    req = parse_request(_request())
    now = 1000.12
    dec = decide(req, pv, qc, vehicle.cg_to_left_m, now, cfg)
    mu_s, sig_s = quarter_state(req["x_hat"], req["sigma"], vehicle.cg_to_left_m, req["v1"], cfg.prior_sd)
    assert mu_s[2] == 0.004 and mu_s[3] == pytest.approx(0.05 + vehicle.cg_to_left_m * 0.01) and mu_s[1] == 0.03
    v, bw = 15.0, pv.b_w(15.0)
    ref = np.zeros(qc.damping.__len__())
    a = math.sqrt(3.0)
    for delay in (0.17, 0.27):
        for shift, w in ((0.0, 2 / 3), (-a, 1 / 6), (a, 1 / 6)):
            mu0, sig0 = predict_state(qc, 2, mu_s, sig_s, pv.rdot(v, 0.01, delay, shift), 0.01, bw)
            s0 = shift + v * delay
            jump = tuple(pothole_reset(qc, 0.33, 0.005, v, 0.035))
            prob = CostProblem(qc, 1e6, 1e3, 10.0, 0.01, pv.rdot(v, 0.01, 10.0, s0), bw, mu0, sig0,
                               (Pothole((80.0 - s0) / v, jump, 0.6),))
            ref += 0.5 * w * np.array([cost_exact(prob, m) for m in range(len(qc.damping))])
    assert dec.delays_s == pytest.approx((0.17, 0.27))
    assert np.allclose(dec.costs, ref, rtol=1e-12)
    assert dec.mode == int(np.argmin(ref))
    c = dec.command
    assert c["mode"] == dec.mode and c["request_id"] == "r-1" and c["vehicle_id"] == "veh-1"
    assert c["valid_until"] == pytest.approx(1000.0 + 0.27 + cfg.validity_s)
    assert c["valid_until"] - c["valid_from"] <= 5.0
    assert c["road_from_m"] == 500.0 and c["road_to_m"] > 500.0 + 15.0 * cfg.validity_s


def test_the_preview_changes_the_decision(vehicle):
    """Road content near the body mode favours the stiff modes; content between body and wheel hop the
    soft ones — which is why a preview is worth having."""
    qc = QuarterCar.from_vehicle(vehicle)
    cfg = ModeServiceConfig(gps_sigma_m=0.0)
    x = np.arange(300)
    picks = {}
    for name, wl in (("body", 15.0), ("mid", 4.5)):        # 1 Hz and 3.3 Hz at 15 m/s
        pv = _flat_preview(0.01 * np.sin(2 * np.pi * x / wl), b0=0.0)
        picks[name] = decide(parse_request(_request()), pv, qc, vehicle.cg_to_left_m, 1000.05, cfg).mode
    assert picks["body"] > picks["mid"]


def test_requests_that_cannot_be_answered(vehicle):
    qc = QuarterCar.from_vehicle(vehicle)
    cfg = ModeServiceConfig()
    pv = _flat_preview(np.zeros(200))
    with pytest.raises(ModeRequestError, match="stale"):
        decide(parse_request(_request()), pv, qc, 0.78, 1000.0 + 5.0, cfg)
    with pytest.raises(ModeRequestError, match="too slow"):
        decide(parse_request(_request(speed_mps=0.5)), pv, qc, 0.78, 1000.1, cfg)
    with pytest.raises(ModeRequestError, match="not a mode"):
        decide(parse_request(_request(mode_now=9)), pv, qc, 0.78, 1000.1, cfg)
    for bad, why in [({"x_hat": [0, 0, float("nan"), 0]}, "x_hat"), ({"sigma": [[1, 2]]}, "sigma"),
                     ({"heading_deg": None}, "heading_deg"), ({"lat": 91.0}, "lat"), ({"schema": 3}, "schema"),
                     ({"mode_now": True}, "mode_now"), ({"request_id": ""}, "request_id")]:
        with pytest.raises(ModeRequestError, match=why):
            parse_request(_request(**bad))
    assert preview_distance(cfg, 15.0, 0.1) > 15.0 * cfg.horizon_s


def test_the_error_covariance_sent_with_requests_is_what_the_jdp_achieves(vehicle):
    """The JDP's reported error sd (``jdp_error_sd``, sent in mode requests) against its actual error
    on simulated drives, per state: on a class-A road at most it (and more than 0.3 of it), on class
    C more than 0.8 of it and less than twice it. The error grows with the road's roughness; one
    figure is conservative on smooth roads and short by less than half on rough ones."""
    cfg = PipelineConfig()
    from onboard.estimation import make_estimator
    sd_cfg = np.sqrt(np.diag(make_estimator(vehicle, cfg.estimator, 0.01).covariance))
    for cls, seed in (("A", 12), ("C", 13)):
        sim = simulate_drive(DriveSpec(duration_s=30, speed_mps=12.0, road_class=cls, seed=seed, features=[],
                                       gps_outages=0), vehicle)
        res = replay_frames(drive_frames(sim), vehicle, cfg, make_tracker(vehicle, cfg), keep_traces=True)
        t, X = np.asarray(res.traces["t"]), np.asarray(res.traces["x"])
        T = sim.truth_traces
        truth = np.column_stack([np.interp(t, T["t"], T[k]) for k in ("q1", "q2", "zdot_front", "thetadot")])
        sel = t > t[0] + 5.0
        sd = (X[sel] - truth[sel]).std(axis=0)
        lo, hi = (0.3, 1.0) if cls == "A" else (0.8, 2.0)
        assert np.all(sd <= hi * sd_cfg) and np.all(sd > lo * sd_cfg), (cls, sd, sd_cfg)
