"""Cloud side of the map over the link: publish the main clusters per tile, retained
(``v2c2v gateway serve --broker … --map-publish-s S``; :mod:`gateway.link.map_tiles`, docs/link.md).

Every ``period_s`` the publisher reads the map (``features()``: the cluster contract's features, as
``GET /clusters`` serves them), cuts it into tiles and publishes, retained at QoS 1, each tile whose
clusters changed since it last published it. A tile whose clusters are all gone gets an empty
collection. After a reconnect it publishes every tile again, because a broker without persistence
may have lost the retained messages.
"""
from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass
from typing import Callable

import paho.mqtt.client as mqtt

from gateway.link.map_tiles import MAP_ZOOM, Tile, split_by_tile, tile_payload, topic
from gateway.link.subscriber import SubscriberThread
from gateway.link.uploader import BrokerConfig, json_properties

log = logging.getLogger(__name__)


@dataclass
class MapPublisherStats:
    rounds: int = 0            # times the map was read and cut into tiles
    published: int = 0         # tile messages published (changed or republished)
    emptied: int = 0           # ... of them, tiles that lost their last cluster
    skipped: int = 0           # rounds whose map could not be read (``features()`` gave None)


class MapPublisher(SubscriberThread):
    """Publish ``features()`` per tile every ``period_s`` (the first round as soon as connected).
    ``features()`` may return None when the map cannot be read now (its database is away): the round
    is skipped, the tiles keep what they last published, and the next round tries again."""

    def __init__(self, broker: BrokerConfig, features: Callable[[], list[dict] | None], period_s: float = 60.0,
                 zoom: int = MAP_ZOOM, clock: Callable[[], float] = time.time) -> None:
        super().__init__(broker)
        if not period_s > 0:
            raise ValueError(f"map publish period: must be > 0 s, got {period_s}")
        self.features, self.period_s, self.zoom, self.clock = features, float(period_s), zoom, clock
        self.thread_name = "map-publisher"
        self.stats = MapPublisherStats()
        self._sent: dict[Tile, str] = {}       # what each tile last published (its features, canonical JSON)
        self._next = 0.0

    def _new_session(self) -> None:
        self._sent = {t: "" for t in self._sent}    # republish every tile, the empty ones included
        self._next = 0.0

    def publish_round(self, client: mqtt.Client) -> bool:
        """One round: every tile whose features changed. False if the client failed (reconnect)."""
        now = self.clock()
        feats_now = self.features()
        if feats_now is None:
            self.stats.skipped += 1
            return True
        tiles = split_by_tile(feats_now, self.zoom)
        self.stats.rounds += 1
        for t in sorted(set(tiles) | set(self._sent)):
            feats = tiles.get(t, [])
            key = json.dumps(sorted(feats, key=lambda f: f["properties"]["cluster_id"]), sort_keys=True)
            if self._sent.get(t) == key:
                continue
            info = client.publish(topic(t), tile_payload(t, feats, now), qos=1, retain=True,
                                  properties=json_properties())
            if info.rc != mqtt.MQTT_ERR_SUCCESS:
                return False
            self._sent[t] = key
            self.stats.published += 1
            self.stats.emptied += not feats
        return True

    def _tick(self, client: mqtt.Client) -> bool:
        if not client.is_connected() or time.monotonic() < self._next:
            return True
        self._next = time.monotonic() + self.period_s
        try:
            return self.publish_round(client)
        except Exception:       # noqa: BLE001 - a surprise in one round must not end the publisher
            log.exception("map publish round failed; the next one runs in %.0f s", self.period_s)
            return True

    def _run(self) -> None:
        self._serve("v2c2v-map-publisher", [], lambda c, m: None, tick=self._tick, on_session=self._new_session,
                    poll_s=0.05)
