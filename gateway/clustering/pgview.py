"""The HTTP API's view of the shared PostgreSQL map (``gateway serve --shared-map postgresql://…``).

With several ingest workers the map lives in PostgreSQL (:mod:`gateway.clustering.pgmap`), and every
API process reads that one map, whichever worker took a report.  :class:`PgMapView` answers what the
API asks of the one-process :class:`~gateway.clustering.service.ClusterService` (features by box
and kind, one cluster, a repair, the counts), from a snapshot of the whole map, read again when it
is older than ``cache_s``. Like the one-process map, its days are the reports' days: a cluster is
caught up through the day before the latest report's (one read is about 80 ms for a city's 2,600
clusters: ``benchmarks/map_tiles.py --pg``).  Its one connection is used under a lock (FastAPI
runs handlers in threads).
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Callable

from gateway.clustering.pgmap import PgClusterMap


@dataclass
class ViewStats:
    reports: int = 0          # reports in the shared map (applied ids)
    repaired: int = 0         # repairs marked through this process


class PgMapView:
    def __init__(self, cmap: PgClusterMap, cache_s: float = 2.0, clock: Callable[[], float] = time.time) -> None:
        if not cache_s >= 0:
            raise ValueError(f"cache: must be >= 0 s, got {cache_s}")
        self.cmap, self.cache_s, self.clock = cmap, float(cache_s), clock
        self.lock = threading.Lock()
        self.stats = ViewStats()
        self._at: float | None = None
        self._all: list[dict] = []

    def _snapshot(self) -> list[dict]:
        now = self.clock()
        with self.lock:
            if self._at is None or now - self._at >= self.cache_s:
                self._all = self.cmap.features(kind=None)      # the map's days are its reports' (as serve's)
                self.stats.reports = int(self.cmap._live().execute("SELECT COUNT(*) FROM map_reports").fetchone()[0])
                self._at = now
            return self._all

    def features(self, bbox: tuple[float, float, float, float] | None = None, kind: str | None = "main") -> list[dict]:
        out = []
        for f in self._snapshot():
            if kind is not None and f["properties"]["kind"] != kind:
                continue
            if bbox is not None:
                lon, lat = f["geometry"]["coordinates"][:2]
                if not (bbox[0] <= lon <= bbox[2] and bbox[1] <= lat <= bbox[3]):
                    continue
            out.append(f)
        return out

    def feature(self, cluster_id: str) -> dict | None:
        return next((f for f in self._snapshot() if f["properties"]["cluster_id"] == cluster_id), None)

    def mark_repaired(self, cluster_id: str) -> bool:
        from gateway.clustering.service import _parse_id
        cid = _parse_id(cluster_id)
        if cid is None:
            return False
        with self.lock:
            ok = self.cmap.mark_repaired(cid)
            if ok:
                self.stats.repaired += 1
                self._at = None             # the next read sees it
        return ok

    def counts(self) -> dict[str, int]:
        feats = self._snapshot()
        main = sum(f["properties"]["kind"] == "main" for f in feats)
        return {"main": main, "outlier": len(feats) - main}

    def event_counts(self) -> dict[str, int]:
        """What the shared map can say of itself: the assisted reports its clusters hold (the events
        of promotion, demotion … are each worker's, not kept in the database)."""
        return {"assisted": sum(int(f["properties"].get("assisted_count", 0)) for f in self._snapshot())}
