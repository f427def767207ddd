"""The header every benchmark prints above its table: the CPU (`model name`), its AVX512 and AMX
flags, the core count and memory, and the load average (the machine may be shared, so a figure
is read beside the load it was measured under).

    from machine import header, load_average   # run as python benchmarks/bench_X.py
    print(header())
    ...
    print(f"load average after: {load_average()}")

`description()` is the same line without the `machine: ` label and the load average, for a
report that names the machine in a sentence or stores it in a record beside loads of its own.
"""
from __future__ import annotations

import os
import platform

_FLAG_PREFIXES = ("avx512", "amx")


def cpu_info(extra_flags: tuple[str, ...] = ()) -> tuple[str, list[str]]:
    """(model name, the AVX512 / AMX flags and those of `extra_flags` the CPU has) from
    /proc/cpuinfo (the platform's name elsewhere)."""
    name, flags = "", []
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name") and not name:
                    name = line.split(":", 1)[1].strip()
                elif line.startswith("flags") and not flags:
                    flags = sorted(x for x in line.split(":", 1)[1].split()
                                   if x.startswith(_FLAG_PREFIXES) or x in extra_flags)
    except OSError:
        pass
    return name or platform.processor() or platform.machine(), flags


def load_average() -> str:
    """The 1, 5 and 15 minute load averages, as `a/b/c`."""
    return "/".join(f"{v:.1f}" for v in os.getloadavg()) if hasattr(os, "getloadavg") else "?"


def description(extra_flags: tuple[str, ...] = ()) -> str:
    """CPU, AVX512/AMX flags (and those of `extra_flags`, for a benchmark they matter to),
    cores, memory."""
    name, flags = cpu_info(extra_flags)
    try:
        mem = f"{os.sysconf('SC_PAGE_SIZE') * os.sysconf('SC_PHYS_PAGES') / 2**30:.0f} GB"
    except (ValueError, OSError, AttributeError):
        mem = "? GB"
    kinds = "/".join(("AVX512", "AMX") + tuple(extra_flags))
    return f"{name}; {kinds} flags: {' '.join(flags) or 'none'}; {os.cpu_count()} cores, {mem}"


def header(extra_flags: tuple[str, ...] = ()) -> str:
    """One line: CPU, AVX512/AMX flags, cores, memory, load average."""
    return f"machine: {description(extra_flags)}; load average {load_average()}"
