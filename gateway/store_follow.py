"""Followers of the report store: what the cloud's workers read from it, taken as it arrives
instead of read whole at every refresh.

``gateway modes`` used to rebuild its view of the road every 10 s from everything stored: every
report through ARSCA again and every roughness segment read and parsed again, on the thread that
answers the cars (8.3 s for the 292k reports of a month in a city, so the request that met a
refresh was answered too late to be used). A follower keeps its map (a
:class:`~gateway.clustering.service.ClusterService`) and its segments, and at each refresh takes
only the rows stored since the last one.

Rows are taken by their ``received`` stamp (the ingest's clock when it stored them). Two ingest
workers' clocks differ a little, and in PostgreSQL a transaction may commit after a later-stamped
one, so each refresh reads again the last ``overlap_s`` and skips the ids it already took: a row is
taken once, and one that commits up to ``overlap_s`` late is not missed.
"""
from __future__ import annotations

import json
import logging
from typing import Any, Callable

from gateway.clustering.arsca import ArscaConfig

log = logging.getLogger(__name__)

Fetch = Callable[[float | None], list[tuple[float, str, Any]]]
OVERLAP_S = 300.0       #: how far back each read looks again (clock differences, late commits)


class ArrivalCursor:
    """Take each row of ``fetch(since)`` (rows ``(received, id, payload)`` stored at or after ``since``)
    once, in the order they arrived.  A payload of JSON text is decoded only when taken (the overlap
    reads rows again that were taken before)."""

    def __init__(self, fetch: Fetch, overlap_s: float = OVERLAP_S) -> None:
        if not overlap_s >= 0:
            raise ValueError(f"overlap: must be >= 0 s, got {overlap_s}")
        self.fetch, self.overlap_s = fetch, float(overlap_s)
        self.latest: float | None = None        # the latest ``received`` taken
        self._taken: dict[str, float] = {}      # ids taken within the overlap, with their stamps
        self.taken = 0

    def note(self, received: float, keys: list[str]) -> None:
        """Rows taken by other means (the live ingest adds what it stores), so a later :meth:`take`
        skips them."""
        for k in keys:
            self._taken[k] = received
        if keys:
            self.latest = received if self.latest is None else max(self.latest, received)
            self._forget_old()
        self.taken += len(keys)

    def state(self) -> dict:
        """Where the cursor stands (JSON-able), for a checkpoint."""
        return {"latest": self.latest, "taken": dict(self._taken), "overlap_s": self.overlap_s}

    def load_state(self, st: dict) -> None:
        self.latest = None if st["latest"] is None else float(st["latest"])
        self._taken = {str(k): float(v) for k, v in st["taken"].items()}

    def _forget_old(self) -> None:
        if self.latest is not None:          # the ids the next read cannot return again
            keep = self.latest - self.overlap_s
            self._taken = {k: r for k, r in self._taken.items() if r >= keep}

    def take(self) -> list[dict]:
        since = None if self.latest is None else self.latest - self.overlap_s
        new = []
        for received, key, obj in self.fetch(since):
            if key in self._taken:
                continue
            self._taken[key] = received
            new.append(json.loads(obj) if isinstance(obj, (str, bytes)) else obj)
            self.latest = received if self.latest is None else max(self.latest, received)
        self._forget_old()
        self.taken += len(new)
        return new


class MapFollower:
    """The store's anomaly map, the reports added as they arrive (the first read in time order, as
    :meth:`ClusterService.rebuild` replays them; later ones in their order of arrival, as the live
    ``gateway serve`` adds them)."""

    def __init__(self, store, cfg: ArscaConfig | None = None, overlap_s: float = OVERLAP_S) -> None:
        from gateway.clustering.service import ClusterService
        self.service = ClusterService(cfg)
        self.cursor = ArrivalCursor(store.reports_received_since, overlap_s)

    def features(self, now: float) -> list[dict]:
        """The main clusters after the reports stored since the last call, maintained through ``now``."""
        first = self.cursor.latest is None
        new = self.cursor.take()
        if first:
            new.sort(key=lambda r: (float(r["time"]), r["report_id"]))
        if new:
            self.service.add_many(new)
        self.service.advance_to(now)
        return self.service.features(kind="main")


class SegmentFollower:
    """The store's roughness segments, kept in memory and grown as they arrive.  ``segments()``
    returns the same list each time, grown when new ones came (so a reader can tell it unchanged)."""

    def __init__(self, store, overlap_s: float = OVERLAP_S) -> None:
        self.cursor = ArrivalCursor(store.segments_received_since, overlap_s)
        self._segments: list[dict] = []

    def segments(self) -> list[dict]:
        self._segments.extend(self.cursor.take())
        return self._segments
