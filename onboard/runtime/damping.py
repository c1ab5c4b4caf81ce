"""Damping-mode arbitration: which mode to command, when to send, and fallbacks.

Pure: the caller passes the time and the damper ECU's feedback.

* A *mode source* gives a requested mode with a validity end time (fixed by
  config now; the cloud in a later issue).  A request past its validity, or
  no request at all, means the source is lost: the arbiter commands the
  vehicle's ``default_mode`` — a car without its mode source is never less
  safe than the car on its own.
* ``DampingModeCmd`` goes out every ``period_s`` (10 Hz) and at once on change.
* ``DampingModeActual`` must follow a new command within ``follow_timeout_s``
  (200 ms); a command not followed in time is reported once per change.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Protocol

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ModeRequest:
    mode: int
    valid_until: float      # same clock as the ticks
    source: str = "config"


class ModeSource(Protocol):
    def request(self, t: float) -> ModeRequest | None: ...


class FixedModeSource:
    """A mode from config, refreshed every tick (never stale while the process runs)."""

    def __init__(self, mode: int, validity_s: float = 1.0) -> None:
        self.mode = mode
        self.validity_s = validity_s
        self.enabled = True

    def request(self, t: float) -> ModeRequest | None:
        return ModeRequest(self.mode, t + self.validity_s) if self.enabled else None


@dataclass
class DampingStats:
    commands_sent: int = 0
    changes: int = 0
    not_followed: int = 0
    fallbacks: int = 0


@dataclass(frozen=True)
class DampingDecision:
    mode: int
    send: bool
    fallback: bool


class DampingArbiter:
    def __init__(self, n_modes: int, default_mode: int, period_s: float = 0.1, follow_timeout_s: float = 0.2) -> None:
        self.n_modes = n_modes
        self.default_mode = default_mode
        self.period_s = period_s
        self.follow_timeout_s = follow_timeout_s
        self.stats = DampingStats()
        self._cmd: int | None = None
        self._last_send = -1e18
        self._changed_at: float | None = None
        self._followed = True
        self._fallback = False

    @property
    def commanded(self) -> int | None:
        return self._cmd

    def step(self, t: float, req: ModeRequest | None, actual: int | None) -> DampingDecision:
        fallback = req is None or req.valid_until < t or not 0 <= req.mode < self.n_modes
        if fallback and not self._fallback:
            self.stats.fallbacks += 1
            log.warning("t=%.2f: mode source %s; falling back to default mode %d", t,
                        "lost" if req is None else ("stale" if req.valid_until < t else f"invalid ({req.mode})"),
                        self.default_mode)
        self._fallback = fallback
        mode = self.default_mode if fallback else req.mode   # type: ignore[union-attr]
        changed = mode != self._cmd
        if changed:
            self.stats.changes += 1
            self._cmd = mode
            self._changed_at = t
            self._followed = False
        if not self._followed and actual == self._cmd:
            self._followed = True
        if (not self._followed and self._changed_at is not None
                and t - self._changed_at > self.follow_timeout_s):
            self._followed = True   # report once per change
            self.stats.not_followed += 1
            log.warning("t=%.2f: damper did not follow mode %d within %.0f ms (actual %s)", t, self._cmd,
                        self.follow_timeout_s * 1000, actual)
        send = changed or t - self._last_send >= self.period_s - 1e-9
        if send:
            self._last_send = t
            self.stats.commands_sent += 1
        return DampingDecision(mode, send, fallback)
