"""The anomaly map's HTTP API (FastAPI TestClient against the real app) and its restart by replay."""
from __future__ import annotations

import json

import pytest
from fastapi.testclient import TestClient

from gateway.api import create_app
from gateway.clustering.service import ClusterService, MapSink
from gateway.store import SqliteReportStore
from replay.sim.report_streams import thesis_4_4


@pytest.fixture
def loaded(tmp_path):
    reps, anomalies, _ = thesis_4_4(0)
    store = SqliteReportStore(str(tmp_path / "r.db"))
    service = ClusterService()
    sink = MapSink(store, service)
    for i in range(0, len(reps), 100):
        sink.put_many(reps[i:i + 100], 0.0)
    return store, service, reps


def test_clusters_bbox_one_cluster_and_errors(loaded):
    store, service, reps = loaded
    c = TestClient(create_app(service, token="s3cret"))
    fc = c.get("/clusters").json()
    assert fc["type"] == "FeatureCollection" and fc["features"]
    assert all(f["properties"]["kind"] == "main" for f in fc["features"])
    one = fc["features"][0]
    lon, lat = one["geometry"]["coordinates"]
    inside = c.get(f"/clusters?bbox={lon - 1e-4},{lat - 1e-4},{lon + 1e-4},{lat + 1e-4}").json()["features"]
    assert [f["properties"]["cluster_id"] for f in inside] == [one["properties"]["cluster_id"]]
    assert c.get("/clusters?bbox=0,0,1,1").json()["features"] == []
    assert len(c.get("/clusters?kind=all").json()["features"]) >= len(fc["features"])
    cid = one["properties"]["cluster_id"]
    assert c.get(f"/clusters/{cid}").json()["properties"]["cluster_id"] == cid
    for bad in ("/clusters?bbox=1,2,3", "/clusters?bbox=a,b,c,d", "/clusters?bbox=10,0,5,1", "/clusters?kind=weird"):
        r = c.get(bad)
        assert r.status_code == 422, bad
    assert c.get("/clusters/c-999999").status_code == 404 and c.get("/clusters/nonsense").status_code == 404


def test_maintenance_needs_the_token_and_takes_the_cluster_off_the_map(loaded):
    store, service, reps = loaded
    c = TestClient(create_app(service, token="s3cret"))
    cid = c.get("/clusters").json()["features"][0]["properties"]["cluster_id"]
    assert c.post(f"/clusters/{cid}/repaired").status_code == 401
    assert c.post(f"/clusters/{cid}/repaired", headers={"Authorization": "Bearer wrong"}).status_code == 401
    r = c.post(f"/clusters/{cid}/repaired", headers={"Authorization": "Bearer s3cret"})
    assert r.status_code == 200 and r.json()["kind"] == "outlier"
    assert cid not in [f["properties"]["cluster_id"] for f in c.get("/clusters").json()["features"]]
    assert c.post("/clusters/c-999999/repaired", headers={"Authorization": "Bearer s3cret"}).status_code == 404
    assert TestClient(create_app(service)).post(f"/clusters/{cid}/repaired").status_code == 403


def test_health_metrics_docs_and_page(loaded):
    store, service, reps = loaded
    c = TestClient(create_app(service))
    h = c.get("/health").json()
    assert h["status"] == "ok" and h["reports"] == len(reps)
    m = c.get("/metrics").text
    assert f"v2c2v_reports_total {len(reps)}" in m and 'v2c2v_clusters{kind="main"}' in m
    assert c.get("/openapi.json").json()["info"]["title"] == "v2c2v anomaly map"
    page = c.get("/")
    assert page.status_code == 200 and "<svg" in page.text and "clusters?kind=all" in page.text


def test_cluster_state_survives_a_restart_by_replay(loaded):
    store, service, reps = loaded
    before = sorted((f["geometry"]["coordinates"], f["properties"]["weight"]) for f in service.features(kind=None))
    fresh = ClusterService()
    assert fresh.rebuild(store) == len(reps)
    after = sorted((f["geometry"]["coordinates"], f["properties"]["weight"]) for f in fresh.features(kind=None))
    assert after == before


def test_reports_the_map_helped_make_are_counted_and_kept_across_a_restart(tmp_path):
    """The store keeps a report whole, `known_cluster` included, so the map rebuilt after a restart
    tells the assisted reports apart as the live one did (ARSCA rule 5)."""
    reps, _, _ = thesis_4_4(0)
    for k, r in enumerate(reps):
        if k % 5 == 0:
            r["known_cluster"] = "c-000001"
    store = SqliteReportStore(str(tmp_path / "r.db"))
    service = ClusterService()
    sink = MapSink(store, service)
    for i in range(0, len(reps), 100):
        sink.put_many(reps[i:i + 100], 0.0)
    n = sum("known_cluster" in r for r in reps)
    c = TestClient(create_app(service))
    assert f"v2c2v_assisted_reports_total {n}" in c.get("/metrics").text
    feats = c.get("/clusters?kind=all").json()["features"]
    assert 0 < sum(f["properties"]["assisted_count"] for f in feats) <= n
    fresh = ClusterService()
    fresh.rebuild(store)
    assert fresh.arsca.stats.assisted == n
    key = lambda fs: sorted((f["properties"]["cluster_id"], f["properties"]["assisted_count"],  # noqa: E731
                             f["properties"]["weight"]) for f in fs)
    assert key(fresh.features(kind=None)) == key(service.features(kind=None))
