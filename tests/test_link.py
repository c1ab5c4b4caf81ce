"""The vehicle–cloud link on a real Mosquitto: store-and-forward through broker restarts and
SIGKILLs of the vehicle process, exactly-once in the cloud store, bad payloads refused."""
from __future__ import annotations

import json
import os
import signal
from pathlib import Path
import subprocess
import sys
import time

import pytest

from tests.waiting import wait_until

from gateway.link import contract
from gateway.link.ingest import IngestWorker
from gateway.link.outbox import Outbox, OutboxFull
from gateway.link.uploader import parse_broker_url
from gateway.store import SqliteReportStore
from tests.mqtt_broker import Broker

pytestmark = pytest.mark.skipif(not os.path.exists("/usr/sbin/mosquitto") and not __import__("shutil").which("mosquitto"),
                                reason="mosquitto not installed (.ci/run installs it)")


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
    return wait_until(pred, timeout)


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
    # the restarts begin once the stream has: a busy machine can start the uploader after 20 of them
    assert _wait(lambda: store.count() > 0, 60), w.stats.as_dict()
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


def _cmd(mode, now, **kw):
    c = {"schema": 1, "vehicle_id": "veh-0007", "request_id": "r1", "mode": mode, "t_c2v": now,
         "valid_from": now, "valid_until": now + 2.0, "road_from_m": 0.0, "road_to_m": 500.0}
    c.update(kw)
    return c


def test_command_gate_fresh_or_nothing():
    from gateway.link.commands import CommandGate
    g = CommandGate("veh-0007", n_modes=5)
    now = 1_765_523_000.0
    assert g.check(_cmd(3, now), now, 10.0)[0].mode == 3
    cases = [(_cmd(3, now - 10), "stale: past"), (_cmd(3, now, vehicle_id="veh-9"), "other vehicle"),
             (_cmd(3, now + 5), "from the future"), (_cmd(7, now), "unknown mode"),
             (_cmd(3, now, road_to_m=5.0), "stale: for a stretch"), ({"mode": 3}, "malformed"),
             (_cmd(3, now, valid_until=now + 60), "malformed: validity"), ([1, 2], "malformed")]
    for cmd, why in cases:
        req, reason = g.check(cmd, now, 10.0)
        assert req is None and reason.startswith(why), (cmd, reason)
    assert g.check(_cmd(3, now + 1.5), now, 10.0)[0] is not None     # within the skew bound


def test_commands_over_the_broker_are_applied_only_while_fresh(tmp_path, broker):
    import queue as q

    import paho.mqtt.client as mqtt
    from paho.mqtt.enums import CallbackAPIVersion

    from gateway.link.commands import CloudModeSource, CommandGate
    from gateway.link.uploader import Uploader
    from onboard.runtime.damping import DampingArbiter
    box = q.Queue()
    up = Uploader("veh-0007", str(tmp_path / "o.db"), parse_broker_url(broker.url), commands=box).start()
    assert up.connected.wait(10)
    time.sleep(0.3)
    cloud = mqtt.Client(CallbackAPIVersion.VERSION2, protocol=mqtt.MQTTv5)
    cloud.connect("127.0.0.1", broker.port)
    cloud.loop_start()
    gate = CommandGate("veh-0007", 5)
    src = CloudModeSource(gate, box, odometer=lambda: 10.0)
    arb = DampingArbiter(5, default_mode=2)
    now = time.time()
    topic = contract.down("veh-0007", "mode")
    cloud.publish(topic, json.dumps(_cmd(4, now - 30)), qos=1).wait_for_publish(5)     # delayed past validity
    cloud.publish(topic, json.dumps(_cmd(0, now, vehicle_id="veh-0008")), qos=1).wait_for_publish(5)
    cloud.publish(topic, b"\x00garbage", qos=1).wait_for_publish(5)
    assert _wait(lambda: box.qsize() == 3, 10)
    d = arb.step(time.time(), src.request(time.time()), actual=2)
    assert d.mode == 2 and d.fallback                      # nothing fresh: the car's own default
    now = time.time()
    cloud.publish(topic, json.dumps(_cmd(4, now, valid_until=now + 1.0)), qos=1).wait_for_publish(5)
    assert _wait(lambda: src.request(time.time()) is not None, 10)
    assert arb.step(time.time(), src.request(time.time()), actual=4).mode == 4    # fresh: applied
    up.stop()                                              # the link goes away
    t_lost = time.time()
    assert _wait(lambda: src.request(time.time()) is None, 3)
    assert time.time() - t_lost <= 1.0 + 0.2               # falls back within the command's validity
    assert arb.step(time.time(), src.request(time.time()), actual=4).mode == 2
    assert gate.stats.refused["stale"] == 1 and gate.stats.refused["other vehicle"] == 1
    assert gate.stats.refused["malformed"] == 1
    cloud.loop_stop(); cloud.disconnect()


def _acl_broker(tmp):
    pw = tmp / "passwd"
    pw.write_text("")
    for user in ("veh-1", "veh-2", "ingest", "cloud"):
        subprocess.run(["mosquitto_passwd", "-b", str(pw), user, f"pw-{user}"], check=True, capture_output=True)
    acl = Path(__file__).resolve().parent.parent / "gateway" / "deploy" / "acl.template"
    return pw, acl


def test_acl_confines_each_vehicle_to_its_own_topics(tmp_path):
    import shutil

    import paho.mqtt.client as mqtt
    from paho.mqtt.enums import CallbackAPIVersion
    b = Broker(extra_conf="allow_anonymous false\npassword_file {pw}\nacl_file {acl}", autostart=False)
    try:
        pw, acl = _acl_broker(b.dir)
        shutil.copy(acl, b.dir / "acl")
        for f in (pw, b.dir / "acl"):
            os.chmod(f, 0o644)
        b.conf.write_text(b.conf.read_text().replace("{pw}", str(pw)).replace("{acl}", str(b.dir / "acl")))
        b.start()

        def client(user):
            c = mqtt.Client(CallbackAPIVersion.VERSION2, client_id=f"c-{user}", protocol=mqtt.MQTTv5)
            c.username_pw_set(user, f"pw-{user}")
            got = []
            c.on_message = lambda cl, u, m: got.append(m.topic)
            c.connect("127.0.0.1", b.port)
            c.loop_start()
            return c, got
        v1, got1 = client("veh-1")
        v2, got2 = client("veh-2")
        cloud, _ = client("cloud")
        v1.subscribe("v2c2v/v1/veh/+/down/#", qos=1)       # tries to read every vehicle's commands
        v2.subscribe("v2c2v/v1/veh/veh-2/down/#", qos=1)
        spy, spy_got = client("ingest")
        spy.subscribe("v2c2v/v1/veh/+/up/#", qos=1)
        time.sleep(0.5)
        v2.subscribe("v2c2v/v1/map/#", qos=1)               # every car reads the map's tiles
        rc_map_spoof = v1.publish("v2c2v/v1/map/14/1/1", "a car's fake tile", qos=1, retain=True)
        rc_map = spy.publish("v2c2v/v1/map/14/2/2", "the cloud's tile", qos=1, retain=True)
        rc_own = v1.publish(contract.up("veh-1", "report"), "own", qos=1)
        rc_other = v1.publish(contract.up("veh-2", "report"), "spoof", qos=1)          # another's uplink
        rc_cmd = v1.publish(contract.down("veh-1", "mode"), "self-command", qos=1)     # vehicles cannot command
        cloud.publish(contract.down("veh-2", "mode"), "for veh-2", qos=1)
        for r in (rc_own, rc_other, rc_cmd, rc_map_spoof, rc_map):
            r.wait_for_publish(5)
        time.sleep(1.0)
        assert "v2c2v/v1/map/14/2/2" in got2 and "v2c2v/v1/map/14/1/1" not in got2   # cars cannot write the map
        assert spy_got == [contract.up("veh-1", "report")]                # only its own uplink got through
        assert contract.down("veh-2", "mode") in got2
        assert not any(t.endswith("/veh-2/down/mode") for t in got1)      # cannot read another's commands
        assert not any("self-command" in t for t in got1)
        for c in (v1, v2, cloud, spy):
            c.loop_stop(); c.disconnect()
    finally:
        b.close()


def test_a_proxy_dropping_30_percent_of_the_time_loses_nothing(tmp_path, broker):
    from gateway.link.outbox import Outbox
    from gateway.link.uploader import BrokerConfig, Uploader, enqueue_report
    from tests.tcp_proxy import ChaosProxy
    store = SqliteReportStore(str(tmp_path / "cloud.db"))
    w = _ingest(broker, store)
    proxy = ChaosProxy(broker.port, delay_s=0.002)
    ob = Outbox(tmp_path / "o.db")
    up = Uploader("veh-0007", str(tmp_path / "o.db"), BrokerConfig("127.0.0.1", proxy.port, keepalive_s=1)).start()
    chaos = proxy.chaos(duration_s=12.0, down_fraction=0.3, period_s=1.0)
    reps = _reports(3000)
    for k, r in enumerate(reps):                 # reports keep coming while the link flaps
        enqueue_report(ob, r, time.time())
        if k % 300 == 0:
            time.sleep(1.0)
    chaos.join()
    assert _wait(lambda: ob.count() == 0, 90)
    assert _wait(lambda: store.count() == 3000, 30)
    up.stop(); w.stop(); proxy.close()
    assert store.ids() == {r["report_id"] for r in reps}
    assert up.stats.disconnects >= 3 and proxy.down_time >= 3.0


def test_tls_with_a_self_signed_certificate(tmp_path):
    import paho.mqtt.client as mqtt
    from paho.mqtt.enums import CallbackAPIVersion

    from gateway.link.outbox import Outbox
    from gateway.link.uploader import BrokerConfig, Uploader, enqueue_report
    b = Broker(autostart=False)
    try:
        key, crt = b.dir / "server.key", b.dir / "server.crt"
        subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "1",
                        "-subj", "/CN=127.0.0.1", "-addext", "subjectAltName=IP:127.0.0.1",
                        "-keyout", str(key), "-out", str(crt)], check=True, capture_output=True)
        for f in (key, crt):
            os.chmod(f, 0o644)
        from tests.mqtt_broker import free_port
        tls_port = free_port()
        b.conf.write_text(b.conf.read_text() + f"listener {tls_port} 127.0.0.1\ncafile {crt}\ncertfile {crt}\n"
                          f"keyfile {key}\n")
        b.start()
        store = SqliteReportStore(str(tmp_path / "cloud.db"))
        w = _ingest(b, store)
        ob = Outbox(tmp_path / "o.db")
        for r in _reports(50):
            enqueue_report(ob, r, time.time())
        up = Uploader("veh-0007", str(tmp_path / "o.db"), BrokerConfig("127.0.0.1", tls_port, tls_ca=str(crt))).start()
        assert _wait(lambda: store.count() == 50, 20)
        up.stop(); w.stop()
        # a client that does not speak TLS gets nowhere on the TLS listener
        plain = mqtt.Client(CallbackAPIVersion.VERSION2, protocol=mqtt.MQTTv5)
        connected = []
        plain.on_connect = lambda c, u, f, rc, p: connected.append(rc)
        try:
            plain.connect("127.0.0.1", tls_port)
            for _ in range(20):
                plain.loop(0.05)
        except OSError:
            pass
        assert not any(not rc.is_failure for rc in connected)
    finally:
        b.close()


def test_onboard_runtime_with_cloud_modes_over_the_broker(tmp_path, broker, vehicle):
    """The live runtime beside the link: mode requests out, fresh cloud commands in, applied by the
    simulated damper; when the cloud stops answering, the car falls back to its default mode."""
    import threading

    import paho.mqtt.client as mqtt
    from paho.mqtt.enums import CallbackAPIVersion

    from gateway.link.uploader import parse_broker_url
    from gateway.link.vehicle import VehicleLink
    from onboard.config import PipelineConfig
    from onboard.runtime.bus import CanPort
    from onboard.runtime.live import OnboardRuntime, RuntimeHooks
    from replay.sim.drive import DriveSpec
    from replay.sim.ecu import SimEcu
    cfg = PipelineConfig()
    vid = cfg.runtime.vehicle_id
    answering = threading.Event(); answering.set()
    cloud = mqtt.Client(CallbackAPIVersion.VERSION2, protocol=mqtt.MQTTv5)

    def on_message(c, u, m):
        if not answering.is_set():
            return
        req = json.loads(m.payload)
        now = time.time()
        c.publish(contract.down(req["vehicle_id"], "mode"), json.dumps(
            {"schema": 1, "vehicle_id": req["vehicle_id"], "request_id": req["request_id"], "mode": 4,
             "t_c2v": now, "valid_from": now, "valid_until": now + 1.2, "road_to_m": req["odometer_m"] + 50}), qos=1)
    cloud.on_message = on_message
    cloud.connect("127.0.0.1", broker.port)
    cloud.subscribe(contract.up(vid, "mode_request"), qos=1)
    cloud.loop_start()
    link = VehicleLink(vid, vehicle.n_modes, parse_broker_url(broker.url), str(tmp_path / "o.db"), cloud_modes=True).start()
    assert link.uploader.connected.wait(10)
    ch = f"bench-link-{time.monotonic_ns()}"
    ecu_port, rt_port = CanPort("virtual", ch), CanPort("virtual", ch)
    ecu = SimEcu(vehicle, ecu_port, DriveSpec(duration_s=30, speed_mps=10.0, road_class="A", seed=4)).start()
    rt = OnboardRuntime(vehicle, cfg, rt_port, hooks=RuntimeHooks(on_tick=link.on_tick, on_segment=link.on_segment,
                                                                   on_report=link.on_report))
    rt.mode_source = link.mode_source(rt)
    th = threading.Thread(target=rt.run, args=(7.0,)); th.start()
    assert _wait(lambda: any(m == 4 for _, m in ecu.stats.mode_history), 5)       # cloud mode reached the damper
    answering.clear()                                                               # the cloud goes quiet
    t_quiet = time.time()
    assert _wait(lambda: ecu.stats.mode_history and ecu.stats.mode_history[-1][1] == vehicle.default_mode, 5)
    assert ecu.stats.mode_history[-1][0] - t_quiet <= 1.2 + 1.0 + 0.5               # validity + request period + actuator
    th.join(); ecu.stop(); link.stop(); cloud.loop_stop(); cloud.disconnect()
    ecu_port.close(); rt_port.close()
    assert link.requests_sent >= 3 and link.gate.stats.accepted >= 1 and link.gate.stats.rtt_s
    assert max(link.gate.stats.rtt_s) < 1.0


def test_two_ingest_workers_into_postgresql_store_each_report_once(tmp_path, broker, postgres):
    from tests.test_store import _drop, _pg_url
    from gateway.store import open_store
    url = _pg_url()
    try:
        store = open_store(url)
        w1, w2 = _ingest(broker, open_store(url), "w1"), _ingest(broker, open_store(url), "w2")
        reps = _reports(2000)
        p = _upload(broker, _write(tmp_path, reps), tmp_path / "o.db")
        out, err = p.communicate(timeout=120)
        assert p.returncode == 0, err[-1000:]
        assert _wait(lambda: store.count() == 2000, 30)
        w1.stop(); w2.stop()
        assert store.ids() == {r["report_id"] for r in reps}
        assert w1.stats.stored > 0 and w2.stats.stored > 0          # the shared subscription split the load
        assert w1.stats.stored + w2.stats.stored == 2000
    finally:
        _drop(url)
