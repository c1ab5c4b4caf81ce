"""A view of the cloud's data kept fresh by a thread of its own, so that the workers that answer
the cars read the latest view and never wait for a refresh (the mode service's road preview, the
route service's road network)."""
from __future__ import annotations

import logging
import threading
import time
from abc import ABC, abstractmethod
from typing import Callable

log = logging.getLogger(__name__)


class PeriodicRefresh(ABC):
    """:meth:`refresh` every ``refresh_s``: inside :meth:`due` when not started (tests, benchmarks),
    in a thread of its own after :meth:`start`.  A refresh that fails keeps the last view and is
    counted and logged; the next one tries again."""

    thread_name = "refresh"

    def __init__(self, refresh_s: float, clock: Callable[[], float] = time.time) -> None:
        if not refresh_s > 0:
            raise ValueError(f"refresh period: must be > 0 s, got {refresh_s}")
        self.refresh_s, self.clock = float(refresh_s), clock
        self._at: float | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.refreshes = self.failures = 0
        self.last_refresh_s = 0.0

    @abstractmethod
    def _refresh(self, now: float) -> None:
        """Build the new view and swap it in with one assignment (a reader sees the old or the new)."""

    def refresh(self, now: float) -> None:
        t0 = time.perf_counter()
        self._refresh(now)
        self._at = now
        self.refreshes += 1
        self.last_refresh_s = time.perf_counter() - t0

    def due(self, now: float) -> None:
        """Refresh here if not started and the period has passed (started: the thread does it)."""
        if self._thread is None and (self._at is None or now - self._at >= self.refresh_s):
            self.refresh(now)

    def start(self):
        """Refresh now, then every ``refresh_s`` in a thread of its own."""
        self.refresh(self.clock())
        self._thread = threading.Thread(target=self._run, name=self.thread_name, daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=30)

    def _run(self) -> None:
        while not self._stop.wait(self.refresh_s):
            try:
                self.refresh(self.clock())
            except Exception:   # noqa: BLE001 - the store away: keep the last view, try again
                self.failures += 1
                log.exception("%s: refresh failed; answering from the last view", self.thread_name)
