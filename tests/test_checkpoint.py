"""The one-process map's checkpoint (gateway/clustering/checkpoint.py): a restart from it and the
reports stored since gives the map the live service had, and a checkpoint that cannot be used falls
back to the full replay."""
from __future__ import annotations

import json
import logging

import pytest

from gateway.clustering.arsca import ArscaConfig
from gateway.clustering.checkpoint import CheckpointError
from gateway.clustering.service import ClusterService, MapSink
from gateway.store import SqliteReportStore
from replay.sim.report_streams import city_stream


def test_a_restart_from_the_checkpoint_has_the_live_map(report_store):
    """The live service takes batches as the ingest stores them (some twice); a checkpoint is saved
    half way; the service goes on, then "restarts": the checkpoint and the reports stored since give
    every cluster (main and outlier) and every counter the live service has."""
    store = report_store
    reps, _ = city_stream(n_anomalies=12, days=12, seed=14, extent_m=1000.0)
    live = ClusterService()
    sink = MapSink(store, live)
    batches = [reps[i:i + 120] for i in range(0, len(reps), 120)]
    half = len(batches) // 2
    for k, b in enumerate(batches):
        sink.put_many(b, 1000.0 + k)
        if k % 4 == 1:
            sink.put_many(b, 1000.3 + k)                 # delivered again: nothing new
        if k == half:
            store.save_checkpoint(live.checkpoint(), 1000.0 + k)
    live.advance_to(reps[-1]["time"])
    taken, state = store.load_checkpoint()
    assert taken == 1000.0 + half
    again = ClusterService.restore(json.loads(json.dumps(state)))
    n = again.take_up(store)
    again.advance_to(reps[-1]["time"])
    assert n == sum(len(b) for b in batches[half + 1:])
    assert again.features(kind=None) == live.features(kind=None)
    assert len(live.features(kind="main")) >= 5
    assert again.arsca.stats == live.arsca.stats and again.stats.reports == live.stats.reports
    # a checkpoint saved later replaces this one
    store.save_checkpoint(again.checkpoint(), 5000.0)
    assert store.load_checkpoint()[0] == 5000.0


def test_a_checkpoint_that_cannot_be_used_falls_back_to_the_replay(tmp_path, caplog):
    from gateway.api import _start_map
    reps, _ = city_stream(n_anomalies=8, days=12, seed=15, extent_m=1000.0)
    store = SqliteReportStore(str(tmp_path / "cloud.db"))
    live = ClusterService()
    MapSink(store, live).put_many(reps, 100.0)
    store.save_checkpoint(live.checkpoint(), 100.0)
    log = logging.getLogger("test")
    with pytest.raises(CheckpointError, match="another ARSCA configuration"):
        ClusterService.restore(store.load_checkpoint()[1], ArscaConfig(mode="faithful"))
    with caplog.at_level(logging.INFO):
        svc = _start_map(store, ArscaConfig(mode="faithful"), log)        # another config: the replay
    assert "cannot be used" in caplog.text and "rebuilt from" in caplog.text
    rebuilt = ClusterService(ArscaConfig(mode="faithful"))
    rebuilt.rebuild(store)
    assert svc.features(kind=None) == rebuilt.features(kind=None)
    store._con().execute("UPDATE map_checkpoint SET state = '{broken'")
    store._con().commit()
    caplog.clear()
    with caplog.at_level(logging.INFO):
        svc = _start_map(store, ArscaConfig(), log)
    assert "unreadable" in caplog.text and "rebuilt from" in caplog.text
    with pytest.raises(CheckpointError, match="version"):
        ClusterService.restore({"arsca": {"version": 99}, "day0_epoch": None, "cur_day": None, "stats": {},
                                "arrived": {}})


def test_gateway_serve_saves_its_map_and_starts_from_it(tmp_path):
    """``gateway serve --checkpoint-s S``: it saves its map as it runs and when it stops; reports
    stored while it is down are taken up at the next start, which serves the replayed map."""
    import signal
    import subprocess
    import sys
    import time

    from tests.mqtt_broker import free_port
    from tests.waiting import get_json, wait_until
    reps, _ = city_stream(n_anomalies=8, days=12, seed=16, extent_m=1000.0)
    db = tmp_path / "cloud.db"
    store = SqliteReportStore(str(db))
    first, later = reps[:len(reps) // 2], reps[len(reps) // 2:]
    store.put_many(first, 10.0)

    def serve():
        port = free_port()
        p = subprocess.Popen([sys.executable, "-m", "onboard.cli", "gateway", "serve", "--store", f"sqlite:///{db}",
                              "--port", str(port), "--checkpoint-s", "0.5"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

        def clusters():
            return get_json(f"http://127.0.0.1:{port}/clusters?kind=all")
        assert wait_until(lambda: clusters() is not None, 60), "gateway serve did not come up"
        got = clusters()["features"]
        time.sleep(1.0)
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=30)
        assert p.returncode == 0 and "Traceback" not in err, err
        return got, err
    _, err = serve()
    assert "rebuilt from" in err and store.load_checkpoint() is not None
    store.put_many(later, 20.0)                         # while it is down
    got, err = serve()
    assert "restored from the checkpoint" in err and f"and {len(later)} reports stored since" in err
    replayed = ClusterService()
    replayed.rebuild(store)
    assert got == replayed.features(kind=None)


def test_a_repair_is_saved_at_once_and_survives_a_restart(tmp_path):
    """A road agency's repair is in no stored report: the server saves its map right after it, so
    the start after a crash still has the cluster repaired."""
    from fastapi.testclient import TestClient

    from gateway.api import _start_map, create_app
    from gateway.clustering.checkpoint import CheckpointWriter
    reps, _ = city_stream(n_anomalies=8, days=12, seed=17, extent_m=1000.0)
    store = SqliteReportStore(str(tmp_path / "cloud.db"))
    svc = ClusterService()
    MapSink(store, svc).put_many(reps, 100.0)
    saver = CheckpointWriter(svc, store, 3600.0)        # the next periodic save is an hour away
    svc.on_change = saver.save_now
    c = TestClient(create_app(svc, token="t"))
    cid = c.get("/clusters").json()["features"][0]["properties"]["cluster_id"]
    assert c.post(f"/clusters/{cid}/repaired", headers={"Authorization": "Bearer t"}).status_code == 200
    again = _start_map(store, ArscaConfig(), logging.getLogger("test"))      # the process died: a new start
    assert again.feature(cid)["properties"]["kind"] == "outlier"
    assert cid not in [f["properties"]["cluster_id"] for f in again.features(kind="main")]
