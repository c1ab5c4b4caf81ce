"""The cloud's map in the car: reading a cluster snapshot, placing a candidate on it, and the learned
decision's lower threshold at a confirmed anomaly (onboard/detection/known.py, onboard/known_map.py)."""
from __future__ import annotations

import dataclasses
import json
import logging
import math
import subprocess
import sys
import uuid
from pathlib import Path

import pytest

from onboard.cli import main
from onboard.config import PipelineConfig, parse_config
from onboard.detection.known import EARTH_R, KnownAnomalies, KnownAnomaly
from onboard.errors import ConfigError
from onboard.known_map import load_cluster_map, parse_cluster_map
from onboard.pipeline import OnboardPipeline
from onboard.replay_run import make_tracker, replay_frames
from onboard.reports import validate_report
from onboard.vehicle import load_vehicle
from replay.logs import drive_frames, write_log
from replay.sim.drive import DriveSpec, simulate_drive
from replay.sim.scoring import score

LAT0, LON0 = 42.3, -83.2


def north(lat: float, metres: float) -> float:
    return lat + math.degrees(metres / EARTH_R)


def east(lat: float, lon: float, metres: float) -> float:
    return lon + math.degrees(metres / (EARTH_R * math.cos(math.radians(lat))))


def feature(lat: float, lon: float, kind: str = "main", cid: str = "c-000001", label: str = "small_pothole_left"):
    return {"type": "Feature", "geometry": {"type": "Point", "coordinates": [lon, lat]},
            "properties": {"cluster_id": cid, "kind": kind, "weight": 12.0, "created": 1765497600.0,
                           "label": label, "cov_deg2": [[1e-10, 0.0], [0.0, 1e-10]], "report_count": 12}}


def test_distances_to_the_known_anomalies_are_metres_on_the_ground():
    m = KnownAnomalies([KnownAnomaly("a", LAT0, LON0), KnownAnomaly("b", north(LAT0, 100.0), east(LAT0, LON0, 30.0))])
    hit, d = m.nearest(north(LAT0, 5.0), LON0)
    assert hit.cluster_id == "a" and d == pytest.approx(5.0, abs=0.01)
    hit, d = m.nearest(north(LAT0, 96.0), east(LAT0, LON0, 33.0))
    assert hit.cluster_id == "b" and d == pytest.approx(5.0, abs=0.02)
    assert m.within(north(LAT0, 7.9), LON0, 8.0).cluster_id == "a"
    assert m.within(north(LAT0, 8.1), LON0, 8.0) is None
    assert KnownAnomalies([]).nearest(LAT0, LON0) is None and KnownAnomalies([]).within(LAT0, LON0, 8.0) is None
    with pytest.raises(ValueError, match="not a place"):
        KnownAnomalies([KnownAnomaly("x", float("nan"), LON0)])


def haversine_m(lat1: float, lon1: float, lat2: float, lon2: float) -> float:
    p1, p2, dl = math.radians(lat1), math.radians(lat2), math.radians(lon2 - lon1)
    a = math.sin((p2 - p1) / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    return 2 * EARTH_R * math.asin(math.sqrt(a))


@pytest.mark.parametrize("lat,lon", [(45.3, -83.2), (64.1, -21.9), (-33.9, 151.2), (10.0, 179.99995)])
def test_a_map_that_spans_a_region_measures_metres_right_at_each_cluster(lat, lon):
    """Clusters hundreds of kilometres from the map's first one, and one beside the antimeridian."""
    m = KnownAnomalies([KnownAnomaly("first", LAT0, LON0), KnownAnomaly("far", lat, lon)])
    q = (north(lat, 3.0), east(lat, lon, 6.0))
    hit, d = m.nearest(*q)
    assert hit.cluster_id == "far" and d == pytest.approx(haversine_m(lat, lon, *q), abs=0.005)
    assert d == pytest.approx(math.hypot(3.0, 6.0), abs=0.01)


def test_a_cluster_snapshot_gives_its_main_clusters_and_skips_the_rest_with_reasons(caplog):
    snap = {"type": "FeatureCollection", "features": [
        feature(LAT0, LON0, cid="c-1"), feature(LAT0, LON0, kind="outlier", cid="c-2"),
        feature(95.0, LON0, cid="c-3"), {"type": "Feature", "geometry": {"type": "LineString"}, "properties": {}},
        feature(LAT0, LON0, kind="sometimes", cid="c-4"), "not a feature",
        {**feature(LAT0, LON0), "properties": {**feature(LAT0, LON0)["properties"], "cluster_id": ""}}]}
    with caplog.at_level(logging.WARNING, logger="onboard"):
        got = parse_cluster_map(snap, "snap.geojson")
    assert [a.cluster_id for a in got.known.anomalies] == ["c-1"] and got.known.anomalies[0].label == "small_pothole_left"
    assert got.outliers == 1 and got.broken == 5
    for reason in ("out of range", "not a Point", "kind: must be", "not a GeoJSON Feature", "cluster_id"):
        assert reason in caplog.text
    with pytest.raises(ConfigError, match="FeatureCollection"):
        parse_cluster_map({"type": "Feature"}, "x")
    with pytest.raises(ConfigError, match="FeatureCollection"):
        parse_cluster_map([], "x")


def test_a_broken_map_file_is_refused_with_its_name(tmp_path):
    bad = tmp_path / "map.geojson"
    bad.write_text('{"type": "FeatureCollection", "features": [')
    with pytest.raises(ConfigError, match="map.geojson.*not JSON"):
        load_cluster_map(bad)
    with pytest.raises(ConfigError, match="cannot read"):
        load_cluster_map(tmp_path / "missing.geojson")
    good = tmp_path / "good.geojson"
    good.write_text(json.dumps({"type": "FeatureCollection", "features": [feature(LAT0, LON0)]}))
    assert len(load_cluster_map(good).known) == 1


@pytest.mark.parametrize("table,match", [({"known_threshold": 1.0}, "known_threshold"),
                                         ({"known_threshold": -0.1}, "known_threshold"),
                                         ({"known_radius_m": 0.0}, "known_radius_m"),
                                         ({"known_radius_m": "8"}, "known_radius_m")])
def test_bad_map_settings_are_refused(table, match):
    with pytest.raises(ConfigError, match=match):
        parse_config({"detector": table})


@pytest.fixture(scope="module")
def drive():
    """A class-C drive (small potholes the model is least sure of) and its replay without a map."""
    v, cfg = load_vehicle(), PipelineConfig()
    r = simulate_drive(DriveSpec(duration_s=60.0, seed=7, road_class="C", speed_range_mps=(15, 25)), v, v)
    frames = drive_frames(r)
    plain = replay_frames(frames, v, cfg, make_tracker(v, cfg))
    return v, cfg, r, frames, plain


def with_map(drive, known: KnownAnomalies, **detector):
    v, cfg, _, frames, _ = drive
    c = dataclasses.replace(cfg, detector=dataclasses.replace(cfg.detector, **detector))
    pipe = OnboardPipeline(v, c)
    assert pipe.set_known_anomalies(known)
    return replay_frames(frames, v, c, make_tracker(v, c), pipeline=pipe), pipe


def test_a_map_of_the_true_anomalies_finds_more_of_them_and_reports_nothing_else(drive):
    v, cfg, r, frames, plain = drive
    truth = [f for f in r.truth_features if f["anomaly"] and f["time"] is not None]
    known = KnownAnomalies([KnownAnomaly(f"c-{k}", f["lat"], f["lon"]) for k, f in enumerate(truth)])
    got, pipe = with_map(drive, known, known_threshold=0.05)
    before, after = score(r.truth_features, [x.to_dict() for x in plain.reports]), \
        score(r.truth_features, [x.to_dict() for x in got.reports])
    assert before["tp"] < before["n_true"], "the drive should leave anomalies unfound without the map"
    assert after["tp"] > before["tp"] and after["fp"] <= before["fp"]
    assert got.pipeline.known_accepted == pipe.detector.stats.known_accepted > 0
    assert got.summary()["accepted_near_known_anomalies"] == got.pipeline.known_accepted
    # every report the map did not need is still there, at the same time
    assert {round(x.time, 3) for x in plain.reports} <= {round(x.time, 3) for x in got.reports}
    # the ones it did need say at which cluster (an extra field: the cloud can tell them apart)
    helped = [x.to_dict() for x in got.reports if x.known_cluster is not None]
    plain_times = {round(x.time, 3) for x in plain.reports}
    assert 0 < len(helped) <= got.pipeline.known_accepted
    # one known anomaly helps one report: two weak candidates a few metres apart that it lowered the
    # threshold for are one anomaly, reported once (the likelier)
    assert len({h["known_cluster"] for h in helped}) == len(helped)
    ids = {a.cluster_id for a in known.anomalies}
    assert all(h["known_cluster"] in ids and round(h["time"], 3) not in plain_times for h in helped)
    assert all("known_cluster" not in x.to_dict() for x in plain.reports)
    assert all(validate_report(h)["known_cluster"] == h["known_cluster"] for h in helped)


@pytest.mark.parametrize("seed", [12, 14])
def test_an_anomaly_reported_on_its_own_is_not_reported_again_at_its_cluster(seed):
    """One known anomaly, one report, whichever candidate comes first: a weak candidate the map would
    accept a few metres after (or before) a report that passed on its own, at the same cluster, joins
    it instead of being a second report. On these class-C drives the map of the true anomalies made
    such duplicates before (false reports at a true cluster: benchmarks/cloud_map.py)."""
    v, cfg = load_vehicle(), PipelineConfig()
    r = simulate_drive(DriveSpec(duration_s=60.0, seed=seed, road_class="C", speed_range_mps=(15, 25)), v, v)
    frames = drive_frames(r)
    plain = replay_frames(frames, v, cfg, make_tracker(v, cfg))
    truth = [f for f in r.truth_features if f["anomaly"] and f["time"] is not None]
    known = KnownAnomalies([KnownAnomaly(f"c-{k}", f["lat"], f["lon"]) for k, f in enumerate(truth)])
    got, pipe = with_map((v, cfg, r, frames, plain), known, known_threshold=0.05)
    reps = [x.to_dict() for x in got.reports]
    at = [known.within(x["lat"], x["lon"], cfg.detector.known_radius_m) for x in reps]
    clusters = [a.cluster_id for a in at if a is not None]
    helped = [x["known_cluster"] for x in reps if x.get("known_cluster") is not None]
    assert helped, "the map should help some report on this drive"
    assert all(clusters.count(c) == 1 for c in helped)
    before, after = score(r.truth_features, [x.to_dict() for x in plain.reports]), score(r.truth_features, reps)
    assert after["tp"] > before["tp"] and after["fp"] <= before["fp"]


def test_a_map_elsewhere_changes_no_report(drive):
    v, cfg, r, frames, plain = drive
    truth = [f for f in r.truth_features if f["anomaly"] and f["time"] is not None]
    # the same anomalies 30 m to the east of the road: near no candidate
    known = KnownAnomalies([KnownAnomaly(f"c-{k}", f["lat"], east(f["lat"], f["lon"], 30.0))
                            for k, f in enumerate(truth)])
    got, pipe = with_map(drive, known, known_threshold=0.05)
    assert [x.to_dict() for x in got.reports] == [x.to_dict() for x in plain.reports]
    assert pipe.detector.stats.known_accepted == 0


def test_the_map_is_not_used_by_the_thresholds_decision_or_with_known_threshold_0(drive, caplog):
    v, cfg, *_ = drive
    known = KnownAnomalies([KnownAnomaly("c-1", LAT0, LON0)])
    thr = dataclasses.replace(cfg, detector=dataclasses.replace(cfg.detector, decision="thresholds"))
    with caplog.at_level(logging.WARNING, logger="onboard"):
        assert not OnboardPipeline(v, thr).set_known_anomalies(known)
    assert "not used" in caplog.text
    off = dataclasses.replace(cfg, detector=dataclasses.replace(cfg.detector, known_threshold=0.0))
    pipe = OnboardPipeline(v, off)
    assert not pipe.set_known_anomalies(known) and pipe.detector.known_threshold_at is None
    pipe = OnboardPipeline(v, cfg)
    assert pipe.set_known_anomalies(known) and pipe.detector.known_threshold_at is not None
    assert not pipe.set_known_anomalies(None) and pipe.detector.known_threshold_at is None


def test_replay_cli_reads_the_map_and_refuses_a_broken_one(drive, tmp_path):
    v, cfg, r, frames, plain = drive
    log_path = tmp_path / "drive.log"
    write_log(frames, log_path)
    truth = [f for f in r.truth_features if f["anomaly"] and f["time"] is not None]
    snap = tmp_path / "clusters.geojson"
    snap.write_text(json.dumps({"type": "FeatureCollection",
                                "features": [feature(f["lat"], f["lon"], cid=f"c-{k}") for k, f in enumerate(truth)]}))
    conf = tmp_path / "pipeline.toml"
    conf.write_text("[detector]\nknown_threshold = 0.05\n")
    cmd = [sys.executable, "-m", "onboard.cli", "onboard", "replay", str(log_path), "--known-clusters", str(snap),
           "--config", str(conf), "--reports-out", str(tmp_path / "r.jsonl")]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout[out.stdout.index("{"):])
    # the same as the map given in the process (a log of the drive, not its frames: the same figures)
    ref, _ = with_map(drive, parse_cluster_map(json.loads(snap.read_text()), "snap").known, known_threshold=0.05)
    assert summary["accepted_near_known_anomalies"] == ref.pipeline.known_accepted > 0
    assert summary["reports"] == len(ref.reports) > len(plain.reports)
    snap.write_text("{not json")
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert out.returncode != 0 and "clusters.geojson" in out.stderr and "not JSON" in out.stderr
    assert "Traceback" not in out.stderr


def test_the_same_road_driven_again_keeps_its_features_and_route():
    v = load_vehicle()
    a = simulate_drive(DriveSpec(duration_s=40.0, seed=1, road_seed=77), v, v)
    b = simulate_drive(DriveSpec(duration_s=40.0, seed=2, road_seed=77), v, v)
    c = simulate_drive(DriveSpec(duration_s=40.0, seed=1, road_seed=78), v, v)
    key = lambda r: [(f["kind"], round(f["x_m"], 6), round(f["lat"], 9), round(f["lon"], 9)) for f in r.truth_features]
    assert key(a) == key(b) and key(a) != key(c)
    assert not (a.signals["VehicleSpeed"] == b.signals["VehicleSpeed"]).all()    # another drive over it
    assert (a.road.left[:100_000] == b.road.left[:100_000]).all()
    # without a road seed the road is the drive's own
    d = simulate_drive(DriveSpec(duration_s=40.0, seed=2), v, v)
    assert key(d) != key(b)


def test_the_live_runtime_takes_the_map_and_refuses_a_broken_one(tmp_path, caplog, capsys):
    snap = tmp_path / "clusters.geojson"
    snap.write_text(json.dumps({"type": "FeatureCollection", "features": [feature(LAT0, LON0, cid="c-1")]}))
    ch = f"known-{uuid.uuid4().hex[:8]}"
    args = ["onboard", "run", "--interface", "virtual", "--channel", ch, "--duration", "0.5", "--known-clusters"]
    with caplog.at_level(logging.INFO, logger="onboard"):
        assert main(args + [str(snap)]) == 0
    assert "the cloud's map: 1 confirmed anomalies" in caplog.text
    summary = json.loads(capsys.readouterr().out)
    assert summary["pipeline"]["known_accepted"] == 0
    snap.write_text('{"type": "FeatureCollection"')
    caplog.clear()
    assert main(args + [str(snap)]) == 2
    assert "clusters.geojson: the cluster map is not JSON" in caplog.text


def test_the_car_fetches_the_map_from_the_cloud_service(drive, tmp_path):
    """`v2c2v gateway serve` over a store of reports, and `onboard replay --known-clusters URL` against it:
    the car takes the main clusters GET /clusters serves; an unreachable URL is a clear error."""
    from gateway.clustering.service import ClusterService, MapSink
    from gateway.store import SqliteReportStore
    from replay.sim.report_streams import thesis_4_4
    from tests.mqtt_broker import free_port
    from tests.waiting import wait_until

    v, cfg, r, frames, plain = drive
    db = tmp_path / "r.db"
    reps, _, _ = thesis_4_4(0)
    store = SqliteReportStore(str(db))
    sink = MapSink(store, ClusterService())
    for i in range(0, len(reps), 100):
        sink.put_many(reps[i:i + 100], 0.0)
    log_path = tmp_path / "drive.log"
    write_log(frames, log_path)
    port = free_port()
    serve = subprocess.Popen([sys.executable, "-m", "onboard.cli", "gateway", "serve", "--store", f"sqlite:///{db}",
                              "--port", str(port)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    url = f"http://127.0.0.1:{port}/clusters"
    try:
        import urllib.request

        def up() -> bool:
            try:
                return urllib.request.urlopen(f"http://127.0.0.1:{port}/health", timeout=1).status == 200
            except OSError:
                return False
        assert wait_until(up, timeout=60), "gateway serve did not come up"
        served = json.loads(urllib.request.urlopen(url, timeout=5).read())
        n_main = sum(f["properties"]["kind"] == "main" for f in served["features"])
        assert n_main > 0
        out = subprocess.run([sys.executable, "-m", "onboard.cli", "onboard", "replay", str(log_path),
                              "--known-clusters", url], capture_output=True, text=True, timeout=300)
        assert out.returncode == 0, out.stderr
        assert f"{url}: {n_main} main clusters" in out.stderr
        summary = json.loads(out.stdout[out.stdout.index("{"):])
        # the thesis's clusters are far from this drive: the map is taken, and changes nothing here
        assert summary["reports"] == len(plain.reports) and summary["accepted_near_known_anomalies"] == 0
    finally:
        serve.terminate()
        serve.wait(timeout=30)
    out = subprocess.run([sys.executable, "-m", "onboard.cli", "onboard", "replay", str(log_path),
                          "--known-clusters", url], capture_output=True, text=True, timeout=300)
    assert out.returncode == 2 and f"{url}: cannot fetch the cluster map" in out.stderr
    assert "Traceback" not in out.stderr


@pytest.fixture
def map_server(tmp_path):
    """A real HTTP server (the standard library's) serving tmp_path on a free loopback port."""
    import functools
    import threading
    from http.server import SimpleHTTPRequestHandler, ThreadingHTTPServer

    served: list[str] = []           # the paths it has answered, in order

    class Quiet(SimpleHTTPRequestHandler):
        def log_message(self, *a):   # noqa: ARG002
            pass

        def do_GET(self):
            super().do_GET()
            served.append(self.path)
    srv = ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(Quiet, directory=str(tmp_path)))
    srv.served = served
    th = threading.Thread(target=srv.serve_forever, daemon=True)
    th.start()
    yield srv, f"http://127.0.0.1:{srv.server_address[1]}"
    srv.shutdown()
    srv.server_close()


def write_map(path: Path, n: int) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({"type": "FeatureCollection",
                               "features": [feature(north(LAT0, 50.0 * k), LON0, cid=f"c-{k}") for k in range(n)]}))
    tmp.replace(path)


def test_the_refresher_hands_the_newest_map_over_and_keeps_the_old_one_when_a_fetch_fails(map_server, tmp_path,
                                                                                           caplog):
    from onboard.known_refresh import MapRefresher
    from tests.waiting import wait_until
    srv, base = map_server
    write_map(tmp_path / "clusters.geojson", 1)
    ref = MapRefresher(f"{base}/clusters.geojson", period_s=0.1)
    assert ref.fetch_once() and len(ref.take()) == 1 and ref.take() is None
    pipe = OnboardPipeline(load_vehicle(), PipelineConfig())
    ref.start()
    try:
        write_map(tmp_path / "clusters.geojson", 3)
        assert wait_until(lambda: ref.apply_pending(pipe) and len(pipe.known) == 3, timeout=10)
        assert pipe.detector.known_threshold_at is not None
        write_map(tmp_path / "clusters.geojson", 0)          # the cloud has no main cluster left here
        assert wait_until(lambda: ref.apply_pending(pipe) and len(pipe.known) == 0, timeout=10)
        assert pipe.detector.known_threshold_at is None
        write_map(tmp_path / "clusters.geojson", 2)
        assert wait_until(lambda: ref.apply_pending(pipe) and len(pipe.known) == 2, timeout=10)
        with caplog.at_level(logging.WARNING, logger="onboard"):
            (tmp_path / "clusters.geojson").unlink()          # HTTP 404 from now on
            failed = ref.stats.failed
            assert wait_until(lambda: ref.stats.failed > failed + 1, timeout=10)
        assert not ref.apply_pending(pipe) and len(pipe.known) == 2     # the map in use is kept
        assert "HTTP 404" in caplog.text and "kept" in caplog.text
    finally:
        ref.stop()
    assert ref.stats.applied >= 3


def test_the_live_runtime_refreshes_the_map_as_it_runs(map_server, tmp_path, capsys, caplog):
    import threading
    srv, base = map_server
    url = f"{base}/clusters.geojson"
    write_map(tmp_path / "clusters.geojson", 1)

    def grow_after_the_first_fetch():       # not on a timer: a busy machine starts the runtime late
        import time
        deadline = time.monotonic() + 60.0
        while not srv.served and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(0.1)
        write_map(tmp_path / "clusters.geojson", 4)
    later = threading.Thread(target=grow_after_the_first_fetch, daemon=True)
    later.start()
    ch = f"known-{uuid.uuid4().hex[:8]}"
    with caplog.at_level(logging.INFO, logger="onboard"):
        rc = main(["onboard", "run", "--interface", "virtual", "--channel", ch, "--duration", "2.0",
                   "--known-clusters", url, "--known-refresh-s", "0.3"])
    later.join(timeout=60.0)
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["known_map"]["fetched"] >= 2 and summary["known_map"]["applied"] >= 2
    assert "the cloud's map: 1 confirmed anomalies" in caplog.text
    assert "the cloud's map: 4 confirmed anomalies" in caplog.text
    caplog.clear()
    assert main(["onboard", "run", "--interface", "virtual", "--channel", ch, "--duration", "0.2",
                 "--known-refresh-s", "1"]) == 2
    assert "--known-refresh-s needs --known-clusters" in caplog.text
    assert main(["onboard", "run", "--interface", "virtual", "--channel", ch, "--duration", "0.2",
                 "--known-clusters", url, "--known-refresh-s", "0"]) == 2
    assert "must be > 0" in caplog.text


def test_a_map_cut_off_mid_transfer_is_a_clear_error(tmp_path):
    """A server that promises more bytes than it sends: refused as cut off, not read as broken JSON."""
    import socket
    import threading
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)

    def serve():
        con, _ = srv.accept()
        con.recv(4096)
        con.sendall(b"HTTP/1.1 200 OK\r\nContent-Type: application/json\r\nContent-Length: 1000\r\n\r\n{\"type\":")
        con.close()
    th = threading.Thread(target=serve, daemon=True)
    th.start()
    url = f"http://127.0.0.1:{srv.getsockname()[1]}/clusters"
    with pytest.raises(ConfigError, match="cannot fetch the cluster map: cut off after 8 of 1000 bytes"):
        load_cluster_map(url, timeout_s=5)
    th.join(timeout=5)
    srv.close()


def test_a_car_starts_without_the_cloud_and_on_the_map_it_cached(map_server, tmp_path, capsys, caplog):
    """Ignition is often where there is no network: a map URL that cannot be fetched at start must not
    stop the car. It starts on the map the last good fetch cached (`--known-cache`), or without one,
    and a refresher brings the map in once the cloud answers."""
    from tests.mqtt_broker import free_port
    srv, base = map_server
    ch = f"known-{uuid.uuid4().hex[:8]}"
    run = ["onboard", "run", "--interface", "virtual", "--channel", ch, "--duration", "0.3"]
    dead = f"http://127.0.0.1:{free_port()}/clusters"
    cache = tmp_path / "cache" / "map.geojson"
    cache.parent.mkdir()
    with caplog.at_level(logging.INFO, logger="onboard"):
        assert main(run + ["--known-clusters", dead, "--known-cache", str(cache)]) == 0
    assert "could not be fetched at start" in caplog.text and "starting without the cloud's map" in caplog.text
    assert not cache.exists()
    capsys.readouterr()
    # the cloud answers: the map is taken and cached, byte for byte
    write_map(tmp_path / "clusters.geojson", 3)
    url = f"{base}/clusters.geojson"
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="onboard"):
        assert main(run + ["--known-clusters", url, "--known-cache", str(cache)]) == 0
    assert "the cloud's map: 3 confirmed anomalies" in caplog.text
    assert cache.read_bytes() == (tmp_path / "clusters.geojson").read_bytes()
    assert not (cache.parent / "map.geojson.tmp").exists()
    capsys.readouterr()
    # the cloud is gone again (404): the car starts on the cached map
    (tmp_path / "clusters.geojson").unlink()
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="onboard"):
        assert main(run + ["--known-clusters", url, "--known-cache", str(cache)]) == 0
    assert "HTTP 404" in caplog.text and "starting on the cloud's map cached at" in caplog.text
    assert "the cloud's map: 3 confirmed anomalies" in caplog.text
    capsys.readouterr()
    # with a refresher the start does not wait: the cache first, then the cloud's newer map
    write_map(tmp_path / "clusters.geojson", 5)
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="onboard"):
        assert main(["onboard", "run", "--interface", "virtual", "--channel", ch, "--duration", "1.0",
                     "--known-clusters", url, "--known-cache", str(cache), "--known-refresh-s", "30"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert "until the first fetch" in caplog.text
    assert caplog.text.index("3 confirmed anomalies") < caplog.text.index("5 confirmed anomalies")
    assert summary["known_map"]["fetched"] == 1 and summary["known_map"]["cached"] == 1
    assert json.loads(cache.read_text())["features"].__len__() == 5
    # a broken cache is not used, and says so
    cache.write_text('{"type": "Feature')
    (tmp_path / "clusters.geojson").unlink()
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="onboard"):
        assert main(run + ["--known-clusters", url, "--known-cache", str(cache)]) == 0
    assert "the cached map is not usable" in caplog.text and "starting without the cloud's map" in caplog.text
    capsys.readouterr()


def test_a_map_file_stays_configuration(tmp_path, caplog):
    """A file source is not the network: a missing one is refused, and it needs no cache."""
    ch = f"known-{uuid.uuid4().hex[:8]}"
    run = ["onboard", "run", "--interface", "virtual", "--channel", ch, "--duration", "0.2"]
    with caplog.at_level(logging.INFO, logger="onboard"):
        assert main(run + ["--known-clusters", str(tmp_path / "nope.geojson")]) == 2
    assert "nope.geojson: cannot read the cluster map" in caplog.text
    snap = tmp_path / "c.geojson"
    write_map(snap, 1)
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="onboard"):
        assert main(run + ["--known-clusters", str(snap), "--known-cache", str(tmp_path / "x")]) == 2
        assert main(run + ["--known-cache", str(tmp_path / "x")]) == 2
    assert "--known-cache is for a --known-clusters URL" in caplog.text
    assert "--known-cache needs --known-clusters URL" in caplog.text
