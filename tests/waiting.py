"""Polling for a condition in tests that talk to a real broker or process (no fixed sleeps)."""
from __future__ import annotations

import json
import time
import urllib.request
from typing import Any, Callable


def wait_until(pred: Callable[[], object], timeout: float = 30.0, poll_s: float = 0.05) -> bool:
    """Poll ``pred`` until it is true or ``timeout`` seconds pass; return its last value as a bool."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if pred():
            return True
        time.sleep(poll_s)
    return bool(pred())


def get_json(url: str, timeout: float = 1.0) -> Any:
    """The JSON a local HTTP service answers ``url`` with, or None while it is not answering (to poll
    with :func:`wait_until` until a process has come up)."""
    try:
        return json.loads(urllib.request.urlopen(url, timeout=timeout).read())
    except OSError:
        return None
