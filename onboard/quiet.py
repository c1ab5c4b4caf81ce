"""Quieter logging for a block: a worker's many drives log only what matters, and the caller's
logging is as it was afterwards (a job run in the caller's process, ``--jobs 1`` or a test, must not
leave the ``onboard`` loggers silenced)."""
from __future__ import annotations

import logging
from collections.abc import Iterator
from contextlib import contextmanager


@contextmanager
def quieter(name: str = "onboard", level: int = logging.ERROR) -> Iterator[None]:
    """Within the block, logger ``name`` passes only ``level`` and above; its own level is restored after."""
    lg = logging.getLogger(name)
    old = lg.level
    lg.setLevel(level)
    try:
        yield
    finally:
        lg.setLevel(old)
