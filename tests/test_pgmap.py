"""Two workers updating one PostgreSQL cluster map give the same main clusters as one."""
from __future__ import annotations

import json
import math
import threading
import uuid

import pytest

from gateway.clustering.pgmap import PgClusterMap
from replay.sim.report_streams import city_stream
from replay.sim.scoring import dist_m
from tests.conftest import PG


@pytest.fixture
def schemas(postgres):
    names = [f"v2c2v_m_{uuid.uuid4().hex[:10]}" for _ in range(2)]
    yield names
    import psycopg
    with psycopg.connect(PG, autocommit=True) as con:
        for n in names:
            con.execute(f"DROP SCHEMA IF EXISTS {n} CASCADE")


def test_two_workers_agree_with_one(schemas):
    reps, anomalies = city_stream(n_anomalies=60, days=14, seed=3, extent_m=1500.0)
    one = PgClusterMap(PG, schema=schemas[0])
    for r in reps:
        one.add(r)
    # two workers, each with its own connection, taking alternate reports concurrently
    maps = [PgClusterMap(PG, schema=schemas[1]) for _ in range(2)]
    days = sorted({int(r["time"] // 86400) for r in reps})
    for d in days:        # the shared subscription splits each day's reports between the workers
        day_reps = [r for r in reps if int(r["time"] // 86400) == d]
        threads = [threading.Thread(target=lambda m, part: [m.add(r) for r in part], args=(m, day_reps[k::2]))
                   for k, m in enumerate(maps)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
    a = one.main_clusters()
    b = maps[0].main_clusters()
    assert len(a) > 20
    # the same main clusters: each of one's has a partner of two's within 2 m, and the counts agree
    unmatched = [c for c in a if not any(dist_m(c.v[1], c.v[0], o.v[1], o.v[0]) < 2.0 for o in b)]
    assert len(unmatched) <= max(1, len(a) // 50)
    assert abs(len(a) - len(b)) <= max(1, len(a) // 50)
    # and no update was lost: every accepted report is counted in some cluster (or was pruned with one)
    assert sum(c.count for c in b) <= len(reps)


def test_shared_map_keeps_reports_the_map_helped_make_apart(schemas):
    """The PostgreSQL map applies rule 5 like the in-memory one: the same stream (a spot its own
    reports made main, then only reports the map helped make) gives the same clusters and counts."""

    from gateway.cluster_cli import run_cluster
    from tests.test_arsca import _spot_stream
    reps, (lat0, lon0) = _spot_stream(range(1, 4), range(3, 6), last_day=5)
    pg = PgClusterMap(PG, schema=schemas[0])
    for r in reps:
        pg.add(r)
    mem = run_cluster([json.dumps(r) for r in reps], pg.cfg)
    spot_pg = [c for c in pg.main_clusters() if dist_m(lat0, lon0, c.v[1], c.v[0]) < 10]
    spot_mem = [c for c in mem.arsca.snapshot() if c.kind == "m" and dist_m(lat0, lon0, c.v[1], c.v[0]) < 10]
    assert len(spot_mem) == 1 and spot_mem[0].assisted == 6 * 3
    assert [(c.count, c.assisted) for c in spot_pg] == [(spot_mem[0].count, spot_mem[0].assisted)]


def _same_main(a, b) -> None:
    """The same main clusters: positions within a millimetre, the same counts."""
    key = lambda c: (round(c.v[0], 8), round(c.v[1], 8), c.count)      # noqa: E731
    assert sorted(map(key, a)) == sorted(map(key, b))


def test_a_report_reaches_the_shared_map_once_across_a_dropped_connection(schemas):
    """The database drops the map's connection in the middle of the stream (the server was restarted):
    that batch fails after the store took it, and the broker redelivers it. The map then applies the
    batch the store already had, and a second delivery of the whole stream changes nothing: the same
    map as a run without the failure, every report in it once."""
    import psycopg

    from gateway.clustering.pgmap import PgMapSink
    from gateway.store import open_store
    reps, _ = city_stream(n_anomalies=12, days=12, seed=5, extent_m=1000.0)
    clean = PgClusterMap(PG, schema=schemas[0])
    for r in reps:
        clean.add(r)
    store = open_store(f"{PG}?schema={schemas[1]}")
    cmap = PgClusterMap(f"{PG}?schema={schemas[1]}")            # the schema from the URL, as the CLI gives it
    sink = PgMapSink(store, cmap)
    batches = [reps[i:i + 40] for i in range(0, len(reps), 40)]
    failed = 0
    for k, batch in enumerate(batches):
        if k == len(batches) // 2:
            with psycopg.connect(PG, autocommit=True) as admin:
                admin.execute("SELECT pg_terminate_backend(%s)", (cmap.con.info.backend_pid,))
            with pytest.raises(psycopg.OperationalError):
                sink.put_many(batch, 0.0)
            failed += 1
            assert sum(store.put_many(batch, 0.0)) == 0         # the store did take the failed batch
        sink.put_many(batch, 0.0)                               # the delivery (or the redelivery)
    assert failed == 1
    for batch in batches:                                       # QoS 1 may deliver everything twice
        sink.put_many(batch, 0.0)
    assert not any(cmap.add(r) for r in reps[:50])
    _same_main(cmap.main_clusters(), clean.main_clusters())
    assert len(clean.main_clusters()) >= 5
    applied = cmap.con.execute("SELECT COUNT(*) FROM map_reports").fetchone()[0]
    assert applied == len({r["report_id"] for r in reps}) == store.count()


def test_the_shared_maps_features_are_the_services(schemas):
    """``PgClusterMap.features`` are the cluster contract's features, the same as the one-process
    service's for the same stream, and like its ``advance_to(now)`` they follow the clock: a month
    without reports demotes every main cluster."""
    from gateway.clustering.service import ClusterService
    from gateway.link.map_tiles import TileCollector, split_by_tile, tile_payload
    reps, _ = city_stream(n_anomalies=12, days=12, seed=6, extent_m=1000.0)
    pg = PgClusterMap(f"{PG}?schema={schemas[0]}")
    for r in reps:
        pg.add(r)
    svc = ClusterService()
    svc.add_many(reps)
    now = reps[-1]["time"] + 3600.0
    svc.advance_to(now)
    mine, theirs = pg.features(now=now), svc.features(kind="main")
    assert len(mine) >= 5

    cl = pg.main_clusters(now=now)
    assert sorted(f["geometry"]["coordinates"] for f in mine) == sorted([round(c.v[0], 7), round(c.v[1], 7)]
                                                                         for c in cl)
    assert sorted(f["properties"]["report_count"] for f in mine) == sorted(c.count for c in cl)
    # the service's map: the shared one merges after each update, the service at the end of the day,
    # so a cluster or two may differ a little (test_two_workers_agree_with_one)
    def pos(f):
        return f["geometry"]["coordinates"][1], f["geometry"]["coordinates"][0]
    same = [f for f in mine if any(dist_m(*pos(f), *pos(g)) < 2.0 and f["properties"]["label"] == g["properties"]["label"]
                                   for g in theirs)]
    assert len(same) >= len(mine) - 1 and abs(len(mine) - len(theirs)) <= 1
    assert {f["properties"]["kind"] for f in pg.features(now=now, kind=None)} == {"main", "outlier"}
    col = TileCollector()                                       # what a car takes from them
    for t, feats in split_by_tile(mine).items():
        assert col.offer(t, tile_payload(t, feats, now))
    assert col.refused == 0 and len(col.known().anomalies) == len(mine)
    assert json.loads(json.dumps(mine)) == mine                  # JSON as it is
    later = now + 30 * 86_400.0
    svc.advance_to(later)
    assert pg.features(now=later) == svc.features(kind="main") == []
    with pytest.raises(ValueError, match="kind"):
        pg.features(kind="mains")


def test_gateway_publish_map_sends_the_shared_map_to_the_cars(schemas, broker):
    """`v2c2v gateway publish-map --map postgresql://… --broker …`: the tiles of the map the ingest
    workers share reach a car that subscribes later (retained); the last day's reports follow; a
    dropped database connection costs a round, not the publisher; SIGTERM ends it with its figures."""
    import signal
    import subprocess
    import sys
    import time

    import paho.mqtt.client as mqtt
    import psycopg
    from paho.mqtt.enums import CallbackAPIVersion

    from gateway.link.map_tiles import tile_of_topic
    from tests.waiting import wait_until
    url = f"{PG}?schema={schemas[0]}"
    reps, _ = city_stream(n_anomalies=10, days=12, seed=7, extent_m=800.0)
    shift = math.floor((time.time() - reps[-1]["time"]) / 86_400.0) * 86_400.0   # the stream ends today
    reps = [{**r, "time": r["time"] + shift} for r in reps]
    pg = PgClusterMap(url)
    late = [r for r in reps if r["time"] >= reps[-1]["time"] - 86_400.0]
    for r in reps[:len(reps) - len(late)]:
        pg.add(r)
    pub = subprocess.Popen([sys.executable, "-m", "onboard.cli", "gateway", "publish-map", "--broker", broker.url,
                            "--map", url, "--period", "0.3"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           text=True)
    got: dict = {}
    c = mqtt.Client(CallbackAPIVersion.VERSION2, protocol=mqtt.MQTTv5)
    c.on_message = lambda cl, u, m: got.__setitem__(m.topic, json.loads(m.payload))

    def key(f):
        return f["properties"]["cluster_id"], f["properties"]["report_count"]

    def ids_received():
        return sorted(key(f) for p in got.values() for f in p["features"])

    def ids_wanted():
        return sorted(key(f) for f in pg.features(now=time.time()))
    try:
        time.sleep(2.0)                                          # it has published: subscribe only now
        c.connect("127.0.0.1", broker.port)
        c.subscribe("v2c2v/v1/map/#", qos=1)
        c.loop_start()
        first = ids_wanted()
        assert first
        assert wait_until(lambda: ids_received() == first, 15), (ids_received(), first, pub.stderr)
        for t, p in got.items():
            assert tile_of_topic(t) == tuple(p["tile"]) and p["schema"] == 1
        with psycopg.connect(PG, autocommit=True) as admin:     # the database drops the publisher's connection
            gone = admin.execute("SELECT pg_terminate_backend(pid) FROM pg_stat_activity WHERE pid <> pg_backend_pid() "
                                 "AND pid <> %s AND query LIKE %s",
                                 (pg.con.info.backend_pid, "%FROM clusters ORDER BY cid%")).fetchall()
        assert len(gone) == 1
        for r in late:                                           # the last day's reports come in
            pg.add(r)
        assert ids_wanted() != first
        assert wait_until(lambda: ids_received() == ids_wanted(), 15)
    finally:
        c.loop_stop()
        c.disconnect()
        pub.send_signal(signal.SIGTERM)
        out, err = pub.communicate(timeout=30)
    assert pub.returncode == 0 and "Traceback" not in err
    stats = json.loads(out.strip().splitlines()[-1])
    assert stats["rounds"] >= 3 and stats["published"] >= len(got)
    assert stats["skipped"] >= 1 and "the map could not be read" in err       # the dropped connection's round


def test_gateway_publish_map_refuses_a_database_it_cannot_reach(tmp_path):
    import subprocess
    import sys

    from tests.mqtt_broker import free_port
    r = subprocess.run([sys.executable, "-m", "onboard.cli", "gateway", "publish-map", "--broker",
                        f"mqtt://127.0.0.1:{free_port()}", "--map", f"postgresql://nobody@127.0.0.1:{free_port()}/x"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode != 0 and "Traceback" not in r.stderr
    assert "cannot connect to the PostgreSQL map" in r.stderr
    for args, why in ((["gateway", "publish-map", "--map", f"{PG}?schema=x;drop", "--broker", "mqtt://127.0.0.1:1"],
                       "schema name"),
                      (["gateway", "serve", "--store", f"sqlite:///{tmp_path}/r.db", "--shared-map",
                        f"postgresql://nobody@127.0.0.1:{free_port()}/x"], "cannot connect to the PostgreSQL map"),
                      (["gateway", "routes", "--map", "m.osm.pbf", "--broker", "mqtt://127.0.0.1:1",
                        "--shared-map", PG], "--shared-map needs --store"),
                      (["gateway", "modes", "--broker", "mqtt://127.0.0.1:1", "--store", f"sqlite:///{tmp_path}/r.db",
                        "--refresh", "0"], "--refresh: must be > 0"),
                      (["gateway", "serve", "--store", f"sqlite:///{tmp_path}/r.db", "--checkpoint-s", "-1"],
                       "--checkpoint-s: must be >= 0")):
        r = subprocess.run([sys.executable, "-m", "onboard.cli", *args], capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and why in r.stderr and "Traceback" not in r.stderr, (args, r.stderr)


def _stream_ending_today(n_anomalies: int, seed: int) -> list[dict]:
    import time
    reps, _ = city_stream(n_anomalies=n_anomalies, days=12, seed=seed, extent_m=800.0)
    shift = math.floor((time.time() - reps[-1]["time"]) / 86_400.0) * 86_400.0
    return [{**r, "time": r["time"] + shift} for r in reps]


def test_the_api_serves_the_shared_map(schemas):
    """The HTTP API over the shared map (``gateway serve --shared-map``): the clusters as the map has
    them, by box and by id, a repair under the tile's lock that a worker's next report does not undo
    by mistake, and the metrics the shared map can give."""
    import time

    from fastapi.testclient import TestClient

    from gateway.api import create_app
    from gateway.clustering.pgview import PgMapView
    url = f"{PG}?schema={schemas[0]}"
    pg = PgClusterMap(url)
    reps = _stream_ending_today(10, 9)
    for r in reps:
        pg.add(r)
    view = PgMapView(PgClusterMap(url), cache_s=0.0)
    c = TestClient(create_app(view, token="s3cret"))
    fc = c.get("/clusters").json()["features"]
    want = pg.features(now=time.time())
    assert len(fc) >= 3 and [f["properties"]["cluster_id"] for f in fc] == [f["properties"]["cluster_id"] for f in want]
    one = fc[0]
    lon, lat = one["geometry"]["coordinates"]
    inside = c.get(f"/clusters?bbox={lon - 1e-5},{lat - 1e-5},{lon + 1e-5},{lat + 1e-5}").json()["features"]
    assert [f["properties"]["cluster_id"] for f in inside] == [one["properties"]["cluster_id"]]
    cid = one["properties"]["cluster_id"]
    assert c.get(f"/clusters/{cid}").json() == one
    assert c.get("/clusters/c-999999").status_code == 404
    assert c.post(f"/clusters/{cid}/repaired").status_code == 401
    assert c.post(f"/clusters/{cid}/repaired", headers={"Authorization": "Bearer s3cret"}).status_code == 200
    assert cid not in [f["properties"]["cluster_id"] for f in c.get("/clusters").json()["features"]]
    assert c.get(f"/clusters/{cid}").json()["properties"]["kind"] == "outlier"
    assert cid not in [f["properties"]["cluster_id"] for f in pg.features(now=time.time())]   # in the database
    assert c.post("/clusters/c-999999/repaired", headers={"Authorization": "Bearer s3cret"}).status_code == 404
    m = c.get("/metrics").text
    assert f'v2c2v_clusters{{kind="main"}} {len(fc) - 1}' in m and "v2c2v_assisted_reports_total 0" in m
    assert f"v2c2v_reports_total {len(reps)}" in m and "v2c2v_repaired_total 1" in m
    assert c.get("/health").json()["clusters"]["main"] == len(fc) - 1


def test_two_serve_processes_share_one_map(schemas, broker, tmp_path):
    """The scaled deployment: two ``gateway serve --shared-map`` processes are two ingest workers on
    the shared subscription and two APIs. A car's reports split between them, each goes into the one
    PostgreSQL map once, and both APIs serve the same map: the map of all the car's reports."""
    import signal
    import subprocess
    import sys
    import time
    import urllib.request

    from gateway.link.outbox import Outbox
    from gateway.link.uploader import Uploader, enqueue_report, parse_broker_url
    from tests.mqtt_broker import free_port
    from tests.waiting import wait_until
    url = f"{PG}?schema={schemas[0]}"
    reps = [{**r, "vehicle_id": "veh-0042"} for r in _stream_ending_today(6, 11)]
    PgClusterMap(url)                                   # the schema is made before either process starts
    ports = [free_port(), free_port()]
    procs = [subprocess.Popen([sys.executable, "-m", "onboard.cli", "gateway", "serve", "--store", url,
                               "--shared-map", url, "--broker", broker.url, "--port", str(p)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for p in ports]

    def get(port, path):
        try:
            return json.loads(urllib.request.urlopen(f"http://127.0.0.1:{port}{path}", timeout=2).read())
        except OSError:
            return None
    try:
        assert wait_until(lambda: all(get(p, "/health") is not None for p in ports), 60), "serve did not come up"
        time.sleep(1.0)                                 # both subscribed
        outbox = Outbox(str(tmp_path / "o.db"))
        for r in reps:
            enqueue_report(outbox, r, time.time())
        up = Uploader("veh-0042", str(tmp_path / "o.db"), parse_broker_url(broker.url)).start()
        assert wait_until(lambda: outbox.count() == 0, 60)
        up.stop()
        assert wait_until(lambda: get(ports[0], "/health")["reports"] == len(reps), 60)
        a, b = (get(p, "/clusters?kind=all")["features"] for p in ports)
        assert a == b and len([f for f in a if f["properties"]["kind"] == "main"]) >= 2
        stored = []
        for p in ports:
            m = urllib.request.urlopen(f"http://127.0.0.1:{p}/metrics", timeout=2).read().decode()
            stored.append(int(next(x for x in m.splitlines() if 'result="stored"' in x).split()[-1]))
        assert sum(stored) == len(reps) and min(stored) > 0     # the shared subscription split them
    finally:
        for pr in procs:
            pr.send_signal(signal.SIGTERM)
        errs = [pr.communicate(timeout=30)[1] for pr in procs]
    assert all("Traceback" not in e for e in errs), errs


def test_the_mode_and_route_services_can_read_the_shared_map(schemas):
    """``gateway modes|routes --shared-map``: their refresh reads the shared map, through their clock."""
    import time

    from gateway.link.cli import _cluster_source
    url = f"{PG}?schema={schemas[0]}"
    pg = PgClusterMap(url)
    for r in _stream_ending_today(6, 12):
        pg.add(r)
    read = _cluster_source(None, url)
    now = time.time()
    assert read(now) == pg.features(now=now) and read(now)
    assert read(now + 60 * 86_400.0) == []                  # two months on, nothing is main


def test_a_repair_and_a_workers_update_of_the_same_cluster_both_hold(schemas):
    """A worker's add holds the rows of the clusters it loaded until it commits. A repair that comes
    meanwhile waits for it, then repairs the updated cluster: neither change is lost."""
    import psycopg

    from gateway.clustering.pgmap import _from_json, _to_json
    url = f"{PG}?schema={schemas[0]}"
    pg = PgClusterMap(url)
    for r in _stream_ending_today(4, 13):
        pg.add(r)
    c0 = pg.main_clusters()[0]
    done = threading.Event()
    with psycopg.connect(PG, autocommit=True) as worker:
        worker.execute(f"SET search_path TO {schemas[0]}")
        with worker.transaction():                       # a worker's add, in the middle of its transaction
            st = worker.execute("SELECT state FROM clusters WHERE cid = %s FOR UPDATE", (c0.cid,)).fetchone()[0]
            th = threading.Thread(target=lambda: (PgClusterMap(url).mark_repaired(c0.cid), done.set()))
            th.start()
            assert not done.wait(1.0)                    # the repair waits for the worker
            c = _from_json(c0.cid, st)
            c.count += 1                                 # the worker's update: one more report
            worker.execute("UPDATE clusters SET state = %s WHERE cid = %s", (_to_json(c), c0.cid))
        assert done.wait(10)
        th.join()
    st = pg.con.execute("SELECT state FROM clusters WHERE cid = %s", (c0.cid,)).fetchone()[0]
    assert st["kind"] == "o" and st["count"] == c0.count + 1     # repaired, and the report kept
