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
