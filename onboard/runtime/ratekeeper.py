"""A drift-free fixed-rate loop timer, after openpilot's ``common/realtime.py`` Ratekeeper.

Deadlines are absolute: tick k is due at ``t₀ + k·T``.  A late tick does not
shift the schedule (the next deadline is still on the grid); a tick that
starts after its deadline counts as an overrun; when the loop falls more than
``max_catchup`` periods behind, the missed ticks are skipped (counted) and the
loop rejoins the grid at the next future deadline, keeping its phase.

The clock and the sleep are passed in, so the same code runs on a simulated
clock in tests.  Statistics: lag (how late each tick started), jitter (the
deviation of the interval between tick starts from T), tick compute time.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np


@dataclass
class RateStats:
    """Lag, jitter and compute-time samples (seconds); a bounded ring of the last ``keep``."""

    keep: int = 100_000
    ticks: int = 0
    overruns: int = 0
    late_wakeups: int = 0     # overruns from a sleep the OS ended > 1 period late (Ratekeeper.wait)
    skipped: int = 0
    lag: list[float] = field(default_factory=list)
    jitter: list[float] = field(default_factory=list)
    compute: list[float] = field(default_factory=list)

    def _add(self, arr: list[float], v: float) -> None:
        arr.append(v)
        if len(arr) > self.keep:
            del arr[: len(arr) - self.keep]

    def summary(self) -> dict[str, float]:
        def pct(a: list[float], q: float) -> float:
            return float(np.percentile(a, q) * 1000) if a else float("nan")
        return {"ticks": self.ticks, "overruns": self.overruns, "late_wakeups": self.late_wakeups,
                "skipped_ticks": self.skipped,
                "lag_ms_p50": pct(self.lag, 50), "lag_ms_p99": pct(self.lag, 99),
                "lag_ms_max": float(max(self.lag) * 1000) if self.lag else float("nan"),
                "jitter_ms_p50": pct([abs(j) for j in self.jitter], 50),
                "jitter_ms_p99": pct([abs(j) for j in self.jitter], 99),
                "jitter_ms_max": float(max(abs(j) for j in self.jitter) * 1000) if self.jitter else float("nan"),
                "compute_ms_p50": pct(self.compute, 50), "compute_ms_p99": pct(self.compute, 99),
                "compute_ms_max": float(max(self.compute) * 1000) if self.compute else float("nan")}


class Ratekeeper:
    """Sleep until the next absolute deadline; count overruns; record lag and jitter."""

    def __init__(self, rate_hz: float, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep, max_catchup: int = 5) -> None:
        if not rate_hz > 0:
            raise ValueError(f"rate must be > 0, got {rate_hz}")
        self.interval = 1.0 / rate_hz
        self.clock = clock
        self.sleep = sleep
        self.max_catchup = max_catchup
        self.stats = RateStats()
        self._t0: float | None = None
        self._k = 0
        self._last_start: float | None = None
        self._work_start: float | None = None
        self._woke_late = False

    @property
    def started(self) -> bool:
        return self._t0 is not None

    @property
    def frame(self) -> int:
        """Index of the current tick on the grid."""
        return self._k

    def deadline(self, k: int | None = None) -> float:
        assert self._t0 is not None
        return self._t0 + (self._k if k is None else k) * self.interval

    def rephase(self, delay_s: float) -> None:
        """Move the grid ``delay_s`` later (``0 ≤ delay_s < T``): the next deadline and every one
        after it come that much later, so the loop can tick at a phase of its choosing (where no
        frame comes, :mod:`onboard.runtime.tickphase`; again when a message's clock drifts onto
        it).  The interval that holds the move is ``T + delay_s``; no tick is skipped or counted
        late for it."""
        if not 0.0 <= delay_s < self.interval:
            raise ValueError(f"rephase: delay must be in [0, {self.interval}), got {delay_s}")
        t0 = self.start() if self._t0 is None else self._t0
        self._t0 = t0 + delay_s
        if self._last_start is not None:
            self._last_start += delay_s       # the longer interval is the move, not jitter

    def start(self) -> float:
        """Fix the grid at now + T; return the first deadline."""
        self._t0 = self.clock() + self.interval
        self._k = 0
        return self._t0

    def wait(self) -> float:
        """Record the finished tick's compute time, sleep to the next deadline; return it.

        An overrun is a tick that starts more than a period after its deadline.  It
        counts as a *late wake-up* when it goes back to a sleep the OS ended more
        than a period late, with every tick since then computing in under a period
        (the catch-up ticks after one long stall count too); otherwise the work was
        too slow.
        """
        compute = None
        if self._t0 is None:
            self.start()
        else:
            if self._work_start is not None:
                compute = self.clock() - self._work_start
                self.stats._add(self.stats.compute, compute)
            self._k += 1
        now = self.clock()
        behind = now - self.deadline()
        if behind > self.max_catchup * self.interval:
            skip = int(math.floor(behind / self.interval))
            self.stats.skipped += skip
            self._k += skip
        remaining = self.deadline() - self.clock()
        if remaining > 0:
            self.sleep(remaining)
        start = self.clock()
        lag = start - self.deadline()
        st = self.stats
        st.ticks += 1
        if remaining > 0:
            self._woke_late = lag > self.interval
        elif compute is not None and compute > self.interval:
            self._woke_late = False          # behind because of the work
        if lag > self.interval:   # started after the next tick was already due: an overrun
            st.overruns += 1
            if self._woke_late:
                st.late_wakeups += 1
        else:
            self._woke_late = False
        st._add(st.lag, max(lag, 0.0))
        if self._last_start is not None:
            st._add(st.jitter, (start - self._last_start) - self.interval)
        self._last_start = start
        self._work_start = start
        return self.deadline()
