"""The mode service end to end on a real Mosquitto (thesis §5.4, Fig. 5.1): roughness segments
uploaded by one car build the road preview; a second car on the same road asks for modes, the
cloud answers from the preview, the damper applies the answer while fresh and falls back when the
cloud goes quiet."""
from __future__ import annotations

import dataclasses
import json
import threading
import time

import pytest

from tests.waiting import wait_until

from gateway.link import contract
from gateway.link.ingest import IngestWorker
from gateway.link.modes_responder import ModeResponder, PreviewSource
from gateway.link.uploader import parse_broker_url
from gateway.link.vehicle import VehicleLink
from gateway.modes.quartercar import QuarterCar
from gateway.modes.service import ModeServiceConfig
from gateway.store import SqliteReportStore
from onboard.config import PipelineConfig
from onboard.replay_run import make_tracker, replay_frames
from replay.logs import drive_frames
from replay.sim.drive import DriveSpec, simulate_drive

pytestmark = pytest.mark.skipif(not __import__("shutil").which("mosquitto") and
                                not __import__("os").path.exists("/usr/sbin/mosquitto"),
                                reason="mosquitto not installed (.ci/run installs it)")

SPEC = dict(duration_s=40, speed_mps=12.0, road_class="B", seed=11, features=[], gps_outages=0)


def _wait(pred, timeout=30.0):
    return wait_until(pred, timeout)


def test_segments_uploaded_ingested_and_bad_ones_refused(tmp_path, broker, vehicle):
    store = SqliteReportStore(str(tmp_path / "cloud.db"))
    ingest = IngestWorker(parse_broker_url(broker.url), store, segment_sink=store).start()
    assert ingest.subscribed.wait(10)
    sim = simulate_drive(DriveSpec(**SPEC), vehicle)
    cfg = PipelineConfig()
    segs = replay_frames(drive_frames(sim), vehicle, cfg, make_tracker(vehicle, cfg)).segments
    link = VehicleLink("veh-0001", vehicle.n_modes, parse_broker_url(broker.url), str(tmp_path / "o.db")).start()
    for g in segs:
        link.on_segment(g)
        link.on_segment(g)                      # twice: kept once
    import paho.mqtt.client as mqtt
    from paho.mqtt.enums import CallbackAPIVersion
    c = mqtt.Client(CallbackAPIVersion.VERSION2, protocol=mqtt.MQTTv5)
    c.connect("127.0.0.1", broker.port)
    c.loop_start()
    bad = dataclasses.replace(segs[0], t_start=segs[0].t_start + 0.5).to_dict("veh-0001")
    bad["slope"] = ["x"]
    c.publish(contract.up("veh-0001", "roughness"), json.dumps(bad), qos=1).wait_for_publish(5)
    c.publish(contract.up("veh-0001", "roughness"), b"{not json", qos=1).wait_for_publish(5)
    assert _wait(lambda: store.segment_count() == len(segs) and sum(ingest.stats.refused.values()) >= 2)
    link.stop(); ingest.stop(); c.loop_stop(); c.disconnect()
    got = {g["segment_id"]: g for g in store.all_segments()}
    assert len(got) == len(segs) and all(g["slope"] and g["lat"] is not None for g in got.values())
    assert ingest.stats.refused["invalid"] >= 1 and ingest.stats.refused["not JSON"] >= 1


def test_cloud_selected_modes_reach_the_damper_and_fall_back(tmp_path, broker, vehicle):
    from onboard.runtime.bus import CanPort
    from onboard.runtime.live import OnboardRuntime, RuntimeHooks
    from replay.sim.ecu import SimEcu
    # an earlier car drove the road: its segments are the cloud's preview
    sim = simulate_drive(DriveSpec(**SPEC), vehicle)
    cfg = PipelineConfig()
    segs = [g.to_dict("veh-0001") for g in replay_frames(drive_frames(sim), vehicle, cfg,
                                                         make_tracker(vehicle, cfg)).segments]
    store = SqliteReportStore(str(tmp_path / "cloud.db"))
    store.put_segments_many(segs, time.time())
    car = dataclasses.replace(vehicle, default_mode=vehicle.n_modes - 1)      # fallback: the stiffest mode
    source = PreviewSource(store.all_segments, lambda now: [], refresh_s=60.0)
    responder = ModeResponder(parse_broker_url(broker.url), source, QuarterCar.from_vehicle(car), car.cg_to_left_m,
                              ModeServiceConfig(horizon_s=5.0, validity_s=1.5)).start()
    assert responder.subscribed.wait(10)
    vid = cfg.runtime.vehicle_id
    link = VehicleLink(vid, car.n_modes, parse_broker_url(broker.url), str(tmp_path / "o2.db"), cloud_modes=True,
                       request_period_s=0.5).start()
    assert link.uploader.connected.wait(10)
    ch = f"bench-modes-{time.monotonic_ns()}"
    ecu_port, rt_port = CanPort("virtual", ch), CanPort("virtual", ch)
    ecu = SimEcu(car, ecu_port, DriveSpec(**{**SPEC, "duration_s": 30})).start()
    rt = OnboardRuntime(car, cfg, rt_port, hooks=RuntimeHooks(on_tick=link.on_tick))
    rt.mode_source = link.mode_source(rt)
    th = threading.Thread(target=rt.run, args=(10.0,))
    th.start()
    try:
        assert _wait(lambda: responder.stats.answered >= 2, 8), responder.stats.as_dict()
        chosen = responder.stats.modes.most_common(1)[0][0]
        assert responder.stats.as_dict()["mean_coverage"] > 0.9, responder.stats.as_dict()
        assert chosen != car.default_mode           # the preview says soft on this road (the unit tests say why)
        assert _wait(lambda: any(m == chosen for _, m in ecu.stats.mode_history), 3)
        responder.stop()                            # the cloud goes quiet
        t_quiet = time.time()
        assert _wait(lambda: ecu.stats.mode_history[-1][1] == car.default_mode, 5)
        assert ecu.stats.mode_history[-1][0] - t_quiet <= 1.5 + 0.5 + 0.5    # validity + request period + actuator
    finally:
        th.join(); ecu.stop(); link.stop(); responder.stop()
        ecu_port.close(); rt_port.close()
    st = responder.stats.as_dict()
    assert st["refused"].get("invalid", 0) <= 3      # the first requests, before the first GPS fix
    assert link.gate.stats.accepted >= 2 and max(link.gate.stats.rtt_s) < 1.0


def test_gateway_modes_cli_answers_and_stops_cleanly(tmp_path, broker, vehicle):
    """``v2c2v gateway modes`` as a process: a request in, a command out on the car's topic, a bad
    request counted, SIGTERM → its statistics as JSON."""
    import signal
    import subprocess
    import sys

    import numpy as np
    import paho.mqtt.client as mqtt
    from paho.mqtt.enums import CallbackAPIVersion
    store = SqliteReportStore(str(tmp_path / "cloud.db"))
    sim = simulate_drive(DriveSpec(**SPEC), vehicle)
    cfg = PipelineConfig()
    segs = [g.to_dict("veh-0001") for g in replay_frames(drive_frames(sim), vehicle, cfg,
                                                         make_tracker(vehicle, cfg)).segments]
    store.put_segments_many(segs, time.time())
    proc = subprocess.Popen([sys.executable, "-m", "onboard.cli", "gateway", "modes", "--broker", broker.url,
                             "--store", f"sqlite:///{tmp_path / 'cloud.db'}", "--horizon", "5"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    got = []
    c = mqtt.Client(CallbackAPIVersion.VERSION2, protocol=mqtt.MQTTv5)
    c.on_message = lambda cl, u, m: got.append(json.loads(m.payload))
    c.connect("127.0.0.1", broker.port)
    c.subscribe(contract.down("veh-0002", "mode"), qos=1)
    c.loop_start()
    s = segs[1]
    req = {"schema": 1, "request_id": "q-1", "vehicle_id": "veh-0002", "x_hat": [0, 0, 0, 0],
           "sigma": (np.eye(4) * 1e-6).tolist(), "speed_mps": 12.0, "lat": s["lat"], "lon": s["lon"],
           "heading_deg": s["heading_deg"], "mode_now": 2, "odometer_m": 100.0}
    try:
        def ask():
            c.publish(contract.up("veh-0002", "mode_request"), json.dumps({**req, "t_v2c": time.time()}), qos=1)
            return _wait(lambda: got, 1.0)
        assert _wait(ask, 20)                                  # the service subscribes after it starts
        c.publish(contract.up("veh-0002", "mode_request"), json.dumps({**req, "vehicle_id": "veh-0003", "t_v2c": time.time()}), qos=1)
        # one worker, one session: requests are handled in order, so once this answer is back the
        # mismatched request before it has been handled too
        c.publish(contract.up("veh-0002", "mode_request"), json.dumps({**req, "request_id": "q-2", "t_v2c": time.time()}), qos=1)
        assert _wait(lambda: any(g["request_id"] == "q-2" for g in got), 10)
    finally:
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=20)
        c.loop_stop(); c.disconnect()
    cmd = got[0]
    assert cmd["vehicle_id"] == "veh-0002" and cmd["request_id"] == "q-1" and 0 <= cmd["mode"] < vehicle.n_modes
    assert cmd["valid_from"] <= cmd["t_c2v"] + 1e-6 < cmd["valid_until"] <= cmd["t_c2v"] + 5.0
    stats = json.loads(out.strip().splitlines()[-1])
    assert proc.returncode == 0 and stats["answered"] >= 1 and stats["refused"].get("vehicle mismatch") == 1
