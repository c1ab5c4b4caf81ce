"""Keep the cloud's map fresh in the live runtime: ``onboard run --known-clusters URL --known-refresh-s S``.

A background thread fetches the cluster snapshot every ``period_s`` (:func:`onboard.known_map.load_cluster_map`)
and leaves the newest map in a one-slot mailbox; the loop thread takes it at a tick
(:meth:`MapRefresher.apply_pending`, called from the runtime's ``on_tick`` hook), so the pipeline is
only ever touched from the loop. A fetch that fails (no network, HTTP error, a broken snapshot) is
logged and the car keeps the map it has: a map only lowers the decision threshold at confirmed
anomalies, so an old one is never less safe than none, and a car that never got one detects as
without the cloud.

At start (:func:`map_at_start`) a car must not wait for the network, nor refuse to run without it:
ignition is often where there is none. A URL that cannot be fetched then gives the map cached by the
last good fetch (``--known-cache FILE``), or no map; with a refresher the first fetch runs at once in
its thread, and the car starts on the cache meanwhile. A *file* source is configuration: a broken one
is refused as before, and it takes no cache.
"""
from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from onboard.detection.known import KnownAnomalies
from onboard.errors import ConfigError
from onboard.known_map import MapLoad, is_url, load_cluster_map, write_map_cache

log = logging.getLogger(__name__)


@dataclass
class RefreshStats:
    fetched: int = 0          # snapshots fetched and parsed
    failed: int = 0           # fetches that failed (the map in use kept)
    applied: int = 0          # maps handed to the pipeline
    cached: int = 0           # fetched snapshots written to the cache
    cache_errors: int = 0     # ... that could not be written (logged; the map is still used)


def _cache(cache: str | Path | None, got: MapLoad, stats: RefreshStats | None = None) -> None:
    if cache is None or not got.body:
        return
    try:
        write_map_cache(cache, got.body)
        if stats is not None:
            stats.cached += 1
    except OSError as exc:
        if stats is not None:
            stats.cache_errors += 1
        log.warning("the cloud's map could not be cached at %s: %s", cache, exc.strerror or exc)


def map_at_start(source: str | Path, cache: str | Path | None = None, timeout_s: float = 10.0, fetch: bool = True,
                 load: Callable[[str | Path, float], MapLoad] = load_cluster_map) -> KnownAnomalies | None:
    """The map a live car starts with (module docstring). ``fetch=False``: do not try the network
    (a refresher fetches at once), take the cache. None: start without a map, said in the log."""
    if not is_url(source):
        return load(source, timeout_s).known                  # a file: a broken one is refused
    if fetch:
        try:
            got = load(source, timeout_s)
            _cache(cache, got)
            return got.known
        except ConfigError as exc:
            log.warning("the cloud's map could not be fetched at start: %s", exc)
    return start_on_cache(cache, "" if fetch else " until the first fetch", load)


def start_on_cache(cache: str | Path | None, until: str = "",
                   load: Callable[[str | Path, float], MapLoad] = load_cluster_map) -> KnownAnomalies | None:
    """The map cached at ``cache`` for a start without the cloud, or None; a missing or broken cache
    is logged, never refused (it is the car's own file, not its configuration)."""
    if cache is not None and Path(cache).exists():
        try:
            got = load(cache, 10.0)
            age_h = max(time.time() - Path(cache).stat().st_mtime, 0.0) / 3600.0
            log.warning("starting on the cloud's map cached at %s (%.1f h old)%s", cache, age_h, until)
            return got.known
        except (ConfigError, OSError) as exc:
            log.warning("the cached map is not usable: %s", exc)
    log.warning("starting without the cloud's map: the car detects as it does without the cloud%s", until)
    return None


class MapRefresher:
    """Fetch ``source`` every ``period_s`` in a daemon thread; hand the newest map to the loop."""

    def __init__(self, source: str | Path, period_s: float, timeout_s: float = 10.0,
                 load: Callable[[str | Path, float], MapLoad] = load_cluster_map,
                 cache: str | Path | None = None) -> None:
        """``cache``: write every good snapshot there (for :func:`map_at_start` next time)."""
        if not period_s > 0:
            raise ConfigError(f"--known-refresh-s: must be > 0, got {period_s}")
        self.source = source
        self.cache = cache
        self.period_s = float(period_s)
        self.timeout_s = min(float(timeout_s), self.period_s)
        self._load = load
        self._lock = threading.Lock()
        self._pending: KnownAnomalies | None = None
        self._stop = threading.Event()
        self._fetch_now = False
        self._thread: threading.Thread | None = None
        self.stats = RefreshStats()

    def start(self, fetch_now: bool = False) -> "MapRefresher":
        """Run the thread; ``fetch_now``: its first fetch at once, not one period on."""
        self._fetch_now = fetch_now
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
        _cache(self.cache, got, self.stats)
        return True

    def _run(self) -> None:
        wait = 0.0 if self._fetch_now else self.period_s
        while not self._stop.wait(wait):
            wait = self.period_s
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


class MapCacheWriter:
    """Write the map a live car holds to ``path`` off the loop thread (``--cloud-map --known-cache``).

    The loop hands over the newest snapshot (:meth:`offer`, bytes, never blocking); a daemon thread
    writes it atomically (:func:`~onboard.known_map.write_map_cache`). An older snapshot that was
    not yet written is replaced, and a write that fails is logged and counted, never raised."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._lock = threading.Lock()
        self._pending: bytes | None = None
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.written = 0
        self.errors = 0

    def start(self) -> "MapCacheWriter":
        self._thread = threading.Thread(target=self._run, name="known-map-cache", daemon=True)
        self._thread.start()
        return self

    def offer(self, body: bytes) -> None:
        with self._lock:
            self._pending = body
        self._wake.set()

    def _write_pending(self) -> None:
        with self._lock:
            body, self._pending = self._pending, None
        if body is None:
            return
        try:
            write_map_cache(self.path, body)
            self.written += 1
        except OSError as exc:
            self.errors += 1
            log.warning("the cloud's map could not be cached at %s: %s", self.path, exc.strerror or exc)

    def _run(self) -> None:
        while not self._stop.is_set():
            self._wake.wait()
            self._wake.clear()
            self._write_pending()

    def stop(self) -> None:
        """Write what is pending, then end the thread."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self._write_pending()
