"""Simulated logs with anomalies of every label through the CLI and the pipeline; the Ford logs."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from onboard.config import PipelineConfig
from onboard.positioning import EARTH_R, GpsTrack
from onboard.replay_run import make_tracker, replay_file, replay_frames
from onboard.reports import ReportError, validate_report
from onboard.signalmap import load_signal_map
from onboard.vehicle import load_vehicle
from replay.logs import drive_frames
from replay.sim.drive import DriveSpec, simulate_drive
from replay.sim.road import Feature
from replay.sim.scoring import fmt, interval, score


def _features():
    x, out = 40.0, []
    for kind, side, L, h, extra in [
        ("large_pothole_left", "left", 1.0, -0.08, {}), ("large_pothole_right", "right", 1.0, -0.08, {}),
        ("small_pothole_left", "left", 0.4, -0.04, {}), ("small_pothole_right", "right", 0.4, -0.04, {}),
        ("speed_bump", "both", 0.5, 0.07, {}), ("road_joint", "both", 0.06, -0.02, {"step_m": 0.01}),
        ("manhole", "left", 0.7, -0.008, {"edge_m": 0.15}),
    ]:
        out.append(Feature(kind, x, L, side, h, extra))
        x += 45.0
    return out


@pytest.fixture(scope="module")
def every_label_drive(vehicle):
    spec = DriveSpec(duration_s=36.0, speed_mps=10.0, road_class="A", features=_features(), seed=21,
                     accel_bias_mps2=0.15, roll_bias_rps=0.004, gps_outages=0)
    return simulate_drive(spec, vehicle)


def test_every_label_detected_and_labelled(vehicle, every_label_drive):
    cfg = PipelineConfig()
    res = replay_frames(drive_frames(every_label_drive), vehicle, cfg, make_tracker(vehicle, cfg))
    reps = [r.to_dict() for r in res.reports]
    sc = score(every_label_drive.truth_features, reps)
    assert sc["n_true"] == 6
    assert sc["tp"] >= 5 and sc["fp"] <= 1
    assert sc["correct"] >= sc["tp"] - 1
    assert np.median(sc["errs"]) < 4.0
    for r in reps:
        validate_report(r)
    assert len({r["report_id"] for r in reps}) == len(reps)
    # per-anomaly outcome, as the benchmark's recall-by-speed plot uses it
    assert len(sc["matched"]) == 6 and sum(found for _, _, found in sc["matched"]) == sc["tp"]
    assert {k for k, _, _ in sc["matched"]} == {f["kind"] for f in every_label_drive.truth_features if f["anomaly"]}


def test_benchmark_rows_carry_the_suite_size_uncertainty(vehicle, every_label_drive):
    # 126 of 190: the interval holds the estimate, is about ±0.07 wide and leaves 0.85 out
    lo, hi = interval(126, 190)
    assert lo < 126 / 190 < hi and 0.12 < hi - lo < 0.15 and hi < 0.85
    lo4, hi4 = interval(4 * 126, 4 * 190)          # four times the suite: half as wide
    assert abs((hi4 - lo4) - (hi - lo) / 2) < 0.01
    assert interval(0, 0) == (0.0, 1.0) and interval(0, 5)[0] == 0.0 and interval(5, 5)[1] == 1.0
    cfg = PipelineConfig()
    res = replay_frames(drive_frames(every_label_drive), vehicle, cfg, make_tracker(vehicle, cfg))
    sc = score(every_label_drive.truth_features, [r.to_dict() for r in res.reports])
    row = fmt("jdp", sc)
    rl, rh = interval(sc["tp"], sc["n_true"])
    assert f"recall {sc['tp'] / 6:.3f} [{rl:.2f}, {rh:.2f}]" in row and "median loc err" in row
    assert "speed_bump=" in row and f"({sc['per_class']['speed_bump'][0]}/1)" in row
    assert "median loc err" not in fmt("offline", {k: sc[k] for k in ("tp", "fp", "n_true", "correct", "per_class")})


def test_recall_by_speed_plot(tmp_path):
    from onboard.plotting import plot_recall_by_speed
    png = tmp_path / "r.png"
    plot_recall_by_speed(png, [("small_pothole_left", 6.0, True), ("small_pothole_left", 18.0, False),
                               ("speed_bump", 10.0, True)])
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_replay_writes_contract_reports(tmp_path, vehicle, every_label_drive):
    from replay.logs import write_log
    log = tmp_path / "drive.log"
    write_log(drive_frames(every_label_drive), log)
    out, rough, png = tmp_path / "r.jsonl", tmp_path / "rough.jsonl", tmp_path / "t.png"
    cp = subprocess.run([sys.executable, "-m", "onboard.cli", "onboard", "replay", str(log), "--reports-out", str(out),
                         "--roughness-out", str(rough), "--estimator", "kf", "--vehicle-id", "veh-test",
                         "--plot", str(png)], capture_output=True, text=True, timeout=300)
    assert cp.returncode == 0, cp.stderr
    summary = json.loads(cp.stdout)
    assert summary["estimator"] == "kf" and summary["frames"] > 10000
    lines = out.read_text().splitlines()
    assert len(lines) == summary["reports"]
    for line in lines:
        rep = validate_report(json.loads(line))
        assert rep["vehicle_id"] == "veh-test"
    segs = [json.loads(x) for x in rough.read_text().splitlines()]
    assert segs and all(s["ri"] > 0 for s in segs)
    assert png.stat().st_size > 10_000


def test_cli_bad_input_is_a_clear_error(tmp_path):
    bad = tmp_path / "v.toml"
    bad.write_text('name = "x"\n')
    cp = subprocess.run([sys.executable, "-m", "onboard.cli", "onboard", "replay", str(tmp_path / "none.log"),
                         "--vehicle", str(bad)], capture_output=True, text=True)
    assert cp.returncode == 2 and "body: missing table" in cp.stderr
    cp = subprocess.run([sys.executable, "-m", "onboard.cli", "onboard", "replay", str(tmp_path / "none.log")],
                        capture_output=True, text=True)
    assert cp.returncode == 2 and "not found" in cp.stderr


def test_cli_makes_a_town_log_with_a_tunnel_and_replays_it(tmp_path):
    """``v2c2v sim drive --urban --gps-outages 1 --gps-outage-s 40,40``: a town log with GPS lost for
    40 s; replayed, the reports inside the outage are placed by the yaw bridge across it.  Bad outage
    settings and a town drive at one constant speed are clear errors."""
    log = tmp_path / "town.log"
    cmd = [sys.executable, "-m", "onboard.cli", "sim", "drive", "--out", str(log), "--duration", "90", "--seed", "7",
           "--urban", "--gps-outages", "1", "--gps-outage-s", "40,40"]
    cp = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert cp.returncode == 0, cp.stderr
    out = tmp_path / "r.jsonl"
    cp = subprocess.run([sys.executable, "-m", "onboard.cli", "onboard", "replay", str(log), "--reports-out", str(out)],
                        capture_output=True, text=True, timeout=300)
    assert cp.returncode == 0, cp.stderr
    methods = [json.loads(x)["position_method"] for x in out.read_text().splitlines()]
    assert "yaw_bridge" in methods and not {"dead_reckoning", "yaw_dead_reckoning"} & set(methods)
    assert json.loads(cp.stdout)["reports_by_position"] == {m: methods.count(m) for m in sorted(set(methods))}
    for bad, why in ((["--gps-outage-s", "40,30"], "LO <= HI"), (["--gps-outages", "-1"], "0 or more"),
                     (["--speed", "10"], "speed range")):
        cp = subprocess.run(cmd[:-4] + bad, capture_output=True, text=True, timeout=120)
        assert cp.returncode == 2 and why in cp.stderr, (bad, cp.stderr)


def test_report_validation_refuses_bad_reports():
    good = {"schema": 1, "report_id": "a", "vehicle_id": "v", "time": 1.7e9, "lat": 42.0, "lon": -83.0,
            "label": "speed_bump", "speed_mps": 8.0, "peak_left_mps": 0.1, "peak_right_mps": 0.2, "extra": 1}
    assert validate_report(dict(good)) == good
    for key, val in [("lat", 91.0), ("lon", -181.0), ("label", "crater"), ("time", 100.0), ("speed_mps", "fast"),
                     ("peak_left_mps", float("nan"))]:
        with pytest.raises(ReportError):
            validate_report({**good, key: val})
    with pytest.raises(ReportError, match="missing"):
        validate_report({k: v for k, v in good.items() if k != "report_id"})
    with pytest.raises(ReportError, match="ahead"):
        validate_report({**good, "time": 2e9}, now=1.7e9)


def test_gps_outage_is_bridged_by_odometer():
    tr = GpsTrack()
    lat0, lon0 = 42.3, -83.2
    for s in np.arange(0, 200, 1.0):
        if 80 <= s <= 140:
            continue   # outage
        tr.add_fix(s, lat0 + s / 111_000.0, lon0)
    p = tr.position(110.0)
    assert p.method == "bridge" and abs(p.lat - (lat0 + 110 / 111_000)) * 111_000 < 0.5
    p = tr.position(260.0)
    assert p.method == "dead_reckoning" and abs(p.lat - (lat0 + 260 / 111_000)) * 111_000 < 1.0
    assert GpsTrack().position(5.0) is None


def test_gps_outage_on_a_bend_is_bridged_along_the_bend():
    """A 250 m outage on a 400 m-radius bend: the chord between its ends misses the road by 20 m in
    the middle; the bridge follows the bend (ends' directions from the fixes on either side)."""
    R, lat0, lon0 = 400.0, 42.3, -83.2
    m_lat = np.radians(1.0) * EARTH_R                     # the track's own local plane
    m_lon = m_lat * np.cos(np.radians(lat0))

    def on_bend(s):         # east/north of odometer s along the bend, heading north at s = 0
        a = s / R
        return R * (1 - np.cos(a)), R * np.sin(a)

    rng = np.random.default_rng(3)
    for noise in (0.0, 0.5):
        tr = GpsTrack()
        for s in np.arange(0.0, 500.0, 2.0):
            if 100.0 < s < 350.0:
                continue   # outage
            e, n = on_bend(s)
            e, n = e + noise * rng.normal(), n + noise * rng.normal()
            tr.add_fix(s, lat0 + n / m_lat, lon0 + e / m_lon)
        for s in (150.0, 225.0, 300.0):
            p = tr.position(s)
            e, n = on_bend(s)
            err = np.hypot((p.lon - lon0) * m_lon - e, (p.lat - lat0) * m_lat - n)
            assert p.method == "bridge" and err < (0.5 if noise == 0 else 1.5), (s, noise, err)
            assert abs((p.heading_deg - np.degrees(s / R) + 180) % 360 - 180) < 2.0
    chord_mid = np.hypot(*np.subtract(np.add(on_bend(100.0), on_bend(350.0)) / 2, on_bend(225.0)))
    assert chord_mid > 19.0      # what a straight bridge would miss by


FORD_LOGS = ["acc_on_going_at_50km_per_hour.candump", "acc_on_speed_changing_from_30km_to_80km_per_hour.candump",
             "lkas-long.candump"]


@pytest.mark.parametrize("name", FORD_LOGS)
def test_ford_logs_replay_through_the_signal_map(shared_data, name):
    """Real 2017 Ford Fusion logs (autti/abraham) with opendbc's DBC: no crash, no anomaly storm."""
    from dbc import MAPS_DIR
    from onboard.vehicle import default_vehicle_path
    ford = shared_data / "ford-fusion-2017"
    vehicle = load_vehicle(default_vehicle_path().parent / "ford-fusion-2017.toml")
    res = replay_file(ford / name, vehicle, PipelineConfig(), dbc_path=ford / "ford_lincoln_base_pt.dbc",
                      signal_map=load_signal_map(MAPS_DIR / "ford-fusion-2017.toml"))
    s = res.summary()
    assert s["frames"] > 10_000 and s["decode_errors"] == 0
    assert res.pipeline.active_ticks > 0.8 * res.pipeline.ticks
    # no GPS in these logs: detections cannot be located, and a smooth highway gives few of them
    assert s["reports"] == 0
    assert res.pipeline.detections <= max(3, res.duration_s / 10)
    assert s["roughness_segments"] >= 1 or res.duration_s < 10
