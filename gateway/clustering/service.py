"""The anomaly map as a service: ARSCA fed report by report, read as GeoJSON, maintained by agencies.

Thread-safe (one lock) so ingest workers and HTTP handlers share it.  Days are
UTC days of the report times (day 1 = the first report's); crossing a midnight
runs the end-of-day maintenance first.  The cluster state survives restarts by
replaying the durable report store (:meth:`rebuild`): ARSCA is deterministic,
so the same reports in the same order give the same map.  A road agency can
mark a cluster repaired: it leaves the main map at once and is pruned
``T_o`` days later unless reports bring it back.
"""
from __future__ import annotations

import dataclasses
import math
import threading
from dataclasses import dataclass
from typing import Callable

from gateway.cluster_cli import DAY, assisted_report, cluster_feature
from gateway.clustering.arsca import Arsca, ArscaConfig
from gateway.clustering.checkpoint import CheckpointError, arsca_state, restore_arsca
from gateway.store_follow import OVERLAP_S, ArrivalCursor


@dataclass
class ServiceStats:
    reports: int = 0
    late: int = 0
    repaired: int = 0


class ClusterService:
    def __init__(self, cfg: ArscaConfig | None = None) -> None:
        self.arsca = Arsca(cfg or ArscaConfig())
        self.lock = threading.Lock()
        self.stats = ServiceStats()
        self.day0_epoch: float | None = None
        self.cur_day: int | None = None
        # the reports' arrival in the store (their ``received`` stamps), so a checkpoint knows where
        # to take up the store again after a restart (:meth:`checkpoint`, :meth:`restore`)
        self.arrived = ArrivalCursor(lambda since: [], OVERLAP_S)
        #: called (outside the lock) after a change no stored report carries, a repair: so the server
        #: can save a checkpoint at once and the change survives a restart
        self.on_change: Callable[[], None] | None = None

    def add(self, rep: dict) -> int:
        with self.lock:
            return self._add(rep)

    def add_many(self, reps: list[dict], received: float | None = None) -> None:
        """Add reports in order; ``received``: the store's stamp on them (the live ingest's), noted for
        the next checkpoint."""
        with self.lock:
            for r in reps:
                self._add(r)
            if received is not None:
                self.arrived.note(received, [r["report_id"] for r in reps if "report_id" in r])

    def checkpoint(self) -> dict:
        """The whole state as JSON-able data (:mod:`gateway.clustering.checkpoint`), consistent: taken
        under the lock, with the store's arrival stamps it has taken up to."""
        with self.lock:
            return {"arsca": arsca_state(self.arsca), "day0_epoch": self.day0_epoch, "cur_day": self.cur_day,
                    "stats": dataclasses.asdict(self.stats), "arrived": self.arrived.state()}

    @classmethod
    def restore(cls, state: dict, cfg: ArscaConfig | None = None) -> "ClusterService":
        """The service a :meth:`checkpoint` saved; :class:`CheckpointError` if it cannot be."""
        svc = cls(cfg)
        try:
            svc.arsca = restore_arsca(state["arsca"], svc.arsca.cfg)
            svc.day0_epoch, svc.cur_day = state["day0_epoch"], state["cur_day"]
            svc.stats = ServiceStats(**state["stats"])
            svc.arrived.load_state(state["arrived"])
        except (KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(f"checkpoint: {exc}") from None
        return svc

    def take_up(self, store) -> int:
        """Add, in their order of arrival, the reports the store got since the state was saved (the
        last ``OVERLAP_S`` read again, the ids already taken skipped); how many."""
        self.arrived.fetch = store.reports_received_since
        new = self.arrived.take()
        self.add_many(new)
        return len(new)

    def _add(self, rep: dict) -> int:
        t = float(rep["time"])
        if self.day0_epoch is None or self.cur_day is None:      # the first report (both set together)
            self.day0_epoch = math.floor(t / DAY) * DAY
            self.cur_day = 1
        day = int((t - self.day0_epoch) // DAY) + 1
        while day > self.cur_day:
            self.arsca.end_of_day(self.cur_day)
            self.cur_day += 1
        if day < self.cur_day:
            self.stats.late += 1
            day = self.cur_day
        self.stats.reports += 1
        return self.arsca.add(day, float(rep["lon"]), float(rep["lat"]), rep.get("label", ""), assisted_report(rep))

    def advance_to(self, now: float) -> None:
        """Run the maintenance of every UTC midnight passed by ``now`` (a clock tick from the server)."""
        with self.lock:
            if self.day0_epoch is None:
                return
            day = int((now - self.day0_epoch) // DAY) + 1
            while self.cur_day is not None and day > self.cur_day:
                self.arsca.end_of_day(self.cur_day)
                self.cur_day += 1

    def features(self, bbox: tuple[float, float, float, float] | None = None, kind: str | None = "main") -> list[dict]:
        with self.lock:
            out = []
            for c in sorted(self.arsca.snapshot(), key=lambda c: c.cid):
                if kind == "main" and c.kind != "m" or kind == "outlier" and c.kind != "o":
                    continue
                if bbox is not None:
                    lo0, la0, lo1, la1 = bbox
                    if not (lo0 <= c.v[0] <= lo1 and la0 <= c.v[1] <= la1):
                        continue
                out.append(cluster_feature(self.arsca, c, self.day0_epoch or 0.0))
            return out

    def feature(self, cluster_id: str) -> dict | None:
        cid = _parse_id(cluster_id)
        with self.lock:
            c = self.arsca.clusters.get(cid) if cid is not None else None
            if c is None or cid is None:
                return None
            if self.arsca.day is not None:
                self.arsca._catch_up(c, self.arsca.day)
            c = self.arsca.clusters.get(cid)
            return cluster_feature(self.arsca, c, self.day0_epoch or 0.0) if c else None

    def mark_repaired(self, cluster_id: str) -> bool:
        cid = _parse_id(cluster_id)
        with self.lock:
            c = self.arsca.clusters.get(cid) if cid is not None else None
            if c is None:
                return False
            c.kind = "o"
            c.demoted_day = self.cur_day or 0
            c.since_demotion = 0
            c.w = min(c.w, self.arsca.cfg.h_m * 0.5)
            self.stats.repaired += 1
        if self.on_change is not None:
            self.on_change()
        return True

    def rebuild(self, store) -> int:
        """Replay every stored report in time order (the state after a restart without a checkpoint),
        noting their arrival so a checkpoint saved later knows where the store stood."""
        if not hasattr(store, "reports_received_since"):
            rows = store.all_reports() if hasattr(store, "all_reports") else []
            self.add_many(rows)
            return len(rows)
        self.arrived.fetch = store.reports_received_since
        rows = self.arrived.take()
        rows.sort(key=lambda r: (float(r["time"]), r["report_id"]))
        self.add_many(rows)
        return len(rows)

    def event_counts(self) -> dict[str, int]:
        """The map's counters for ``/metrics``: assisted reports and the promotion, demotion, pruning
        and merge events since the process started."""
        st = self.arsca.stats
        return {"assisted": st.assisted, "promoted": st.promoted, "demoted": st.demoted, "pruned": st.pruned,
                "merged": st.merged}

    def counts(self) -> dict[str, int]:
        with self.lock:
            cl = self.arsca.snapshot()
            return {"main": sum(c.kind == "m" for c in cl), "outlier": sum(c.kind == "o" for c in cl)}


def _parse_id(cluster_id: str) -> int | None:
    if not isinstance(cluster_id, str) or not cluster_id.startswith("c-"):
        return None
    try:
        return int(cluster_id[2:])
    except ValueError:
        return None


class MapSink:
    """Ingest sink: store the report durably, then feed the map (only reports new to the store)."""

    def __init__(self, store, service: ClusterService) -> None:
        self.store, self.service = store, service

    def put(self, report: dict, received: float) -> bool:
        return self.put_many([report], received)[0]

    def put_many(self, reports: list[dict], received: float) -> list[bool]:
        oks = self.store.put_many(reports, received)
        self.service.add_many([r for r, ok in zip(reports, oks) if ok], received=received)
        return oks

    def count(self) -> int:
        return self.store.count()
