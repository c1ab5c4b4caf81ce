"""Real-time configuration of a loop thread (as openpilot's ``config_realtime_process``).

* the garbage collector is frozen and disabled while the loop runs (a gen-2
  collection over a long run's objects stalls every thread for tens of ms);
* the interpreter's thread switch interval drops from 5 ms to 0.5 ms, so a
  loop thread waking at its deadline gets the GIL promptly;
* SCHED_FIFO at ``priority`` where the OS allows it (root, or CAP_SYS_NICE);
  otherwise it runs at normal priority and says so.

:func:`one_core` keeps numpy's BLAS to the calling thread: OpenBLAS would
otherwise start a helper thread per core that spins after every small matrix
product of the estimator (100 a second), so a replay took two cores' CPU time
for one core's work, and a live loop would steal the core its neighbours need.

Everything is undone when the loop ends, the scheduling policy included: a
thread left at SCHED_FIFO would hand the policy to every thread it starts
later (Linux threads inherit it), and a SCHED_FIFO thread that then computes
without sleeping is throttled by the kernel for 50 ms of every second
(``sched_rt_runtime_us`` = 950000 of ``sched_rt_period_us`` = 1000000) —
stalls that look like the host's but are the program's own.
"""
from __future__ import annotations

import gc
import logging
import os
import sys
from contextlib import contextmanager
from typing import Iterator

log = logging.getLogger(__name__)


def set_thread_realtime(priority: int = 50) -> bool:
    """Try SCHED_FIFO for the calling thread; return whether it took effect."""
    if not hasattr(os, "sched_setscheduler"):
        return False
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return True
    except (PermissionError, OSError) as exc:
        log.info("real-time priority not available (%s); running at normal priority", exc)
        return False


@contextmanager
def thread_priority(priority: int | None) -> Iterator[bool]:
    """SCHED_FIFO at ``priority`` for the calling thread while inside (None: unchanged); the
    previous policy is restored on exit.  Yields whether real-time priority took effect."""
    previous = None
    if priority is not None and hasattr(os, "sched_getscheduler"):
        previous = (os.sched_getscheduler(0), os.sched_getparam(0))
        if not set_thread_realtime(priority):
            previous = None
    try:
        yield previous is not None
    finally:
        if previous is not None:
            try:
                os.sched_setscheduler(0, *previous)
            except OSError as exc:
                log.warning("could not restore the thread's scheduling policy: %s", exc)


@contextmanager
def one_core() -> Iterator[None]:
    """The numerical libraries' thread pools (BLAS, OpenMP) limited to one thread while inside."""
    from threadpoolctl import threadpool_limits
    with threadpool_limits(limits=1):
        yield


@contextmanager
def realtime_loop(switch_interval_s: float = 0.0005, priority: int | None = 50) -> Iterator[None]:
    """Freeze and disable the GC and shorten the switch interval for the duration of a loop."""
    old_switch = sys.getswitchinterval()
    was_enabled = gc.isenabled()
    gc.collect()
    gc.freeze()
    gc.disable()
    sys.setswitchinterval(switch_interval_s)
    try:
        with thread_priority(priority):
            yield
    finally:
        sys.setswitchinterval(old_switch)
        gc.unfreeze()
        if was_enabled:
            gc.enable()
