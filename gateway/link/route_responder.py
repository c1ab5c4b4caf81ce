"""The route service on the link: ``…/up/route_request`` in, ``…/{vid}/down/route`` out (docs/link.md).

A request: ``schema`` 1, ``request_id``, ``vehicle_id``, ``from`` and ``to`` as ``[lat, lon]``,
``profile`` (one of :data:`~gateway.routing.network.PROFILES`), optional ``weather``,
``hour``, ``weekday`` (§6.4).  The answer: ``schema``, ``vehicle_id``, ``request_id``,
``profile``, ``nodes`` (OSM node ids), ``geometry`` (``[lon, lat]`` points), ``totals``.
"""
from __future__ import annotations

import logging
import time
from typing import Callable

from gateway.link import contract
from gateway.link.modes_responder import Responder
from gateway.link.periodic import PeriodicRefresh
from gateway.link.uploader import BrokerConfig
from gateway.routing.network import PROFILES, RoadNetwork
from gateway.routing.planner import RouteError
from gateway.routing.risk import Conditions

log = logging.getLogger(__name__)


def parse_route_request(obj: object) -> tuple[dict, Conditions]:
    if not isinstance(obj, dict) or obj.get("schema") != 1:
        raise ValueError("a route request is a JSON object with schema 1")
    for k in ("request_id", "vehicle_id"):
        if not isinstance(obj.get(k), str) or not obj[k]:
            raise ValueError(f"{k}: must be a non-empty string")
    for k in ("from", "to"):
        v = obj.get(k)
        if not (isinstance(v, list) and len(v) == 2 and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                            for x in v) and abs(v[0]) <= 90 and abs(v[1]) <= 180):
            raise ValueError(f"{k}: must be [lat, lon]")
    prof = obj.get("profile", "balanced")
    if prof not in PROFILES:
        raise ValueError(f"profile: one of {', '.join(PROFILES)}, got {prof!r}")
    cond = Conditions(weather=obj.get("weather", "clear"), hour=obj.get("hour"), weekday=obj.get("weekday"))
    return obj, cond


class NetworkSource(PeriodicRefresh):
    """The road network with the crowd's data kept fresh every ``refresh_s`` (60): the roughness
    segments ``segments()`` got since the last refresh are added to the network's sums, and the
    anomaly map's main clusters ``clusters(now)`` replace its RAC when they changed
    (:meth:`RoadNetwork.with_crowd`).  ``segments()`` returns one list, grown as segments arrive
    (:class:`~gateway.store_follow.SegmentFollower`).  After :meth:`start` a thread of its own
    refreshes, and :meth:`get` reads the latest network without waiting."""

    thread_name = "network-refresh"

    def __init__(self, network: RoadNetwork, segments: Callable[[], list[dict]],
                 clusters: Callable[[float], list[dict]], refresh_s: float = 60.0,
                 clock: Callable[[], float] = time.time) -> None:
        super().__init__(refresh_s, clock)
        self.network, self._segments, self._clusters = network, segments, clusters
        self._list: list[dict] | None = None
        self._n = 0

    def _refresh(self, now: float) -> None:
        segs = self._segments()
        if self._list is not None and segs is not self._list:
            raise ValueError("segments(): one list, grown as segments arrive (a SegmentFollower), was expected")
        self._list = segs
        new, self._n = segs[self._n:], len(segs)
        self.network = self.network.with_crowd(new, self._clusters(now))     # one assignment
        log.info("road network: %d crowd segments, %d main clusters", len(self.network.segments),
                 len(self.network.clusters))

    def get(self, now: float) -> RoadNetwork:
        self.due(now)
        return self.network


class RouteResponder(Responder):
    kind_in, kind_out = "route_request", "route"

    def __init__(self, broker: BrokerConfig, network: RoadNetwork | NetworkSource, group: str = "routes",
                 worker_id: str = "r1", clock: Callable[[], float] = time.time) -> None:
        super().__init__(broker, group, worker_id, clock)
        self.source = network if isinstance(network, NetworkSource) else None
        self._fixed = network if isinstance(network, RoadNetwork) else None

    @property
    def network(self) -> RoadNetwork:
        if self.source is not None:
            return self.source.get(self.clock())
        assert self._fixed is not None
        return self._fixed

    def answer(self, topic: str, payload: bytes, now: float) -> dict | None:
        obj = self._decode(topic, payload)
        if obj is None:
            return None
        try:
            req, cond = parse_route_request(obj)
        except ValueError as exc:
            self._refuse(f"invalid: {exc}", topic)
            return None
        if contract.vehicle_of(topic) != req["vehicle_id"]:
            self._refuse(f"vehicle mismatch: topic {contract.vehicle_of(topic)!r}", topic)
            return None
        t0 = time.perf_counter()
        prof = req.get("profile", "balanced")
        net = self.network                      # one network for the whole answer
        try:
            r = net.route(tuple(req["from"]), tuple(req["to"]), PROFILES[prof], cond)
        except RouteError as exc:
            self._refuse(f"unanswerable: {exc}", topic)
            return None
        self.stats.compute_s.append(time.perf_counter() - t0)
        gj = net.geojson(r, prof)
        return {"schema": 1, "vehicle_id": req["vehicle_id"], "request_id": req["request_id"], "profile": prof,
                "nodes": gj["properties"]["nodes"], "geometry": gj["geometry"]["coordinates"],
                "totals": gj["properties"]["totals"]}
