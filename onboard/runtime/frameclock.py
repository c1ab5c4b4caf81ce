"""Whether the frames' clock has stepped against the loop's (pure numerics: lateness in, a verdict out).

The live loop measures every signal's age as its tick time less the frame's bus timestamp, so the
two must be read off one clock.  SocketCAN stamps frames with the host's wall clock (the kernel's
``CLOCK_REALTIME``); the loop keeps its own, the monotonic rate keeper's deadlines mapped onto the
wall clock once at start.  A car's computer often *steps* its wall clock while running: when GPS
time or NTP first arrives after boot (by seconds, or by years without a real-time clock), or when
an operator sets it.  From then on every frame looks that much newer or older than it is.  Stepped
forward, the ages turn negative and no sensor ever goes stale; stepped back, every frame is older
than the last one seen (dropped as out of order) and every signal stale, so detection stops until
the wall clock has caught up.  Interfaces that stamp frames on their own clock (mapped onto the
epoch once at open) do not follow a wall-clock step, and one may start off the loop's clock.

The watch looks at the *newest* frame of each tick: its lateness (the time the loop drained it less
its stamp) is, on one clock, within a period or so of zero, whatever the loop does (a stalled or
late loop drains old frames too, but its newest one is new).  A lateness more than :data:`JUMP_PERIODS` periods off the recent
typical one holds the tick's frames back; the next tick with frames confirms a step when its
lateness is off by the same amount (within :data:`CONSISTENT_S`), and the loop shifts every stamp
by it from then on; otherwise the held frames go in as they are (a stall, a burst).
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np


#: a tick's newest frame this many periods off the typical lateness is a candidate step
JUMP_PERIODS = 2.0
#: the next tick confirms it when off by the same amount within this (a stall's catch-up is not)
CONSISTENT_S = 2e-3
#: the typical lateness is the median of this many recent ticks' newest frames
KEEP = 64


@dataclass(frozen=True)
class ClockVerdict:
    """What the loop does with its frames.  ``step_s`` (not None): the frames' clock stepped; shift every
    stamp by that much more from now on, the held frames and this tick's included.  Otherwise: with
    ``release``, apply the frames held so far as they are; with ``hold``, hold this tick's frames back
    until the next tick with frames says, else apply them."""

    hold: bool = False
    release: bool = True
    step_s: float | None = None


_GO = ClockVerdict()
_HOLD = ClockVerdict(hold=True)                       # a new candidate step: the older one was not
_WAIT = ClockVerdict(hold=True, release=False)        # no frame this tick: keep what is held


class FrameClockWatch:
    """Tells a step of the frames' clock against the loop's from each tick's newest-frame lateness."""

    def __init__(self, period_s: float, jump_periods: float = JUMP_PERIODS, consistent_s: float = CONSISTENT_S) -> None:
        if not period_s > 0:
            raise ValueError(f"period must be > 0, got {period_s}")
        self.jump_s = jump_periods * period_s
        self.consistent_s = consistent_s
        self._recent: deque[float] = deque(maxlen=KEEP)
        self._pending: float | None = None
        self.steps = 0

    @property
    def typical(self) -> float:
        """The recent ticks' median newest-frame lateness (0 before any: one clock, frames just in)."""
        return float(np.median(self._recent)) if self._recent else 0.0

    def observe(self, lateness: float | None) -> ClockVerdict:
        """The verdict for a tick whose newest frame came ``lateness`` seconds before the loop drained
        it (negative: stamped after), on the loop's clock with the shift so far; None: no frame."""
        if lateness is None or not np.isfinite(lateness):
            return _WAIT if self._pending is not None else _GO     # wait for a tick with frames
        dev = lateness - self.typical
        if abs(dev) <= self.jump_s:
            self._pending = None
            self._recent.append(lateness)
            return _GO
        if self._pending is not None and abs(dev - self._pending) <= self.consistent_s:
            step = -(dev + self._pending) / 2      # stamps that far ahead of the loop: subtract it
            self._pending = None
            self.steps += 1
            return ClockVerdict(step_s=step)
        self._pending = dev
        return _HOLD
