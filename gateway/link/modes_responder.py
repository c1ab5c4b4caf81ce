"""Cloud request/answer workers on the link: the mode service (thesis §5.4, Fig. 5.1), and the
:class:`Responder` base that the route service shares.

:class:`ModeResponder` workers share ``$share/{group}/v2c2v/v1/veh/+/up/mode_request``;
each request is checked (size, JSON, :func:`~gateway.modes.service.parse_request`,
the topic's vehicle equal to the request's), answered from the road preview ahead
of the car (:class:`PreviewSource`) by :func:`~gateway.modes.service.decide`, and
the command published on ``…/{vid}/down/mode`` (QoS 1) with ``t_c2v`` stamped at
sending.  A request that cannot be answered is counted with its reason and left
unanswered — the car keeps its fallback mode.
"""
from __future__ import annotations

import json
import logging
import time
from abc import ABC, abstractmethod
from collections import Counter
from dataclasses import dataclass, field
from typing import Callable


from gateway.link import contract
from gateway.link.periodic import PeriodicRefresh
from gateway.link.subscriber import SubscriberThread
from gateway.link.uploader import BrokerConfig, dumps, json_properties
from gateway.modes.quartercar import QuarterCar
from gateway.modes.service import ModeRequestError, ModeServiceConfig, decide, parse_request, preview_distance
from gateway.preview.index import PreviewConfig, PreviewIndex

log = logging.getLogger(__name__)


class PreviewSource(PeriodicRefresh):
    """The preview index and the main clusters, rebuilt from their sources every ``refresh_s``.

    ``segments()`` gives the roughness segments; a source that returns the same list object, grown,
    (:class:`~gateway.store_follow.SegmentFollower`) has only the new ones indexed
    (:meth:`PreviewIndex.extended`), and nothing when it did not grow.
    ``clusters(now)`` gives the main clusters maintained through ``now``.  Without :meth:`start`
    the refresh runs inside :meth:`get` when due; after it, a thread of its own refreshes and
    :meth:`get` only reads the latest view, so a refresh never holds up an answer to a car.  A
    refresh that fails (the store away) keeps the last view and is logged.
    """

    thread_name = "preview-refresh"

    def __init__(self, segments: Callable[[], list[dict]], clusters: Callable[[float], list[dict]],
                 cfg: PreviewConfig | None = None, refresh_s: float = 10.0,
                 clock: Callable[[], float] = time.time) -> None:
        super().__init__(refresh_s, clock)
        self._segments, self._clusters = segments, clusters
        self.cfg = cfg or PreviewConfig()
        self._seen_list: list[dict] | None = None           # the segment list indexed, and its length then
        self._seen_len = 0
        self._view: tuple[PreviewIndex, list[dict]] = (PreviewIndex([], self.cfg), [])

    @property
    def index(self) -> PreviewIndex:
        return self._view[0]

    @property
    def clusters(self) -> list[dict]:
        return self._view[1]

    def _refresh(self, now: float) -> None:
        t0 = time.perf_counter()
        segs = self._segments()
        index = self._view[0]
        if segs is self._seen_list and self._seen_len < len(segs):
            index = index.extended(segs[self._seen_len:])         # the same list, grown: index the new ones
        elif segs is not self._seen_list or self._seen_len != len(segs):
            index = PreviewIndex(segs, self.cfg)
        self._seen_list, self._seen_len = segs, len(segs)         # held, so its identity means the same list
        clusters = self._clusters(now)
        self._view = (index, clusters)          # one assignment: a reader sees the old view or the new
        log.info("road preview: %d segments, %d main clusters (%.2f s)", len(index), len(clusters),
                 time.perf_counter() - t0)

    def get(self, now: float) -> tuple[PreviewIndex, list[dict]]:
        self.due(now)
        return self._view


@dataclass
class ResponderStats:
    received: int = 0
    answered: int = 0
    refused: Counter = field(default_factory=Counter)
    modes: Counter = field(default_factory=Counter)      # answers per mode
    coverage_sum: float = 0.0                            # preview coverage, summed over the answers
    compute_s: list = field(default_factory=list)

    def as_dict(self) -> dict:
        c = sorted(self.compute_s)
        p = lambda q: round(1000 * c[min(len(c) - 1, int(q * len(c)))], 2) if c else None
        return {"received": self.received, "answered": self.answered, "refused": dict(self.refused),
                "modes": dict(self.modes),
                "mean_coverage": round(self.coverage_sum / self.answered, 3) if self.answered else None,
                "compute_ms_p50": p(0.5), "compute_ms_p99": p(0.99)}


class Responder(SubscriberThread, ABC):
    """A request/answer worker on a shared subscription: ``…/up/{kind_in}`` in, ``…/{vid}/down/{kind_out}``
    out (QoS 1); :meth:`answer` turns one request into its answer (or None, the reason counted)."""

    kind_in = ""
    kind_out = ""

    def __init__(self, broker: BrokerConfig, group: str, worker_id: str, clock: Callable[[], float]) -> None:
        super().__init__(broker)
        self.group, self.worker_id, self.clock = group, worker_id, clock
        self.thread_name = f"{group}-{worker_id}"
        self.stats = ResponderStats()

    @abstractmethod
    def answer(self, topic: str, payload: bytes, now: float) -> dict | None:
        """The answer to one request (with its ``vehicle_id``), or None with the reason counted."""

    def _refuse(self, reason: str, topic: str) -> None:
        self.stats.refused[reason.split(":")[0]] += 1
        if sum(self.stats.refused.values()) <= 100:
            log.warning("%s on %s not answered: %s", self.kind_in, topic, reason)

    def _decode(self, topic: str, payload: bytes):
        """The JSON object of a request, or None (refused: too large, not JSON)."""
        self.stats.received += 1
        if len(payload) > contract.MAX_PAYLOAD_BYTES:
            self._refuse(f"too large: {len(payload)} bytes", topic)
            return None
        try:
            return json.loads(payload)
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            self._refuse(f"not JSON: {exc}", topic)
            return None

    def _sent(self, msg: dict) -> None:
        """Stamp an answer just before it goes out (subclasses add their fields)."""

    def _run(self) -> None:
        def on_message(c, msg):
            out = self.answer(msg.topic, msg.payload, self.clock())
            if out is None:
                return
            self._sent(out)
            c.publish(contract.down(out["vehicle_id"], self.kind_out), dumps(out), qos=1, properties=json_properties())
            self.stats.answered += 1

        self._serve(f"v2c2v-{self.group}-{self.worker_id}", [contract.shared_ingest(self.group, self.kind_in)],
                    on_message, poll_s=0.02)


class ModeResponder(Responder):
    kind_in, kind_out = "mode_request", "mode"

    def __init__(self, broker: BrokerConfig, source: PreviewSource, qc: QuarterCar, l1: float,
                 cfg: ModeServiceConfig | None = None, group: str = "modes", worker_id: str = "m1",
                 clock: Callable[[], float] = time.time, reset_table=None) -> None:
        super().__init__(broker, group, worker_id, clock)
        self.source, self.qc, self.l1 = source, qc, l1
        self.reset_table = reset_table
        self.cfg = cfg or ModeServiceConfig()

    def answer(self, topic: str, payload: bytes, now: float) -> dict | None:
        """The command for one request, or None (reason counted)."""
        obj = self._decode(topic, payload)
        if obj is None:
            return None
        try:
            req = parse_request(obj)
        except ModeRequestError as exc:
            self._refuse(f"invalid: {exc}", topic)
            return None
        if contract.vehicle_of(topic) != req["vehicle_id"]:
            self._refuse(f"vehicle mismatch: topic {contract.vehicle_of(topic)!r}", topic)
            return None
        t0 = time.perf_counter()
        index, clusters = self.source.get(now)
        dist = preview_distance(self.cfg, req["speed_mps"], max(0.0, now - req["t_v2c"]))
        preview = index.query(req["lat"], req["lon"], req["heading_deg"], dist, clusters, self.cfg.gps_sigma_m)
        try:
            dec = decide(req, preview, self.qc, self.l1, now, self.cfg, self.reset_table)
        except ModeRequestError as exc:
            self._refuse(f"unanswerable: {exc}", topic)
            return None
        self.stats.compute_s.append(time.perf_counter() - t0)
        if len(self.stats.compute_s) > 100_000:
            del self.stats.compute_s[:50_000]
        self.stats.coverage_sum += dec.coverage
        self.stats.modes[dec.mode] += 1
        return dec.command

    def _sent(self, cmd: dict) -> None:
        sent = self.clock()
        cmd["t_c2v"] = sent
        cmd["valid_from"] = min(cmd["valid_from"], sent)
