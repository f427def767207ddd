"""How many worker processes a job list gets: never more than there are jobs or CPU cores.

A process per job beyond the jobs does nothing but start (a spawned Python with torch and
Numba takes seconds and hundreds of MB); beyond the cores the workers only take turns. So
`--workers` is an upper bound, and the pool is sized by `capped_workers`.
"""
from __future__ import annotations

import os


def available_cores() -> int:
    """The CPU cores this process may run on (its affinity mask, else the machine's)."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


def capped_workers(requested: int, jobs: int, cores: int | None = None) -> int:
    """min(requested, jobs, cores), at least 1: the processes worth starting for `jobs` jobs."""
    cores = available_cores() if cores is None else max(1, int(cores))
    return max(1, min(int(requested), int(jobs), cores))
