"""Real-time log player: put a log onto a bus at its recorded timing (python-can ``MessageSync``)."""
from __future__ import annotations

import logging
import threading
from pathlib import Path

import can

from onboard.runtime.bus import CanPort
from replay.logs import read_log

log = logging.getLogger(__name__)


def play(path: str | Path, port: CanPort, speed: float = 1.0, stop: threading.Event | None = None,
         skip_gaps_s: float = 60.0) -> int:
    """Send every frame of ``path`` at its recorded time offsets scaled by 1/``speed``; return frames sent."""
    if not speed > 0:
        raise ValueError(f"--speed must be > 0, got {speed}")
    sent = 0
    msgs = read_log(path)
    if speed != 1.0:
        msgs = _scaled(msgs, speed)
    for msg in can.MessageSync(msgs, timestamps=True, gap=0.0, skip=skip_gaps_s):
        if stop is not None and stop.is_set():
            break
        msg.is_rx = False
        if port.send(msg):
            sent += 1
    return sent


def _scaled(msgs, speed: float):
    t0 = None
    for m in msgs:
        if t0 is None:
            t0 = m.timestamp
        m.timestamp = t0 + (m.timestamp - t0) / speed
        yield m
