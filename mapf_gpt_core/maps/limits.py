"""How large a map may be: a fixed cell ceiling, and the free memory below it. Sizes are
checked before anything of that size is allocated."""
from __future__ import annotations

import os

from mapf_gpt_core.errors import MapSizeError

# What a run allocates per map cell, besides its per-agent arrays: the grid and its start / goal
# masks, component labels and the BFS queue, the simulator's cell table, the tokenizer's
# occupancy and bitmap. Measured as peak RSS over a 16 x 16 map, 16 agents, on 2048 x 2048
# maps: `simulate` 37 bytes, `run` 30 bytes (the expert adds its own 4 bytes per cell per agent).
BYTES_PER_CELL = 40
# A fixed ceiling whatever the machine (16384 x 16384, about 10.7 GB at BYTES_PER_CELL), so that
# a spec is refused the same way everywhere; below it, the free memory decides.
MAX_CELLS = 1 << 28
_MEMORY_CHECK_BYTES = 1 << 30   # smaller estimates never read the free memory
MAX_FILE_BYTES = 2 * MAX_CELLS  # a map file of MAX_CELLS cells, with generous whitespace


def available_memory() -> int | None:
    """Bytes of memory available to a new allocation (Linux MemAvailable), None if unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def _gigabytes(n: int) -> str:
    return f"{n / 1e9:.1f} GB"


def check_map_size(height: int, width: int, source: str = "") -> None:
    """MapSizeError unless a `height` x `width` map fits: at most MAX_CELLS cells, and its
    estimated footprint (BYTES_PER_CELL per cell) within the available memory. `source`
    (a spec, a file) starts the message."""
    cells = int(height) * int(width)
    need = cells * BYTES_PER_CELL
    prefix = f"{source}: " if source else ""
    if cells > MAX_CELLS:
        raise MapSizeError(f"{prefix}{height}x{width} is {cells:,} cells, over the limit of "
                           f"{MAX_CELLS:,} cells (a run needs about {_gigabytes(need)} at "
                           f"{BYTES_PER_CELL} bytes per cell)")
    if need > _MEMORY_CHECK_BYTES:
        free = available_memory()
        if free is not None and need > free:
            raise MapSizeError(f"{prefix}{height}x{width} is {cells:,} cells and needs about "
                               f"{_gigabytes(need)} ({BYTES_PER_CELL} bytes per cell), but only "
                               f"{_gigabytes(free)} of memory is available")


def check_file_size(path: str) -> None:
    """MapSizeError for a file too large to hold a map of MAX_CELLS cells, before reading it."""
    try:
        size = os.path.getsize(path)
    except OSError:
        return   # the read that follows reports it
    if size > MAX_FILE_BYTES:
        raise MapSizeError(f"map file {path!r} is {size:,} bytes, more than a map of at most "
                           f"{MAX_CELLS:,} cells takes")
