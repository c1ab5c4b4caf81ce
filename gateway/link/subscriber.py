"""The connect–subscribe–loop–reconnect cycle the cloud's MQTT workers share (ingest, mode and route
services): a fresh paho client per connection with a persistent session, exponential backoff while
the broker is away, subscriptions renewed on every connect, ``subscribed`` set once the broker has
acknowledged them."""
from __future__ import annotations

import logging
import threading
from typing import Callable

import paho.mqtt.client as mqtt

from gateway.link.uploader import BrokerConfig, NetworkThread, connect_persistent, make_client

log = logging.getLogger(__name__)


class SubscriberThread(NetworkThread):
    def __init__(self, broker: BrokerConfig) -> None:
        super().__init__()
        self.broker = broker
        self.subscribed = threading.Event()

    def _serve(self, client_id: str, topics: list[str], on_message: Callable[[mqtt.Client, mqtt.MQTTMessage], None],
               tick: Callable[[mqtt.Client], bool] | None = None, manual_ack: bool = False,
               poll_s: float = 0.01, on_session: Callable[[], None] | None = None) -> None:
        """Run until :meth:`stop`.  ``tick`` runs after every loop step; False drops the connection (so the
        broker redelivers what was not acknowledged).  ``on_session`` runs before each new connection."""
        attempt = 0
        while not self._stop.is_set():
            client = make_client(client_id, self.broker, manual_ack=manual_ack)
            down = threading.Event()
            if on_session is not None:
                on_session()

            def on_connect(c, userdata, flags, rc, props):
                if rc.is_failure:
                    log.warning("%s: broker refused connection: %s", client_id, rc)
                    down.set()
                    return
                for t in topics:
                    c.subscribe(t, qos=1)

            def on_subscribe(c, userdata, mid, rcs, props):
                self.subscribed.set()

            client.on_connect, client.on_subscribe = on_connect, on_subscribe
            client.on_message = lambda c, userdata, msg: on_message(c, msg)
            client.on_disconnect = lambda c, userdata, flags, rc, props: down.set()
            try:
                connect_persistent(client, self.broker)
            except OSError:
                attempt += 1
                self._stop.wait(min(5.0, 0.05 * 2 ** min(attempt, 7)))
                continue
            attempt = 0
            while not self._stop.is_set() and not down.is_set():
                if client.loop(timeout=poll_s) != mqtt.MQTT_ERR_SUCCESS:
                    break
                if tick is not None and not tick(client):
                    break
            self.subscribed.clear()
            try:
                client.disconnect()
            except Exception:     # already gone: nothing to close
                pass
            if not self._stop.is_set():
                self._stop.wait(0.1)
