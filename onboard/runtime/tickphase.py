"""Where in the period the loop should tick: as far as can be from every frame (pure numerics).

Each tick takes the latest frame of every message (:meth:`~onboard.signals.SignalTracker.snapshot`).
A periodic message whose frames come at the tick's own phase lands, by its timing jitter, now just
before a tick and now just after it: that tick holds the sample twice and the next one skips it.
An estimator or a whitened template sees that as a spike on every such pair of ticks (a replay of a
log whose accelerometer message lies on the tick phase reports some 30 false anomalies a drive;
``benchmarks/frame_timing.py``).  The cure is to tick where no frame comes: in the middle of the
widest gap between the frames' phases on the circle of one period.  A producer that sends all its
messages in the first millisecond of a slot (the simulator) gets ticks about half a period after
them; one that spreads them over the slot gets the widest gap between two of them; a log whose
timestamps have two decimals (all phases equal) gets half a period, as before this rule.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np


#: a gap this close to the widest one counts as wide as it (the choice among them: see quiet_phase)
NEARLY = 0.8


@dataclass(frozen=True)
class TickPhase:
    """The chosen phase: ticks at ``origin + offset_s + k·period`` are ``margin_s`` from the nearest frame phase."""

    offset_s: float        # in (0, period]: the first tick comes this long after the origin
    margin_s: float        # half the widest gap: how far the ticks are from the nearest frame phase
    frames: int            # how many frame times it was chosen from


def quiet_phase(stamps: np.ndarray, origin: float, period_s: float) -> TickPhase:
    """The tick phase farthest from every frame time in ``stamps`` (seconds), relative to ``origin``.

    Phases are ``(stamps − origin) mod period``; the ticks go in the middle of the widest gap between
    neighbouring phases (the gap across the period's end included).  Where several gaps are nearly
    as wide (:data:`NEARLY`), the one whose middle comes latest after ``origin`` is taken: with the
    log's first frame as the origin, the tick then holds the samples of the slot that frame opened
    (a producer that sends its messages 5 ms apart has two equal gaps; the other would pair one
    message's sample with the previous slot's of the next).  Without stamps (nothing to avoid),
    half a period after ``origin``.  Non-finite stamps are ignored.
    """
    if not period_s > 0:
        raise ValueError(f"period must be > 0, got {period_s}")
    st = np.asarray(stamps, float)
    st = st[np.isfinite(st)]
    if len(st) == 0:
        return TickPhase(period_s / 2, period_s / 2, 0)
    ph = np.sort(np.mod(st - origin, period_s))
    gaps = np.diff(np.concatenate([ph, [ph[0] + period_s]]))
    mids = np.mod(ph + gaps / 2, period_s)
    mids = np.where(mids > 0, mids, period_s)
    # of the gaps nearly as wide as the widest, the one latest after the origin: a tick should close
    # the slot the origin (the log's first frame) opened, not split it between two ticks
    wide = gaps >= NEARLY * gaps.max()
    k = int(np.argmax(np.where(wide, mids, -1.0)))
    return TickPhase(float(mids[k]), float(gaps[k] / 2), len(st))


#: a probe for the first phase reads at most this many frames ahead (a log whose timestamps do not
#: advance, say)
PROBE_MAX_FRAMES = 20_000
#: every this many ticks a follower looks whether the ticks alias ...
RECHECK_TICKS = 20
#: ... and chooses the phase again from the recent frames when this many of them did
RECHECK_ALIASED = 3
#: the new phase must lie at least this much farther from the recent frames than the ticks do now
MOVE_MARGIN_S = 1e-3


@dataclass(frozen=True)
class PhaseMove:
    """A move of the tick grid: ``delay_s`` later (in [0, period)), from ``was_margin_s`` to ``margin_s``
    from the nearest recent frame."""

    delay_s: float
    was_margin_s: float
    margin_s: float


def follow_phase(recent: np.ndarray, origin: float, offset_s: float, period_s: float) -> PhaseMove | None:
    """Where the ticks at ``origin + offset_s + k·period`` should move when the recent frame times
    ``recent`` have drifted onto them: the recent frames' :func:`quiet_phase`, if it lies clearly
    (:data:`MOVE_MARGIN_S`) farther from them than the ticks now do; else ``None``.  The grid only
    moves later, by less than a period, so no tick comes before the last one.  ``origin`` is the one
    :func:`quiet_phase` chose the first phase against (its tie rule keeps a tick on one slot)."""
    st = np.asarray(recent, float)
    st = st[np.isfinite(st)]
    if len(st) == 0:
        return None
    ph = quiet_phase(st, origin, period_s)
    cur = offset_s % period_s
    d = np.mod(st - origin - cur, period_s)
    now = float(np.minimum(d, period_s - d).min())
    if ph.margin_s <= now + MOVE_MARGIN_S:
        return None
    delay = (ph.offset_s - cur) % period_s
    if delay >= period_s:                  # the modulo of a float can round up to the period
        delay = 0.0
    return PhaseMove(float(delay), now, ph.margin_s)


class PhaseFollower:
    """Follows a message whose clock drifts against the loop's (pure: frame times and tick counts in).

    The tick phase is chosen once from the first frames; a message from a clock some tens of ppm
    off the loop's moves its phase a millisecond every tens of seconds and, sooner or later, onto
    the ticks, which then alias (a tick holds its sample twice, the next none).  The follower keeps
    the fast frames' times of about ``window_s`` (:meth:`frame`), and every :data:`RECHECK_TICKS`
    ticks (:meth:`tick`, with the tracker's running count of aliased ticks) asks, when
    :data:`RECHECK_ALIASED` or more aliased since the last look, for :func:`follow_phase`.  Replay
    and the live loop share it: each applies the move to its own grid.
    """

    def __init__(self, period_s: float, window_s: float, n_fast: int) -> None:
        if not period_s > 0:
            raise ValueError(f"period must be > 0, got {period_s}")
        self.period_s = period_s
        self.recent: deque[float] = deque(maxlen=max(int(round(window_s / period_s)), 1) * max(n_fast, 1))
        #: append a fast frame's time (bound for the replay's per-frame loop)
        self.frame = self.recent.append
        self._ticks = 0
        self._aliased_then = 0
        self.moves = 0

    def tick(self, aliased: int, origin: float, offset_s: float) -> PhaseMove | None:
        """Count a tick; on every :data:`RECHECK_TICKS`-th, the move to make, if the ticks alias."""
        self._ticks += 1
        if self._ticks % RECHECK_TICKS:
            return None
        move = None
        if aliased - self._aliased_then >= RECHECK_ALIASED and self.recent:
            move = follow_phase(np.asarray(self.recent), origin, offset_s, self.period_s)
            if move is not None:
                self.moves += 1
        self._aliased_then = aliased
        return move
