"""A process pool for the simulator's batch jobs (training drives, template banks, benchmark suites).

The pool already runs one job per core.  Each worker keeps the BLAS library (OpenBLAS, under numpy)
to one thread: otherwise every worker's larger products (the plant's closed form,
:meth:`replay.sim.plant.FullCarPlant.simulate`) start a thread per core too, and those spin
against the other workers' (three times the plant's CPU time with two workers on two cores;
``benchmarks/plant_speed.py`` measures the plant in one process).
"""
from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor


def _one_blas_thread() -> None:
    from threadpoolctl import threadpool_limits
    threadpool_limits(limits=1)


def worker_pool(jobs: int) -> ProcessPoolExecutor:
    """A pool of ``jobs`` worker processes, each with BLAS kept to one thread."""
    return ProcessPoolExecutor(max_workers=jobs, initializer=_one_blas_thread)
