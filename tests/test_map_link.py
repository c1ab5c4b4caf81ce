"""The cloud's map over the link: tiles, the cloud's retained publication, the car's subscription that
follows it, and the live bench (real Mosquitto, python-can virtual bus, the simulated ECU)."""
from __future__ import annotations

import json
import math
import threading
import time

import pytest

from gateway.clustering.service import ClusterService
from gateway.link.map_publisher import MapPublisher
from gateway.link.map_tiles import (MAP_ZOOM, TileCollector, split_by_tile, tile_of, tile_of_topic, tile_payload,
                                    tiles_around, topic)
from gateway.link.uploader import Uploader, parse_broker_url
from replay.sim.report_streams import DAY, T0, _offset, _report
from tests.waiting import get_json, wait_until

LAT0, LON0 = 42.3001, -83.2101          # the simulator's origin (DriveSpec.origin_latlon)


def test_tiles_are_the_slippy_map_scheme():
    assert tile_of(0.0, 0.0, 1) == (1, 1, 1) and tile_of(0.0, -0.001, 1) == (1, 0, 1)
    assert tile_of(85.0, -180.0, 2) == (2, 0, 0) and tile_of(-89.9, 179.99, 2) == (2, 3, 3)
    z, x, y = tile_of(LAT0, LON0)
    # the tile's corners (inverse of the scheme) hold the point
    n = 1 << z
    lon_w, lon_e = x / n * 360 - 180, (x + 1) / n * 360 - 180
    lat_n = math.degrees(math.atan(math.sinh(math.pi * (1 - 2 * y / n))))
    lat_s = math.degrees(math.atan(math.sinh(math.pi * (1 - 2 * (y + 1) / n))))
    assert z == MAP_ZOOM and lon_w <= LON0 < lon_e and lat_s < LAT0 <= lat_n
    around = tiles_around(LAT0, LON0)
    assert len(around) == 9 and (z, x, y) in around and all(abs(t[1] - x) <= 1 and abs(t[2] - y) <= 1 for t in around)
    assert {t[1] for t in tiles_around(0.0, 179.9999, 4)} == {15, 0, 14}          # x wraps at the antimeridian
    assert tile_of_topic(topic((z, x, y))) == (z, x, y)
    for bad in ("v2c2v/v1/map/14/1", "v2c2v/v1/map/a/b/c", "v2c2v/v1/map/2/9/0", "v2c2v/v1/veh/x/down/mode",
                "v2c2v/v1/map/1\u00b2/0/0", "v2c2v/v1/map/-1/0/0"):
        assert tile_of_topic(bad) is None
    with pytest.raises(ValueError, match="not a place"):
        tile_of(float("nan"), 0.0)


def feature(lat, lon, cid, kind="main"):
    return {"type": "Feature", "geometry": {"type": "Point", "coordinates": [lon, lat]},
            "properties": {"cluster_id": cid, "kind": kind, "weight": 10.0, "created": 0.0, "label": "speed_bump",
                           "cov_deg2": [[1e-10, 0], [0, 1e-10]], "report_count": 10}}


def test_the_map_is_cut_by_tile_and_a_car_refuses_a_broken_tile(caplog):
    far_lon, far_lat = _offset(LAT0, LON0, 20_000.0, 0.0)
    feats = [feature(LAT0, LON0, "c-1"), feature(LAT0 + 1e-5, LON0, "c-2"), feature(far_lat, far_lon, "c-3"),
             feature(LAT0, LON0, "c-4", kind="outlier"), {"type": "Feature", "geometry": None}]
    tiles = split_by_tile(feats)
    here, there = tile_of(LAT0, LON0), tile_of(far_lat, far_lon)
    assert {t: [f["properties"]["cluster_id"] for f in fs] for t, fs in tiles.items()} == {here: ["c-1", "c-2"],
                                                                                          there: ["c-3"]}
    col = TileCollector()
    assert col.offer(here, tile_payload(here, tiles[here], 1.0)) and len(col.known()) == 2
    assert not col.offer(here, tile_payload(here, tiles[here], 2.0))        # the same clusters: no change
    broken = {"not JSON": b'{"type": "FeatureColl',
              "tile": tile_payload(there, tiles[there], 1.0),               # another tile's payload on this topic
              "schema": json.dumps({"type": "FeatureCollection", "tile": list(here), "features": []}).encode(),
              "FeatureCollection": json.dumps({"schema": 1, "tile": list(here), "features": {}}).encode(),
              "JSON object": b"[1, 2]"}
    for why, payload in broken.items():
        with caplog.at_level("WARNING", logger="gateway"):
            assert not col.offer(here, payload)
        assert why in caplog.text, why
    assert col.refused == len(broken) and len(col.known()) == 2             # the tile keeps what it had
    assert col.offer(here, tile_payload(here, [], 3.0)) and len(col.known()) == 0   # emptied by the cloud
    assert col.offer(there, tile_payload(there, tiles[there], 1.0)) and len(col.known()) == 1
    assert col.keep_only({here}) and len(col.known()) == 0                # the car left that tile
    assert not col.keep_only({here})


def _main_clusters_at(service, *spots):
    """Two days of reports at each spot (lat, lon): a main cluster each, by ARSCA's evidence rule."""
    reps = []
    for k, (lat, lon) in enumerate(spots):
        for day in (0, 1):
            for j in range(6):
                lo, la = _offset(lat, lon, 0.5 * j, 0.0)
                reps.append(_report(100 * k + 10 * day + j, T0 + day * DAY + 60 * j + k, la, lo, "speed_bump"))
    service.add_many(sorted(reps, key=lambda r: r["time"]))


def _main_ids(service):
    return sorted(f["properties"]["cluster_id"] for f in service.features(kind="main"))


def test_the_cloud_publishes_tiles_retained_and_the_car_follows_them(broker, tmp_path):
    """The car subscribes to the tiles around it and gets each one's latest snapshot at once; the cloud
    publishes only what changed, an emptied tile included; moving on, the car takes the new tiles."""
    service = ClusterService()
    far_lon, far_lat = _offset(LAT0, LON0, 30_000.0, 0.0)
    _main_clusters_at(service, (LAT0, LON0), (far_lat, far_lon))
    near_id, far_id = _main_ids(service)
    pub = MapPublisher(parse_broker_url(broker.url), lambda: service.features(kind="main"), period_s=0.2).start()
    up = Uploader("veh-map", str(tmp_path / "o.db"), parse_broker_url(broker.url), cloud_map=True).start()
    col = TileCollector()

    def drain():
        for t, payload in up.take_map_messages().items():
            col.offer(t, payload)
        return {a.cluster_id for a in col.known().anomalies}
    try:
        assert wait_until(lambda: pub.stats.published >= 2, 10)
        published = pub.stats.published
        time.sleep(0.6)
        assert pub.stats.published == published                  # nothing changed: nothing published again
        up.set_map_tiles(tiles_around(LAT0, LON0))               # the car is here; the cloud published long ago
        assert wait_until(lambda: drain() == {near_id}, 10)      # retained: it came at once, and only here's
        service.mark_repaired(near_id)                           # the agency repaired it
        assert wait_until(lambda: drain() == set(), 10)          # the emptied tile reached the car
        assert pub.stats.emptied == 1
        far = tiles_around(far_lat, far_lon)
        up.set_map_tiles(far)                                    # the car drove 30 km east
        col.keep_only(far)
        assert wait_until(lambda: drain() == {far_id}, 10)
    finally:
        up.stop()
        pub.stop()


def test_the_live_car_takes_the_map_over_the_link(broker, tmp_path, vehicle):
    """`onboard run --broker … --cloud-map` on a bench: the simulated ECU drives from the simulator's
    origin, the cloud publishes a main cluster there and one 30 km off; the runtime's pipeline gets the
    near one only, from its GPS position, and loses it when the cloud's tile empties."""
    from gateway.link.vehicle import VehicleLink
    from onboard.config import PipelineConfig
    from onboard.runtime.bus import CanPort
    from onboard.runtime.live import OnboardRuntime, RuntimeHooks
    from replay.sim.drive import DriveSpec
    from replay.sim.ecu import SimEcu
    from onboard.known_refresh import MapCacheWriter
    service = ClusterService()
    far_lon, far_lat = _offset(LAT0, LON0, 30_000.0, 0.0)
    _main_clusters_at(service, (LAT0, LON0), (far_lat, far_lon))
    near_id, _ = _main_ids(service)
    pub = MapPublisher(parse_broker_url(broker.url), lambda: service.features(kind="main"), period_s=0.3).start()
    cfg = PipelineConfig()
    cache = tmp_path / "map.geojson"
    link = VehicleLink(cfg.runtime.vehicle_id, vehicle.n_modes, parse_broker_url(broker.url), str(tmp_path / "o.db"),
                       cloud_map=True, map_check_s=0.2, map_cache=MapCacheWriter(cache)).start()
    ch = f"bench-map-{time.monotonic_ns()}"
    ecu_port, rt_port = CanPort("virtual", ch), CanPort("virtual", ch)
    ecu = SimEcu(vehicle, ecu_port, DriveSpec(duration_s=30, speed_mps=10.0, road_class="A", seed=4)).start()
    rt = OnboardRuntime(vehicle, cfg, rt_port, hooks=RuntimeHooks(on_tick=link.on_tick, on_report=link.on_report))
    th = threading.Thread(target=rt.run, args=(6.0,))
    th.start()
    try:
        def known_ids():
            k = rt.pipeline.known
            return {a.cluster_id for a in k.anomalies} if k is not None else None
        assert wait_until(lambda: known_ids() == {near_id}, 5)
        assert rt.pipeline.detector.known_threshold_at is not None      # the learned decision uses it
        assert wait_until(lambda: cache.exists(), 5)                     # kept for a start without the link
        held = [f["properties"]["cluster_id"] for f in json.loads(cache.read_text())["features"]]
        assert held == [near_id]
        service.mark_repaired(near_id)
        assert wait_until(lambda: known_ids() == set(), 4)
    finally:
        th.join()
        ecu.stop(); link.stop(); pub.stop()
        ecu_port.close(); rt_port.close()
    assert len(link.map_tiles) == 9 and link.maps_applied >= 2 and link.tiles.refused == 0


def test_map_over_the_link_flags_are_checked(tmp_path, caplog):
    from onboard.cli import main
    with caplog.at_level("ERROR"):
        assert main(["onboard", "run", "--interface", "virtual", "--channel", "x", "--duration", "0.1",
                     "--cloud-map"]) == 2
        assert main(["onboard", "run", "--interface", "virtual", "--channel", "x", "--duration", "0.1",
                     "--cloud-map", "--broker", "mqtt://127.0.0.1:1", "--outbox", str(tmp_path / "o.db"),
                     "--known-clusters", str(tmp_path / "m.geojson")]) == 2
        assert main(["gateway", "serve", "--store", f"sqlite:///{tmp_path / 'r.db'}", "--map-publish-s", "5"]) == 2
    assert "--cloud-map needs --broker" in caplog.text and "one source of the map" in caplog.text
    assert "--map-publish-s needs --broker" in caplog.text
    with pytest.raises(ValueError, match="must be > 0"):
        MapPublisher(parse_broker_url("mqtt://127.0.0.1:1"), list, period_s=0)


def test_gateway_serve_publishes_the_map_tiles(broker, tmp_path):
    """`v2c2v gateway serve --broker … --map-publish-s S` over a store of reports: a client that
    subscribes later still gets every tile holding a main cluster (retained), as GET /clusters has them."""
    import subprocess
    import sys

    import paho.mqtt.client as mqtt
    from paho.mqtt.enums import CallbackAPIVersion

    from gateway.clustering.service import MapSink
    from gateway.store import SqliteReportStore
    from replay.sim.report_streams import thesis_4_4
    from tests.mqtt_broker import free_port
    db = tmp_path / "r.db"
    reps, _, _ = thesis_4_4(0)
    sink = MapSink(SqliteReportStore(str(db)), ClusterService())
    for i in range(0, len(reps), 100):
        sink.put_many(reps[i:i + 100], 0.0)
    port = free_port()
    serve = subprocess.Popen([sys.executable, "-m", "onboard.cli", "gateway", "serve", "--store", f"sqlite:///{db}",
                              "--broker", broker.url, "--map-publish-s", "0.5", "--port", str(port)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    got: dict = {}
    c = mqtt.Client(CallbackAPIVersion.VERSION2, protocol=mqtt.MQTTv5)
    c.on_message = lambda cl, u, m: got.__setitem__(m.topic, json.loads(m.payload))
    try:
        def served():
            return get_json(f"http://127.0.0.1:{port}/clusters")
        assert wait_until(lambda: served() is not None, 60), "gateway serve did not come up"
        want = sorted(f["properties"]["cluster_id"] for f in served()["features"])
        assert want
        time.sleep(1.5)                                   # the publisher has run: subscribe only now
        c.connect("127.0.0.1", broker.port)
        c.subscribe("v2c2v/v1/map/#", qos=1)
        c.loop_start()
        assert wait_until(lambda: sorted(f["properties"]["cluster_id"] for p in got.values()
                                         for f in p["features"]) == want, 10)
        for t, p in got.items():
            assert tile_of_topic(t) == tuple(p["tile"]) and p["schema"] == 1 and p["type"] == "FeatureCollection"
    finally:
        c.loop_stop(); c.disconnect()
        serve.terminate()
        out, err = serve.communicate(timeout=30)
    assert "Traceback" not in err


def test_a_car_without_the_link_starts_on_the_tiles_it_cached(tmp_path, caplog, capsys):
    """`--cloud-map --known-cache FILE` with no broker to reach: the car runs on the last run's map."""
    from onboard.cli import main
    from tests.mqtt_broker import free_port
    here = tile_of(LAT0, LON0)
    col = TileCollector()
    assert col.offer(here, tile_payload(here, [feature(LAT0, LON0, "c-000007")], 1.0))
    cache = tmp_path / "map.geojson"
    cache.write_bytes(col.snapshot())
    run = ["onboard", "run", "--interface", "virtual", "--channel", f"nolink-{time.monotonic_ns()}", "--duration",
           "0.3", "--broker", f"mqtt://127.0.0.1:{free_port()}", "--outbox", str(tmp_path / "o.db"), "--cloud-map",
           "--known-cache", str(cache)]
    with caplog.at_level("INFO", logger="onboard"):
        assert main(run) == 0
    assert "starting on the cloud's map cached at" in caplog.text and "until the link brings the tiles" in caplog.text
    assert "the cloud's map: 1 confirmed anomalies" in caplog.text
    summary = json.loads(capsys.readouterr().out)
    assert summary["link"]["map"]["tiles_received"] == 0 and cache.read_bytes() == col.snapshot()   # kept as it was
