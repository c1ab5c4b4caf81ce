"""Cloud side of the link: ingest workers on an MQTT 5 shared subscription.

Each worker subscribes to ``$share/{group}/v2c2v/v1/veh/+/up/report`` (QoS 1,
persistent session), so the broker splits reports among the workers and keeps
them while a worker is away; with a ``segment_sink`` also to
``…/up/roughness``, the roughness segments the road preview is built from
(checked against :func:`gateway.preview.records.validate_segment`).  Every payload is checked — size limit, JSON, the
report contract, the topic's vehicle equal to the report's ``vehicle_id``, a
per-vehicle rate limit — and refused with a counted reason, the worker going
on; a valid report goes to the sink, which keeps each ``report_id`` once.  The
rate limit only stops abuse: a subscriber cannot refuse a QoS 1 message (the
vehicle has already deleted it on the broker's PUBACK), so a rate-limited report
is lost — the defaults let a long outage's backlog through (bursts of 20,000)
and drop, counted, only a sustained flood above 500 reports/s.  paho
acknowledges a QoS 1 message after ``on_message`` returns, so a report is
stored before its PUBACK: the worker acknowledges manually (paho ``manual_ack``)
after committing a batch of reports in one transaction — one fsync per batch,
not per report.
"""
from __future__ import annotations

import json
import logging
import time
from collections import Counter
from dataclasses import dataclass, field


from gateway.link import contract
from gateway.link.subscriber import SubscriberThread
from gateway.link.uploader import BrokerConfig
from gateway.preview.records import SegmentError, validate_segment
from gateway.store import ReportSink
from onboard.reports import ReportError, validate_report

log = logging.getLogger(__name__)


@dataclass
class IngestStats:
    received: int = 0
    stored: int = 0
    duplicates: int = 0
    segments_stored: int = 0
    refused: Counter = field(default_factory=Counter)

    def as_dict(self) -> dict:
        return {"received": self.received, "stored": self.stored, "duplicates": self.duplicates,
                "segments_stored": self.segments_stored, "refused": dict(self.refused)}


class RateLimiter:
    """Token bucket per vehicle: ``rate`` reports/s, bursts of ``burst``."""

    def __init__(self, rate: float, burst: float) -> None:
        self.rate, self.burst = rate, burst
        self._b: dict[str, tuple[float, float]] = {}

    def allow(self, key: str, now: float) -> bool:
        tokens, t = self._b.get(key, (self.burst, now))
        tokens = min(self.burst, tokens + (now - t) * self.rate)
        if tokens < 1.0:
            self._b[key] = (tokens, now)
            return False
        self._b[key] = (tokens - 1.0, now)
        return True


class IngestWorker(SubscriberThread):
    def __init__(self, broker: BrokerConfig, sink: ReportSink, group: str = "ingest", worker_id: str = "w1",
                 rate_per_vehicle: float = 500.0, burst: float = 20_000.0,
                 max_payload: int = contract.MAX_PAYLOAD_BYTES, segment_sink=None) -> None:
        super().__init__(broker)
        self.sink, self.group, self.worker_id = sink, group, worker_id
        self.segment_sink = segment_sink        # has put_segments_many(list, received); None: reports only
        self.thread_name = f"ingest-{worker_id}"
        self.stats = IngestStats()
        self.limiter = RateLimiter(rate_per_vehicle, burst)
        self.max_payload = max_payload

    def _refuse(self, reason: str, topic: str) -> None:
        self.stats.refused[reason.split(":")[0]] += 1
        if sum(self.stats.refused.values()) <= 100:
            log.warning("refused a payload on %s: %s", topic, reason)

    def check(self, topic: str, payload: bytes, now: float) -> dict | None:
        """Validate one message; the report (or segment), or None (refused and counted)."""
        self.stats.received += 1
        if len(payload) > self.max_payload:
            self._refuse(f"too large: {len(payload)} bytes > {self.max_payload}", topic)
            return None
        try:
            obj = json.loads(payload)
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            self._refuse(f"not JSON: {exc}", topic)
            return None
        try:
            if topic.endswith("/up/roughness"):
                rep = validate_segment(obj)
            else:
                rep = validate_report(obj, now=now)
        except (ReportError, SegmentError) as exc:
            self._refuse(f"invalid: {exc}", topic)
            return None
        vid = contract.vehicle_of(topic)
        if vid is None or vid != rep["vehicle_id"]:
            self._refuse(f"vehicle mismatch: topic {vid!r}, report {rep['vehicle_id']!r}", topic)
            return None
        if not self.limiter.allow(vid, now):
            self._refuse(f"rate limited: {vid}", topic)
            return None
        return rep

    def handle(self, topic: str, payload: bytes, now: float) -> None:
        """Validate and store one message at once (tests, and sinks without batches)."""
        rep = self.check(topic, payload, now)
        if rep is not None:
            self._store([rep], now)

    def _store(self, reps: list[dict], now: float) -> None:
        segs = [r for r in reps if "segment_id" in r and "report_id" not in r]
        if segs:
            reps = [r for r in reps if not ("segment_id" in r and "report_id" not in r)]
            self.stats.segments_stored += sum(self.segment_sink.put_segments_many(segs, now))
        if not reps:
            return
        many = getattr(self.sink, "put_many", None)
        results = many(reps, now) if many is not None else [self.sink.put(r, now) for r in reps]
        for ok in results:
            if ok:
                self.stats.stored += 1
            else:
                self.stats.duplicates += 1

    def _run(self) -> None:
        batch: list = []          # (mid, qos, report or None) received, not yet acknowledged

        def on_message(c, msg):
            batch.append((msg.mid, msg.qos, self.check(msg.topic, msg.payload, time.time())))

        def tick(client) -> bool:
            if not batch:
                return True
            todo, batch[:] = list(batch), []
            reps = [r for _, _, r in todo if r is not None]
            try:
                if reps:
                    self._store(reps, time.time())
            except Exception:   # not stored: not acknowledged; the broker redelivers after reconnect
                log.exception("ingest: storing a batch failed; reconnecting for redelivery")
                return False
            for mid, qos, _ in todo:
                if qos > 0:
                    client.ack(mid, qos)
            return True

        topics = [contract.shared_ingest(self.group)]
        if self.segment_sink is not None:
            topics.append(contract.shared_ingest(self.group, "roughness"))
        self._serve(f"v2c2v-ingest-{self.group}-{self.worker_id}", topics, on_message, tick, manual_ack=True,
                    on_session=batch.clear)
