"""The vehicle–cloud link on a real Mosquitto: store-and-forward through broker restarts and
SIGKILLs of the vehicle process, exactly-once in the cloud store, bad payloads refused."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from gateway.link import contract
from gateway.link.ingest import IngestWorker
from gateway.link.outbox import Outbox, OutboxFull
from gateway.link.uploader import parse_broker_url
from gateway.store import SqliteReportStore
from tests.mqtt_broker import Broker

pytestmark = pytest.mark.skipif(not os.path.exists("/usr/sbin/mosquitto") and not __import__("shutil").which("mosquitto"),
                                reason="mosquitto not installed (.ci/run installs it)")


@pytest.fixture
def broker():
    b = Broker()
    yield b
    b.close()


def _reports(n, vehicle="veh-0007", start=1_765_523_000.0):
    return [{"schema": 1, "report_id": f"{vehicle}-{k:06d}", "vehicle_id": vehicle, "time": start + k * 0.5,
             "lat": 42.3 + k * 1e-6, "lon": -83.2, "label": "small_pothole_left", "speed_mps": 9.0,
             "peak_left_mps": 0.4, "peak_right_mps": 0.1} for k in range(n)]


def _write(tmp_path, reps, name="r.jsonl"):
    f = tmp_path / name
    f.write_text("\n".join(json.dumps(r) for r in reps) + "\n")
    return f


def _upload(broker, f, outbox, vehicle="veh-0007", timeout=120):
    return subprocess.Popen([sys.executable, "-m", "onboard.cli", "gateway", "upload", str(f), "--broker", broker.url,
                             "--vehicle-id", vehicle, "--outbox", str(outbox), "--timeout", str(timeout)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait(pred, timeout=60.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if pred():
            return True
        time.sleep(0.05)
    return pred()


def _ingest(broker, store, wid="w1"):
    w = IngestWorker(parse_broker_url(broker.url), store, worker_id=wid).start()
    assert w.subscribed.wait(10)
    return w


def test_upload_reaches_the_store_exactly_once(tmp_path, broker):
    store = SqliteReportStore(str(tmp_path / "cloud.db"))
    w = _ingest(broker, store)
    reps = _reports(1500)
    p = _upload(broker, _write(tmp_path, reps), tmp_path / "outbox.db")
    out, err = p.communicate(timeout=120)
    assert p.returncode == 0, err
    assert _wait(lambda: store.count() == 1500, 30)
    # the same file again: the outbox knows what it delivered, nothing is sent twice
    p = _upload(broker, _write(tmp_path, reps), tmp_path / "outbox.db")
    out2, _ = p.communicate(timeout=60)
    assert json.loads(out2)["queued"] == 0
    time.sleep(0.5)
    w.stop()
    assert store.count() == 1500 and store.ids() == {r["report_id"] for r in reps}
    assert w.stats.stored == 1500 and w.stats.duplicates == 0
    # the CLI count
    cp = subprocess.run([sys.executable, "-m", "onboard.cli", "gateway", "reports", "--store",
                         f"sqlite:///{tmp_path / 'cloud.db'}", "--count"], capture_output=True, text=True)
    assert cp.stdout.strip() == "1500"


def test_twenty_broker_restarts_during_a_stream(tmp_path, broker):
    store = SqliteReportStore(str(tmp_path / "cloud.db"))
    w = _ingest(broker, store)
    reps = _reports(4000)
    p = _upload(broker, _write(tmp_path, reps), tmp_path / "outbox.db", timeout=240)
    for _ in range(20):
        time.sleep(0.25)
        broker.restart()
    out, err = p.communicate(timeout=240)
    assert p.returncode == 0, err[-2000:]
    assert _wait(lambda: store.count() == 4000, 60), (store.count(), w.stats.as_dict())
    w.stop()
    assert store.ids() == {r["report_id"] for r in reps}
    assert json.loads(out)["reconnects"] >= 1


def test_sigkill_of_the_vehicle_process_mid_upload(tmp_path, broker):
    store = SqliteReportStore(str(tmp_path / "cloud.db"))
    w = _ingest(broker, store)
    reps = _reports(5000)
    f = _write(tmp_path, reps)
    ob = tmp_path / "outbox.db"
    for _ in range(5):
        p = _upload(broker, f, ob)
        time.sleep(0.6)
        p.send_signal(signal.SIGKILL)
        p.wait()
    p = _upload(broker, f, ob)
    out, err = p.communicate(timeout=180)
    assert p.returncode == 0, err[-2000:]
    assert _wait(lambda: store.count() == 5000, 60)
    w.stop()
    assert store.ids() == {r["report_id"] for r in reps}      # nothing lost, each report counted once


def test_bad_payloads_are_refused_and_the_worker_goes_on(tmp_path, broker):
    import paho.mqtt.client as mqtt
    from paho.mqtt.enums import CallbackAPIVersion
    store = SqliteReportStore(str(tmp_path / "cloud.db"))
    w = _ingest(broker, store)
    c = mqtt.Client(CallbackAPIVersion.VERSION2, protocol=mqtt.MQTTv5)
    c.connect("127.0.0.1", broker.port)
    c.loop_start()
    good = _reports(3, vehicle="veh-1")
    t = contract.up("veh-1", "report")
    msgs = [(t, b"{not json"), (t, json.dumps({**good[0], "lat": 95.0})), (t, b"x" * 10000),
            (contract.up("veh-2", "report"), json.dumps(good[1])),       # another vehicle's topic
            (t, json.dumps(good[0])), (t, json.dumps(good[0])), (t, json.dumps(good[2]))]
    for topic, payload in msgs:
        c.publish(topic, payload, qos=1).wait_for_publish(5)
    assert _wait(lambda: w.stats.received == len(msgs), 20)
    c.loop_stop(); c.disconnect(); w.stop()
    assert store.count() == 2 and w.stats.duplicates == 1
    assert w.stats.refused == {"not JSON": 1, "invalid": 1, "too large": 1, "vehicle mismatch": 1}


def test_outbox_is_bounded_with_an_explicit_policy(tmp_path):
    ob = Outbox(tmp_path / "o.db", max_rows=10)
    for k in range(15):
        ob.put(f"k{k}", "t", {"k": k}, 0.0)
    assert ob.count() == 10 and ob.stats()["dropped_oldest"] == 5
    assert [json.loads(p)["k"] for _, _, p in ob.pending(limit=100)] == list(range(5, 15))
    strict = Outbox(tmp_path / "s.db", max_rows=3, policy="refuse_new")
    for k in range(3):
        strict.put(f"k{k}", "t", {}, 0.0)
    with pytest.raises(OutboxFull):
        strict.put("k9", "t", {}, 0.0)
    assert strict.stats()["refused_full"] == 1 and strict.count() == 3


def test_contract_topics():
    assert contract.up("veh-1", "report") == "v2c2v/v1/veh/veh-1/up/report"
    assert contract.vehicle_of("v2c2v/v1/veh/veh-1/up/report") == "veh-1"
    assert contract.shared_ingest() == "$share/ingest/v2c2v/v1/veh/+/up/report"
    with pytest.raises(ValueError):
        contract.up("veh/+", "report")
