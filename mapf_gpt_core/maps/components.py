"""4-connected components of a grid's free cells (compiled)."""
from __future__ import annotations

import numpy as np
from numba import njit

from mapf_gpt_core.maps.data import MapData, as_grid


@njit(cache=True)
def _label_components(free: np.ndarray, labels: np.ndarray, queue: np.ndarray) -> int:
    h, w = free.shape
    count = 0
    for start in range(h * w):
        sr, sc = start // w, start % w
        if not free[sr, sc] or labels[sr, sc] >= 0:
            continue
        labels[sr, sc] = count
        queue[0] = start
        head, tail = 0, 1
        while head < tail:
            cell = queue[head]
            head += 1
            r, c = cell // w, cell % w
            if r > 0 and free[r - 1, c] and labels[r - 1, c] < 0:
                labels[r - 1, c] = count
                queue[tail] = cell - w
                tail += 1
            if r + 1 < h and free[r + 1, c] and labels[r + 1, c] < 0:
                labels[r + 1, c] = count
                queue[tail] = cell + w
                tail += 1
            if c > 0 and free[r, c - 1] and labels[r, c - 1] < 0:
                labels[r, c - 1] = count
                queue[tail] = cell - 1
                tail += 1
            if c + 1 < w and free[r, c + 1] and labels[r, c + 1] < 0:
                labels[r, c + 1] = count
                queue[tail] = cell + 1
                tail += 1
        count += 1
    return count


def connected_components(grid) -> tuple[np.ndarray, int]:
    """4-connected components of the free cells: (labels int32 (H, W), count). Obstacles are
    -1; components are numbered 0.. in row-major order of their first cell."""
    g = as_grid(grid.grid if isinstance(grid, MapData) else grid)
    labels = np.full(g.shape, -1, dtype=np.int32)
    count = _label_components(~g, labels, np.empty(g.size, dtype=np.int64))
    return labels, int(count)
