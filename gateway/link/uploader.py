"""Vehicle side of the link: drain the outbox to the broker (QoS 1), never blocking the onboard loop.

One network thread owns the paho client (paho is not thread-safe): it connects
(MQTT 5, ``clean_start=False``, a session expiry, a retained ``offline`` will on
the status topic), publishes up to ``window`` reports in flight from the
outbox, and on each PUBACK deletes that report from the outbox.  On a lost
connection it reconnects with exponential backoff and jitter; everything not
yet acknowledged is sent again (a fresh client per connection, so paho's own
in-memory retransmission does not double it; the cloud dedups by
``report_id`` in any case).  A PUBACK with reason code 0x10 (*no matching
subscribers*) is not a delivery: the broker routed the report to nobody — as
after a Mosquitto 2.0 restart, which does not keep shared subscriptions, until
the ingest workers resubscribe — so the report stays in the outbox and is sent
again after ``unrouted_retry_s``.  The onboard loop only ever calls
:meth:`Outbox.put`, from its own thread and connection.
"""
from __future__ import annotations

import json
import logging
import queue
import random
import threading
import time
from dataclasses import dataclass
from typing import Any

import paho.mqtt.client as mqtt
from paho.mqtt.enums import CallbackAPIVersion
from paho.mqtt.packettypes import PacketTypes
from paho.mqtt.properties import Properties

from gateway.link import contract, map_tiles
from gateway.link.outbox import Outbox

log = logging.getLogger(__name__)


@dataclass
class UploaderStats:
    connects: int = 0
    connect_failures: int = 0
    disconnects: int = 0
    published: int = 0
    acked: int = 0
    refused_by_broker: int = 0
    unrouted: int = 0


@dataclass(frozen=True)
class BrokerConfig:
    host: str = "127.0.0.1"
    port: int = 1883
    username: str | None = None
    password: str | None = None
    tls_ca: str | None = None          # CA certificate (PEM) to verify the broker; None: plain TCP
    keepalive_s: int = 10
    session_expiry_s: int = 3600


def parse_broker_url(url: str) -> BrokerConfig:
    """``mqtt://[user:pass@]host:port`` or ``mqtts://…`` (then pass ``tls_ca``)."""
    from urllib.parse import urlparse
    u = urlparse(url)
    if u.scheme not in ("mqtt", "mqtts") or not u.hostname:
        raise ValueError(f"broker URL must look like mqtt://HOST:PORT, got {url!r}")
    return BrokerConfig(u.hostname, u.port or (8883 if u.scheme == "mqtts" else 1883), u.username, u.password)


def make_client(client_id: str, cfg: BrokerConfig, manual_ack: bool = False) -> mqtt.Client:
    c = mqtt.Client(CallbackAPIVersion.VERSION2, client_id=client_id, protocol=mqtt.MQTTv5, manual_ack=manual_ack)
    if cfg.username:
        c.username_pw_set(cfg.username, cfg.password)
    if cfg.tls_ca:
        c.tls_set(ca_certs=cfg.tls_ca)
    return c


def connect_persistent(client: mqtt.Client, cfg: BrokerConfig) -> None:
    """Connect with MQTT 5 ``clean_start=False`` and a session expiry (a persistent session)."""
    props = Properties(PacketTypes.CONNECT)
    props.SessionExpiryInterval = cfg.session_expiry_s
    client.connect(cfg.host, cfg.port, keepalive=cfg.keepalive_s, clean_start=False, properties=props)


class NetworkThread:
    """A daemon thread running the subclass's ``_run`` until :meth:`stop` (the one thread that owns
    a paho client)."""

    thread_name = "mqtt"

    def __init__(self) -> None:
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self):
        self._thread = threading.Thread(target=self._run, name=self.thread_name, daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)


def json_properties() -> Properties:
    p = Properties(PacketTypes.PUBLISH)
    p.ContentType = "application/json"
    p.PayloadFormatIndicator = 1
    return p


class Uploader(NetworkThread):
    def __init__(self, vehicle_id: str, outbox_path: str, broker: BrokerConfig, window: int = 200,
                 commands: "queue.Queue | None" = None, cloud_map: bool = False) -> None:
        super().__init__()
        self.vehicle_id = contract.check_vehicle_id(vehicle_id)
        self.thread_name = f"uplink-{self.vehicle_id}"
        self.outbox_path = outbox_path
        self.broker = broker
        self.window = window
        self.stats = UploaderStats()
        self.connected = threading.Event()
        self.backoff_s = (0.05, 5.0)
        self.unrouted_retry_s = 0.5
        self.commands = commands            # downlink mode commands go here (raw payloads), if given
        self._ephemeral: "queue.Queue[tuple[str, bytes]]" = queue.Queue(maxsize=100)
        self.ephemeral_dropped = 0
        # the map over the link (gateway/link/map_tiles.py): the tiles the loop wants, the ones the broker
        # session holds, and each tile's newest payload waiting for the loop (newest wins, one per tile)
        self.cloud_map = cloud_map
        self._map_lock = threading.Lock()
        self._want_tiles: set = set()
        self._session_tiles: set = set()
        self._map_msgs: dict = {}

    def set_map_tiles(self, tiles: set) -> None:
        """From the loop: subscribe to these map tiles (and leave the others) at the next network step."""
        with self._map_lock:
            self._want_tiles = set(tiles)

    def take_map_messages(self) -> dict:
        """From the loop: the tiles' payloads that came since the last call, {tile: bytes}."""
        with self._map_lock:
            msgs, self._map_msgs = self._map_msgs, {}
        return msgs

    def _sync_map_tiles(self, client: mqtt.Client, held: set) -> set:
        """Subscribe/unsubscribe so the session holds the wanted tiles; returns what it then holds."""
        with self._map_lock:
            want = set(self._want_tiles)
        if want == held:
            return held
        for t in sorted(held - want):
            client.unsubscribe(map_tiles.topic(t))
        for t in sorted(want - held):
            client.subscribe(map_tiles.topic(t), qos=1)        # the broker sends its retained snapshot
        with self._map_lock:
            self._session_tiles = want
        return want

    def send_ephemeral(self, topic: str, payload: dict) -> bool:
        """Queue a message that is worth sending only now (a mode request): not kept in the outbox;
        dropped, counted, when the link is down or the queue is full."""
        if not self.connected.is_set():
            self.ephemeral_dropped += 1
            return False
        try:
            self._ephemeral.put_nowait((topic, dumps(payload)))
            return True
        except queue.Full:
            self.ephemeral_dropped += 1
            return False

    # -------------------------------------------------------------- thread
    def _run(self) -> None:
        outbox = Outbox(self.outbox_path)
        attempt = 0
        while not self._stop.is_set():
            client = make_client(f"v2c2v-{self.vehicle_id}", self.broker)
            client.max_inflight_messages_set(self.window)      # paho's own default is 20
            state: dict[str, Any] = {"up": False, "down": False, "inflight": {}, "acks": [], "unrouted": [],
                                     "tiles": set()}

            def on_connect(c, userdata, flags, rc, props):
                if rc.is_failure:
                    log.warning("broker refused connection: %s", rc)
                    state["down"] = True
                    return
                state["up"] = True
                self.stats.connects += 1
                self.connected.set()
                c.publish(contract.status(self.vehicle_id), "online", qos=1, retain=True)
                if self.commands is not None:
                    c.subscribe(contract.down(self.vehicle_id, "mode"), qos=1)
                if self.cloud_map:
                    # a session the broker kept still holds the tiles subscribed before; a new one none.
                    # Either way the wanted tiles are subscribed again, so their retained snapshots come now
                    with self._map_lock:
                        state["tiles"] = set(self._session_tiles) if flags.session_present else set()
                    for t in sorted(state["tiles"]):
                        c.subscribe(map_tiles.topic(t), qos=1)

            def on_disconnect(c, userdata, flags, rc, props):
                state["down"] = True

            def on_publish(c, userdata, mid, rc, props):
                seq = state["inflight"].pop(mid, None)
                if seq is None:
                    return
                if rc.is_failure:
                    self.stats.refused_by_broker += 1
                    log.warning("broker refused report seq %d: %s", seq, rc)
                    return
                if rc.value == 0x10:              # no matching subscribers: nobody got it
                    self.stats.unrouted += 1
                    state["unrouted"].append(seq)
                    return
                state["acks"].append(seq)

            def on_message(c, userdata, msg):
                if self.commands is not None and msg.topic == contract.down(self.vehicle_id, "mode"):
                    try:
                        self.commands.put_nowait(msg.payload)
                    except Exception:
                        log.warning("command mailbox full; command dropped")
                elif self.cloud_map and (tile := map_tiles.tile_of_topic(msg.topic)) is not None:
                    with self._map_lock:
                        self._map_msgs[tile] = msg.payload

            client.on_connect, client.on_disconnect, client.on_publish = on_connect, on_disconnect, on_publish
            client.on_message = on_message
            client.will_set(contract.status(self.vehicle_id), "offline", qos=1, retain=True)
            try:
                connect_persistent(client, self.broker)
            except OSError as exc:
                self.stats.connect_failures += 1
                attempt += 1
                delay = min(self.backoff_s[1], self.backoff_s[0] * 2 ** min(attempt, 10)) * random.uniform(0.5, 1.0)
                log.info("broker unreachable (%s); retrying in %.2f s", exc, delay)
                self._stop.wait(delay)
                continue
            cursor = 0
            t_conn = time.monotonic()
            next_retry = 0.0
            next_ack_flush = 0.0
            while not self._stop.is_set() and not state["down"]:
                rc = client.loop(timeout=0.002)
                if rc != mqtt.MQTT_ERR_SUCCESS:
                    state["down"] = True
                    break
                if not state["up"]:
                    if time.monotonic() - t_conn > 10:
                        state["down"] = True
                    continue
                attempt = 0
                if self.cloud_map:
                    state["tiles"] = self._sync_map_tiles(client, state["tiles"])
                # deleting acknowledged reports in batches: one fsync per batch; a crash before it only
                # means those reports are sent again (the cloud keeps each report_id once)
                if state["acks"] and (len(state["acks"]) >= 100 or time.monotonic() >= next_ack_flush
                                      or not state["inflight"]):
                    acks, state["acks"] = state["acks"], []
                    outbox.ack(acks)
                    self.stats.acked += len(acks)
                    next_ack_flush = time.monotonic() + 0.02
                while True:
                    try:
                        etopic, epayload = self._ephemeral.get_nowait()
                    except queue.Empty:
                        break
                    client.publish(etopic, epayload, qos=1, properties=json_properties())
                room = self.window - len(state["inflight"])
                retry: list = []
                if state["unrouted"] and time.monotonic() >= next_retry and room > 0:
                    retry = outbox.rows(state["unrouted"][:room])
                    state["unrouted"] = state["unrouted"][room:]
                    next_retry = time.monotonic() + self.unrouted_retry_s
                    for seq, topic, payload in retry:
                        info = client.publish(topic, payload, qos=1, properties=json_properties())
                        if info.rc != mqtt.MQTT_ERR_SUCCESS:
                            state["down"] = True
                            break
                        state["inflight"][info.mid] = seq
                        self.stats.published += 1
                    room = self.window - len(state["inflight"])
                if room > 0 and not state["unrouted"]:
                    for seq, topic, payload in outbox.pending(after_seq=cursor, limit=room):
                        info = client.publish(topic, payload, qos=1, properties=json_properties())
                        if info.rc != mqtt.MQTT_ERR_SUCCESS:
                            state["down"] = True
                            break
                        state["inflight"][info.mid] = seq
                        cursor = seq
                        self.stats.published += 1
            if state["acks"]:
                outbox.ack(state["acks"])
                self.stats.acked += len(state["acks"])
            self.connected.clear()
            try:
                if self._stop.is_set():
                    client.publish(contract.status(self.vehicle_id), "offline", qos=1, retain=True)
                    client.loop(timeout=0.05)
                client.disconnect()
            except Exception:
                pass
            if not self._stop.is_set():
                self.stats.disconnects += 1
                attempt += 1
                delay = min(self.backoff_s[1], self.backoff_s[0] * 2 ** min(attempt, 10)) * random.uniform(0.5, 1.0)
                log.info("link lost; reconnecting in %.2f s", delay)
                self._stop.wait(delay)
        outbox.close()


def enqueue_report(outbox: Outbox, report: dict, now: float) -> bool:
    """Put a contract report in the outbox under its vehicle's report topic."""
    return outbox.put(report["report_id"], contract.up(report["vehicle_id"], "report"), report, now)


def dumps(obj: dict) -> bytes:
    return json.dumps(obj, separators=(",", ":")).encode()
