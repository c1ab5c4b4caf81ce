"""Keep the cloud's map fresh in the live runtime: ``onboard run --known-clusters URL --known-refresh-s S``.

A background thread fetches the cluster snapshot every ``period_s`` (:func:`onboard.known_map.load_cluster_map`)
and leaves the newest map in a one-slot mailbox; the loop thread takes it at a tick
(:meth:`MapRefresher.apply_pending`, called from the runtime's ``on_tick`` hook), so the pipeline is
only ever touched from the loop. A fetch that fails (no network, HTTP error, a broken snapshot) is
logged and the car keeps the map it has: a map only lowers the decision threshold at confirmed
anomalies, so an old one is never less safe than none, and a car that never got one detects as
without the cloud.
"""
from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from onboard.detection.known import KnownAnomalies
from onboard.errors import ConfigError
from onboard.known_map import MapLoad, load_cluster_map

log = logging.getLogger(__name__)


@dataclass
class RefreshStats:
    fetched: int = 0          # snapshots fetched and parsed
    failed: int = 0           # fetches that failed (the map in use kept)
    applied: int = 0          # maps handed to the pipeline


class MapRefresher:
    """Fetch ``source`` every ``period_s`` in a daemon thread; hand the newest map to the loop."""

    def __init__(self, source: str | Path, period_s: float, timeout_s: float = 10.0,
                 load: Callable[[str | Path, float], MapLoad] = load_cluster_map) -> None:
        if not period_s > 0:
            raise ConfigError(f"--known-refresh-s: must be > 0, got {period_s}")
        self.source = source
        self.period_s = float(period_s)
        self.timeout_s = min(float(timeout_s), self.period_s)
        self._load = load
        self._lock = threading.Lock()
        self._pending: KnownAnomalies | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.stats = RefreshStats()

    def start(self) -> "MapRefresher":
        self._thread = threading.Thread(target=self._run, name="known-map-refresh", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=self.timeout_s + 1.0)

    def fetch_once(self) -> bool:
        """One fetch; the map waits for the loop. False (logged) if it failed."""
        try:
            got = self._load(self.source, self.timeout_s)
        except ConfigError as exc:
            self.stats.failed += 1
            log.warning("the cloud's map was not refreshed (the one in use is kept): %s", exc)
            return False
        with self._lock:
            self._pending = got.known
        self.stats.fetched += 1
        return True

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            try:
                self.fetch_once()
            except Exception:      # noqa: BLE001 - a surprise must not end the refresh: log it, keep the map
                self.stats.failed += 1
                log.exception("the cloud's map was not refreshed (the one in use is kept)")

    def take(self) -> KnownAnomalies | None:
        """The newest fetched map not yet taken, or None."""
        with self._lock:
            known, self._pending = self._pending, None
        return known

    def apply_pending(self, pipeline) -> bool:
        """In the loop thread: give the pipeline the newest map if one came. True if one was applied."""
        known = self.take()
        if known is None:
            return False
        pipeline.set_known_anomalies(known)
        self.stats.applied += 1
        return True
