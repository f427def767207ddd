"""Keep freed heap memory in the process instead of handing it back to the OS every call.

A policy step allocates activations of tens to hundreds of MB (batch x 256 positions x width)
and frees them before the next step. glibc serves blocks above its mmap threshold (at most
32 MB under its dynamic rule) with a fresh mmap and unmaps them on free, and trims the heap
top above its trim threshold: so every step faulted the same memory in again, page by page
(measured before the fix: 209 million minor faults and 378 s of system time in a 128-step run of 8,192
agents; benchmarks/bench_decision.py counts them). With mmap off and trimming off, freed blocks stay in the
heap and the next step reuses them: no faults, no system time, same bytes computed.

The cost: the process keeps its peak heap (plus some fragmentation) until it exits.
Skipped when the user configures glibc malloc themselves (GLIBC_TUNABLES, MALLOC_*_ variables)
or sets MAPF_GPT_KEEP_FREED_MEMORY=0, and on C libraries other than glibc.
"""
from __future__ import annotations

import ctypes
import os

OPT_OUT_VARIABLE = "MAPF_GPT_KEEP_FREED_MEMORY"
# glibc's mallopt parameter numbers (malloc.h)
_M_TRIM_THRESHOLD = -1
_M_MMAP_MAX = -4
_USER_MALLOC_VARIABLES = ("GLIBC_TUNABLES", "MALLOC_MMAP_MAX_", "MALLOC_TRIM_THRESHOLD_",
                          "MALLOC_MMAP_THRESHOLD_", "MALLOC_TOP_PAD_")

_applied: bool | None = None


def _glibc():
    """The process's C library if it is glibc, else None."""
    try:
        libc = ctypes.CDLL(None)
    except OSError:
        return None
    if not hasattr(libc, "gnu_get_libc_version") or not hasattr(libc, "mallopt"):
        return None
    libc.mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    libc.mallopt.restype = ctypes.c_int
    return libc


def keep_freed_memory() -> bool:
    """Turn off glibc's mmap for large blocks and its heap trimming, once per process.
    Returns whether the setting is in force (False: opted out, user-configured or not glibc)."""
    global _applied
    if _applied is not None:
        return _applied
    _applied = False
    if os.environ.get(OPT_OUT_VARIABLE, "1") == "0":
        return _applied
    if any(name in os.environ for name in _USER_MALLOC_VARIABLES):
        return _applied
    libc = _glibc()
    if libc is None:
        return _applied
    # -1 as size_t: never trim. mallopt returns 1 on success.
    _applied = bool(libc.mallopt(_M_MMAP_MAX, 0)) and bool(libc.mallopt(_M_TRIM_THRESHOLD, -1))
    return _applied


__all__ = ["keep_freed_memory", "OPT_OUT_VARIABLE"]
