"""Steps of a log's clock: frames in, frames on a steady clock out (no I/O, no clock of its own).

A candump log stamps each frame with the logging computer's wall clock, and that clock may be
*stepped* while it logs: when GPS time or NTP first arrives after boot (a computer without a
real-time clock starts in 1970, so by decades), or when someone sets it.  A replay takes time from
the stamps, so a step forward would have it tick through the whole jump (for decades: for ever) and
a step back would drop every later frame as out of order until the clock caught up again.

:class:`SteadyClock` takes the steps out.  A frame more than :data:`STEP_MIN_S` after the latest
one, or :data:`BACK_S` before it, starts a suspected step; :data:`CONFIRM` frames in a row within
:data:`CONFIRM_WITHIN_S` of it confirm it (a lone frame with a broken stamp does not, and is
dropped).  Then the frames' rolling counters say what happened.  Where, for the first frame of
each message among those, the counter follows the message's last one, and the jump is not a whole
number of the counter's wraps of the message's cycle (16 frames: a gap that long leaves the counter
following too), no frame was lost: the clock stepped and the drive went on, so the new stamps are
shifted to carry on the old clock where the messages left off.  Otherwise a forward jump of at most :data:`MAX_GAP_S` is a
real gap in the frames (a logger's pause, a silent bus) and stays as logged; anything else is a new
stretch of log whose frames are shifted to start :data:`RESTART_GAP_S` after the last, so the
pipeline pauses and starts afresh, as after any long loss.  :meth:`SteadyClock.to_log_clock` maps a steady time back onto the
log's own clock of that moment (report and segment times).
"""
from __future__ import annotations

import bisect
import copy
import logging
import math
from dataclasses import dataclass
from typing import Callable, Iterable, Iterator, Literal

import can

log = logging.getLogger(__name__)

#: a forward jump longer than this between a frame and the latest one is a suspected step
STEP_MIN_S = 1.0
#: a forward jump longer than this is never ticked through (a step, or a new stretch of log)
MAX_GAP_S = 60.0
#: a frame this far before the latest one is a suspected step back
BACK_S = 1.0
#: a suspected step is confirmed by this many frames in a row ...
CONFIRM = 8
#: ... each within this of the first of them
CONFIRM_WITHIN_S = 1.0
#: a stretch whose continuity the counters cannot show starts this long after the last frame
RESTART_GAP_S = 2.0
#: a jump within this (plus WRAP_PPM of it, the two clocks' drift) of whole counter wraps may be a gap
WRAP_TOL_S = 2e-3
WRAP_PPM = 200e-6
#: the rolling counters' modulus (can-signals contract: 4 bits)
COUNTER_MOD = 16


@dataclass(frozen=True)
class ClockStep:
    """One step taken out: from steady time ``at`` on, stamps are less ``rebase_s`` (in all)."""

    at: float
    jump_s: float          # how far the stamps jumped past where the drive went on
    continuous: bool       # the counters ran on: the drive is joined without a pause
    rebase_s: float


class SteadyClock:
    """Takes the steps out of a log's frame stamps (module docstring).

    ``follows(arbitration_id, data, is_extended)`` gives, where a frame's rolling counter follows its
    message's last one, that last frame's time and the message's cycle; False where it does not;
    None where it cannot say (:meth:`~onboard.signals.SignalTracker.counter_follows`).  It is asked
    when a step is confirmed, so the frames before it must have been applied by then, as a replay
    applies each frame before it reads the next."""

    def __init__(self, follows: Callable[[int, bytes | bytearray, bool], tuple[float, float] | Literal[False] | None]) -> None:
        self.follows = follows
        self.steps: list[ClockStep] = []
        self.strays = 0            # frames dropped: a stamp off the clock that no later frame confirmed
        self._rebase = 0.0
        self._last: float | None = None

    def frames(self, frames: Iterable[can.Message]) -> Iterator[can.Message]:
        """The frames, in order, with steady stamps (a frame whose stamp changes is a copy)."""
        held: list[can.Message] = []
        for msg in frames:
            ts = msg.timestamp
            if not math.isfinite(ts):
                yield msg                       # the replay counts it
                continue
            r = ts - self._rebase
            if held:
                if abs(r - (held[0].timestamp - self._rebase)) <= CONFIRM_WITHIN_S:
                    held.append(msg)
                    if len(held) >= CONFIRM:
                        yield from self._anchor(held)
                        held = []
                    continue
                self.strays += len(held)
                log.warning("%d frame(s) stamped %.3f s off the log's clock, not followed by others: dropped",
                            len(held), held[0].timestamp - self._rebase - (self._last or 0.0))
                held = []
            last = self._last
            if last is not None and (r > last + STEP_MIN_S or r < last - BACK_S):
                held.append(msg)
                continue
            if last is None or r > last:
                self._last = r
            yield msg if not self._rebase else _restamped(msg, r)
        if held:                                # the log ends on the new clock: take it
            yield from self._anchor(held)

    def _anchor(self, held: list[can.Message]) -> Iterator[can.Message]:
        first = held[0]
        last = self._last if self._last is not None else 0.0
        r = first.timestamp - self._rebase
        jump = r - last
        beyond = self._stepped_by(held)      # how far past where the messages left off, if the clock stepped
        if beyond is not None:
            new, continuous = self._rebase + beyond, True
        elif 0 < jump <= MAX_GAP_S:
            new, continuous = self._rebase, False        # a real gap: as logged
        else:
            new = self._rebase + jump - RESTART_GAP_S
            continuous = False
        if new != self._rebase:
            at = first.timestamp - new
            self.steps.append(ClockStep(at, jump, continuous, new))
            log.warning("the log's clock jumps %+.3f s at %.3f: %s", jump, at,
                        "the counters run on, so the drive is joined" if continuous else
                        f"the counters cannot join it, so it starts afresh {RESTART_GAP_S:g} s on")
            self._rebase = new
        for m in held:
            rm = m.timestamp - self._rebase
            if self._last is None or rm > self._last:
                self._last = rm
            yield m if not self._rebase else _restamped(m, rm)

    def _stepped_by(self, held: list[can.Message]) -> float | None:
        """How far the held frames lie past where their messages left off, where their counters show
        that no frame was lost (a step of the clock); None where they do not or cannot."""
        firsts: dict[tuple[int, bool], can.Message] = {}
        for m in held:
            firsts.setdefault((m.arbitration_id, m.is_extended_id), m)
        ds, whole = [], True
        for m in firsts.values():
            fol = self.follows(m.arbitration_id, m.data, m.is_extended_id)
            if fol is False:
                return None                 # a counter broke: frames were lost
            if fol is None:
                continue
            last_m, cycle = fol
            d = m.timestamp - self._rebase - (last_m + cycle)
            wrap = COUNTER_MOD * cycle
            tol = WRAP_TOL_S + WRAP_PPM * min(abs(d), MAX_GAP_S)
            whole = whole and d > 0 and abs(d - round(d / wrap) * wrap) <= tol
            ds.append(d)
        if not ds or whole:                 # no counter to go by, or a gap of whole wraps for each
            return None
        return float(sorted(ds)[len(ds) // 2])

    def to_log_clock(self, t: float) -> float:
        """A steady time ``t`` on the log's own clock of that moment."""
        k = bisect.bisect_right([s.at for s in self.steps], t)
        return t + (self.steps[k - 1].rebase_s if k else 0.0)


def _restamped(msg: can.Message, t: float) -> can.Message:
    m = copy.copy(msg)
    m.timestamp = t
    return m
