"""Routing on real data: the Monaco OpenStreetMap extract and the HSIS Washington crash data
(../shared/data; skipped with a message where absent)."""
from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from tests.conftest import absent

from gateway.routing.comfort import (ANOMALY_COST, COMFORT_SIGMOID, RI_ISO, calibrate_sigmoid, edge_anomaly_cost,
                                     intersection_cost)
from gateway.routing.graph import LEFT, RIGHT, STRAIGHT, UTURN, classify_turn, graph_from_ways
from gateway.routing.planner import Weights
from gateway.routing.risk import COSTS_USD, WEATHER, Conditions, SafetyModel


@pytest.fixture(scope="module")
def monaco(shared_data):
    from gateway.routing.network import RoadNetwork
    p = shared_data / "osm" / "monaco.osm.pbf"
    if not p.is_file():
        absent(f"{p} not found")
    return RoadNetwork.from_osm(p)


A, B = (43.7275, 7.4150), (43.7480, 7.4330)


def test_monaco_graph(monaco):
    g = monaco.graph
    assert g.n_nodes > 1500 and g.n_edges > 3000
    assert np.all(g.speed_mps > 0) and np.all(g.length_m > 0)
    assert g.signals.sum() >= 10                                  # signal nodes mapped onto their junctions
    mw = [e for e in range(g.n_edges) if g.highway[e] == "motorway"]
    assert mw and all(not np.any((g.u == g.v[e]) & (g.v == g.u[e]) & (np.array(g.highway) == "motorway")) for e in mw[:20])
    t = monaco.trans
    assert set(np.unique(t.turn)) == {STRAIGHT, RIGHT, LEFT, UTURN}
    assert np.all(g.v[t.src] == g.u[t.dst])
    assert 0 < np.median(g.curvature) < 0.2
    pe, pl, ps, ph = g.pieces()                                  # merged edges keep their homogeneous pieces
    assert len(pe) > g.n_edges and np.allclose(np.bincount(pe, weights=pl, minlength=g.n_edges), g.length_m)
    from gateway.routing.risk import edge_risk
    per_piece = edge_risk(ph, pl, ps, monaco.model, monaco.conditions)
    assert np.allclose(np.bincount(pe, weights=per_piece, minlength=g.n_edges), monaco.risk)   # (6.9): a sum
    merged = np.flatnonzero(np.bincount(pe, minlength=g.n_edges) > 1)
    whole = edge_risk([g.highway[e] for e in merged], g.length_m[merged], g.speed_mps[merged], monaco.model,
                      monaco.conditions)
    assert not np.allclose(whole, monaco.risk[merged])           # not the risk of one long segment


def test_turns_are_classified_from_bearings():
    # a + junction: west→east approach, then north (left), south (right), east (straight), back west (U)
    ll = lambda e, n: (43.73 + n / 111_000.0, 7.42 + e / (111_000.0 * math.cos(math.radians(43.73))))
    c = (0, *ll(0, 0))
    arms = {1: ll(-100, 0), 2: ll(0, 100), 3: ll(100, 0), 4: ll(0, -100)}
    ways = [{"id": k, "nodes": [(k, *arms[k]), c], "oneway": 0, "highway": "residential", "speed_mps": 8.0,
             "lanes": 1.0} for k in arms]
    g = graph_from_ways(ways, {0: {"highway": "traffic_signals"}})
    tr = g.transitions()
    def turn(a, b):
        ia, ib, ic = (int(np.flatnonzero(g.node_id == n)[0]) for n in (a, b, 0))
        e = int(np.flatnonzero((g.u == ia) & (g.v == ic))[0]); f = int(np.flatnonzero((g.u == ic) & (g.v == ib))[0])
        return int(tr.turn[(tr.src == e) & (tr.dst == f)][0])
    assert (turn(1, 2), turn(1, 4), turn(1, 3), turn(1, 1)) == (LEFT, RIGHT, STRAIGHT, UTURN)
    iic = intersection_cost(g, tr)
    k = lambda a, b: float(iic[(tr.src == np.flatnonzero((g.u == np.flatnonzero(g.node_id == a)[0]))[0]) &
                               (tr.dst == np.flatnonzero(g.v == np.flatnonzero(g.node_id == b)[0])[0])][0])
    assert k(1, 4) == 6 + 8 * 0.5 and k(1, 2) == 8 + 8 * 0.5 and k(1, 3) == 4 + 8 * 0.5   # Table 7.2 at signals
    assert classify_turn(np.array([10.0, 45.0, -45.0, 170.0]), np.zeros(4, bool)).tolist() == [0, 1, 2, 3]


def test_profiles_trade_time_for_safety_and_comfort(monaco):
    from gateway.routing.network import PROFILES
    r = {k: monaco.route(A, B, w) for k, w in PROFILES.items()}
    assert r["fastest"].totals["time"] == min(x.totals["time"] for x in r.values())
    assert r["safe"].totals["risk"] == min(x.totals["risk"] for x in r.values())
    assert r["safe"].totals["risk"] < r["fastest"].totals["risk"]
    for name, x in r.items():                       # each is optimal for its own weights
        for y in r.values():
            assert x.cost <= monaco.planner.path_cost(y.edges, PROFILES[name]) + 1e-9
    gj = monaco.geojson(r["safe"], "safe")
    lon0, lat0 = gj["geometry"]["coordinates"][0]
    assert abs(lat0 - A[0]) < 0.002 and abs(lon0 - A[1]) < 0.003
    assert gj["properties"]["totals"]["length_m"] > 1000


def test_the_comfortable_route_avoids_reported_potholes(monaco):
    from gateway.routing.network import PROFILES, RoadNetwork
    fast = monaco.route(A, B, PROFILES["fastest"])
    g = monaco.graph
    clusters = []
    for e in fast.edges[len(fast.edges) // 3: 2 * len(fast.edges) // 3]:         # potholes along the middle third
        la, lo = g.geometry[e][len(g.geometry[e]) // 2]
        clusters.append({"type": "Feature", "geometry": {"type": "Point", "coordinates": [float(lo), float(la)]},
                         "properties": {"cluster_id": f"c{e}", "kind": "main", "label": "large_pothole_left"}})
    rac = edge_anomaly_cost(g, clusters)
    assert rac[fast.edges[len(fast.edges) // 2]] > 0.5 * ANOMALY_COST["large_pothole"]
    net = RoadNetwork(g, clusters=clusters)
    comf = net.route(A, B, PROFILES["comfortable"])
    assert comf.totals["anomaly"] < net.planner.path_cost(fast.edges, Weights(0, 0, 1, 0))


def test_the_route_service_takes_the_crowds_data_as_it_comes(monaco, tmp_path):
    """The routes follow the store (`gateway routes --store`, `gateway serve --map`): potholes made main
    and rough segments stored after the service started reach the network at its next refresh; the
    network a route was being planned on is left as it was; and the refreshed network's RAC and RI
    are those of a network built afresh from the same data."""
    from gateway.link.route_responder import NetworkSource
    from gateway.routing.network import PROFILES, RoadNetwork
    from gateway.store import SqliteReportStore
    from gateway.store_follow import MapFollower, SegmentFollower
    from replay.sim.report_streams import DAY, T0, _report
    store = SqliteReportStore(str(tmp_path / "cloud.db"))
    src = NetworkSource(monaco, SegmentFollower(store).segments, MapFollower(store).features, refresh_s=60.0)
    net0 = src.get(T0)
    fast = net0.route(A, B, PROFILES["fastest"])
    g = net0.graph
    assert not net0.clusters and net0.planner.path_cost(fast.edges, Weights(0, 0, 1, 0)) == 0
    reps, segs = [], []
    mid = fast.edges[len(fast.edges) // 3: 2 * len(fast.edges) // 3]
    for k, e in enumerate(mid):                     # two days of reports at each: main clusters (ARSCA)
        la, lo = g.geometry[e][len(g.geometry[e]) // 2]
        reps += [_report(1000 * k + 10 * d + j, T0 + d * DAY + 60 * j + k, float(la), float(lo), "large_pothole_left")
                 for d in (0, 1) for j in range(6)]
    for k, e in enumerate(fast.edges):              # and the crowd found the fast route rough
        (la0, lo0), (la1, lo1) = g.geometry[e][0], g.geometry[e][-1]
        segs.append({"segment_id": f"veh-1-seg-{k}", "vehicle_id": "veh-1", "t_start": T0 + k, "lat": float(la0),
                     "lon": float(lo0), "lat_end": float(la1), "lon_end": float(lo1), "ri": 0.5})
    store.put_many(sorted(reps, key=lambda r: r["time"]), T0 + 2 * DAY)
    store.put_segments_many(segs, T0 + 2 * DAY)
    assert src.get(T0 + 30.0) is net0                               # not due yet: the same network
    net1 = src.get(T0 + 2 * DAY)
    assert net1 is not net0 and not net0.clusters and not net0.crowd_rough.any()      # the old one as it was
    assert len(net1.clusters) >= len(mid) // 2 and net1.crowd_rough.sum() >= len(fast.edges) // 2
    fresh = RoadNetwork(g, clusters=net1.clusters, segments=net1.segments)
    assert np.array_equal(net1.anomaly, fresh.anomaly) and np.array_equal(net1.roughness, fresh.roughness)
    comf = net1.route(A, B, PROFILES["comfortable"])
    assert comf.totals["anomaly"] < net1.planner.path_cost(fast.edges, Weights(0, 0, 1, 0))
    assert src.get(T0 + 3 * DAY) is net1                           # a day on, nothing new: weights only


def test_risk_index_and_its_corrections():
    m = SafetyModel(np.array([-6.0, 0.8, 1.0, 0.3, -0.2]), np.array([0.01, 0.09, 0.90]))
    r = m.rri(np.array([5000.0]), np.array([1609.344]), np.array([60 * 0.44704]), np.array([False]))
    n = math.exp(-6.0 + 0.8 * math.log(5000.0) + 1.0 * 0.0 + 0.3 * 1 - 0.2 * 0)
    clear = WEATHER["clear"]                                         # the default conditions' factor
    assert r[0] == pytest.approx(0.1 * n * (np.array([0.01, 0.09, 0.90]) @ COSTS_USD) / 5000.0 * clear)   # (6.2)
    assert 4.5 * WEATHER["snow"] == pytest.approx(5.13, abs=0.005)                                   # §6.4.1
    base = Conditions().factor()
    assert Conditions(aggressive_driver=True, poor_vehicle=True).factor() == pytest.approx(base * 1.32)
    assert Conditions(weather="snow", hour=23, weekday=5).factor() > Conditions(weather="snow", hour=10, weekday=2).factor()
    with pytest.raises(ValueError, match="weather"):
        Conditions(weather="hail")


def test_sigmoid_is_calibrated_on_our_roughness_scale(vehicle):
    """(7.3) must fit the RI our estimator produces (errata ch. 7): re-derive RI on ISO classes A–C."""
    from onboard.config import PipelineConfig
    from onboard.replay_run import make_tracker, replay_frames
    from replay.logs import drive_frames
    from replay.sim.drive import DriveSpec, simulate_drive
    cfg = PipelineConfig()
    ri = {}
    for cls in "ABC":
        sim = simulate_drive(DriveSpec(duration_s=30, speed_mps=15.0, road_class=cls, seed=31, features=[],
                                       gps_outages=0), vehicle)
        ri[cls] = float(np.median([s.ri for s in replay_frames(drive_frames(sim), vehicle, cfg,
                                                                make_tracker(vehicle, cfg)).segments]))
        assert ri[cls] == pytest.approx(RI_ISO[cls], rel=0.25), (cls, ri)
    s = calibrate_sigmoid(ri["A"], ri["B"], ri["C"])
    vals = s(np.array([ri["A"], ri["B"], ri["C"]]))
    assert 0.8 < vals[0] < 0.9 < vals[1] < 1.1 < vals[2] < 1.2                     # spread over the range
    assert np.allclose(COMFORT_SIGMOID(np.array([RI_ISO[c] for c in "ABC"])),
                       calibrate_sigmoid(RI_ISO["A"], RI_ISO["B"], RI_ISO["C"])(np.array([RI_ISO[c] for c in "ABC"])))
    from gateway.routing.planner import Sigmoid
    thesis = Sigmoid(0.8, 1.2, 0.08, 80)
    assert float(thesis(np.array([0.62]))[0]) == pytest.approx(1.2, abs=1e-9)      # printed: saturates at §7.2's RI


def test_route_cli_on_the_map(shared_data, tmp_path):
    p = shared_data / "osm" / "monaco.osm.pbf"
    out = subprocess.run([sys.executable, "-m", "onboard.cli", "route", "--map", str(p), "--from", f"{A[0]},{A[1]}",
                          "--to", f"{B[0]},{B[1]}", "--profile", "all", "--weather", "rain",
                          "--plot", str(tmp_path / "r.png")], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout)
    assert set(res) == {"fastest", "balanced", "safe", "comfortable"}
    assert all(f["geometry"]["type"] == "LineString" for f in res.values())
    assert (tmp_path / "r.png").stat().st_size > 10_000
    bad = subprocess.run([sys.executable, "-m", "onboard.cli", "route", "--map", str(p), "--from", "43.7",
                          "--to", "1,2"], capture_output=True, text=True)
    assert bad.returncode == 2 and "LAT,LON" in bad.stderr


def test_crash_models_on_hsis_washington(shared_data):
    """Table 6.2 on real data, held out by segment: the count models beat OLS on the count measure, and
    the shipped map model is what the benchmark's refit on all data gives."""
    from gateway.routing.crashmodels import NegBinGLM, OLS, PoissonGLM, QuantileRegression, evaluate
    from gateway.routing.hsis import load_hsis
    p = shared_data / "hsis-washington" / "washington_roads.csv"
    d = load_hsis(p)
    tr, te = d.split(0.3, seed=0)
    assert not set(d.segment[tr]) & set(d.segment[te])
    rows = {r["model"]: r for r in evaluate([OLS(), QuantileRegression(), PoissonGLM()], d.X[tr], d.total[tr],
                                            d.X[te], d.total[te])}
    pois, ols = rows["Poisson regression (log link)"], rows["Ordinary least squares (6.3)"]
    assert pois["deviance"] < ols["deviance"] and pois["rmse"] < ols["rmse"]
    shipped = SafetyModel.shipped()
    nb = NegBinGLM().fit(d.X, d.total)
    assert np.allclose(nb.beta, shipped.beta, atol=2e-3)
    assert np.allclose(d.severity_shares(), shipped.shares, atol=1e-6)
    assert nb.beta[1] > 0 and nb.beta[2] > 0                # more traffic, longer segments: more crashes


def test_http_route_endpoint(monaco):
    from fastapi.testclient import TestClient

    from gateway.api import create_app
    from gateway.clustering.service import ClusterService
    c = TestClient(create_app(ClusterService(), network=monaco))
    r = c.get("/route", params={"from": f"{A[0]},{A[1]}", "to": f"{B[0]},{B[1]}"})
    assert r.status_code == 200
    fc = r.json()
    assert [f["properties"]["profile"] for f in fc["features"]] == ["fastest", "balanced", "safe", "comfortable"]
    snow = c.get("/route", params={"from": f"{A[0]},{A[1]}", "to": f"{B[0]},{B[1]}", "profile": "fastest",
                                   "weather": "snow"}).json()["features"][0]["properties"]["totals"]
    clear = fc["features"][0]["properties"]["totals"]
    assert snow["risk"] == pytest.approx(clear["risk"] * WEATHER["snow"] / WEATHER["clear"])    # Table 6.3
    for params, code in [({"from": "x", "to": "1,2"}, 422), ({"from": "1,2", "to": "1,2", "profile": "scenic"}, 422),
                         ({"from": "1,2", "to": "1,2", "weather": "hail"}, 422), ({"to": "1,2"}, 422)]:
        assert c.get("/route", params=params).status_code == code
    assert TestClient(create_app(ClusterService())).get("/route", params={"from": "1,2", "to": "3,4"}).status_code == 404


def _answers(broker, vid: str):
    """A car's client subscribed to its route answers: (client, the answers as they come)."""
    import threading

    import paho.mqtt.client as mqtt
    from paho.mqtt.enums import CallbackAPIVersion

    from gateway.link import contract
    got, ready = [], threading.Event()
    c = mqtt.Client(CallbackAPIVersion.VERSION2, protocol=mqtt.MQTTv5)
    c.on_message = lambda cl, u, m: got.append(json.loads(m.payload))
    c.on_subscribe = lambda *a: ready.set()
    c.connect("127.0.0.1", broker.port)
    c.subscribe(contract.down(vid, "route"), qos=1)
    c.loop_start()
    assert ready.wait(10)                                          # the answer topic is subscribed
    return c, got


def test_route_requests_over_the_broker(monaco, broker):
    import time

    from gateway.link import contract
    from gateway.link.route_responder import RouteResponder
    from gateway.link.uploader import parse_broker_url
    w = RouteResponder(parse_broker_url(broker.url), monaco).start()
    assert w.subscribed.wait(10)
    c, got = _answers(broker, "veh-0005")
    req = {"schema": 1, "request_id": "q1", "vehicle_id": "veh-0005", "from": list(A), "to": list(B), "profile": "safe"}
    c.publish(contract.up("veh-0005", "route_request"), json.dumps(req), qos=1)
    c.publish(contract.up("veh-0005", "route_request"), json.dumps({**req, "profile": "scenic"}), qos=1)
    c.publish(contract.up("veh-0005", "route_request"), b"\xff", qos=1)
    t0 = time.monotonic()                      # poll (with a deadline) until all three are handled
    while (not got or sum(w.stats.refused.values()) < 2) and time.monotonic() - t0 < 10:
        time.sleep(0.05)
    c.loop_stop(); c.disconnect(); w.stop()
    assert len(got) == 1 and got[0]["request_id"] == "q1" and got[0]["profile"] == "safe"
    assert len(got[0]["geometry"]) > 10 and got[0]["totals"]["time_s"] > 60
    assert w.stats.refused["invalid"] == 1 and w.stats.refused["not JSON"] == 1


def test_gateway_routes_cli_answers_from_the_store_and_stops_cleanly(shared_data, broker, tmp_path):
    """``v2c2v gateway routes --map … --store …`` as a process: it reads the store, answers a route
    request on the car's topic, and ends on SIGTERM with its statistics."""
    import signal
    import time

    from gateway.link import contract
    from gateway.store import SqliteReportStore
    osm = shared_data / "osm" / "monaco.osm.pbf"
    if not osm.is_file():
        absent(f"{osm} not found")
    SqliteReportStore(str(tmp_path / "cloud.db"))
    proc = subprocess.Popen([sys.executable, "-m", "onboard.cli", "gateway", "routes", "--broker", broker.url,
                             "--map", str(osm), "--store", f"sqlite:///{tmp_path / 'cloud.db'}", "--refresh", "1"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    c, got = _answers(broker, "veh-0006")
    try:
        req = {"schema": 1, "request_id": "q9", "vehicle_id": "veh-0006", "from": list(A), "to": list(B),
               "profile": "comfortable"}
        t0 = time.monotonic()
        while not got and time.monotonic() - t0 < 90 and proc.poll() is None:   # until the service is up
            c.publish(contract.up("veh-0006", "route_request"), json.dumps(req), qos=1)
            time.sleep(1.0)
        assert got and got[0]["request_id"] == "q9" and len(got[0]["geometry"]) > 10
    finally:
        c.loop_stop(); c.disconnect()
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0 and "Traceback" not in err, err
    assert json.loads(out.strip().splitlines()[-1])["answered"] >= 1


def test_bad_inputs_get_clear_errors(tmp_path):
    bad = tmp_path / "bad.osm.pbf"
    bad.write_bytes(b"not a pbf")
    for args, why in [(["route", "--map", str(tmp_path / "none.osm.pbf"), "--from", "1,2", "--to", "3,4"], "no such file"),
                      (["route", "--map", str(bad), "--from", "1,2", "--to", "3,4"], "not a readable OSM file"),
                      (["route", "--graph", str(bad), "--map", str(bad), "--from", "a", "--to", "b"], "--graph"),
                      (["pothole", "simulate", "--diameter", "-1", "--edge-drop", "0.1", "--speed", "10"], "length > 0"),
                      (["gateway", "modes", "--broker", "mqtt://127.0.0.1:1", "--store", f"sqlite:///{tmp_path}/no/dir/x.db"],
                       "cannot open the SQLite database")]:
        r = subprocess.run([sys.executable, "-m", "onboard.cli", *args], capture_output=True, text=True)
        assert r.returncode == 2 and why in r.stderr and "Traceback" not in r.stderr, (args, r.stderr)
