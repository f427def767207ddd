"""Exact shortest-path distances on a 4-connected grid, by compiled BFS.

Shared by the expert solvers (distance tables to each goal) and anything else that needs
full-grid distances on small and medium maps. `UNREACHABLE` marks cells that cannot reach
the source (and obstacles).
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

UNREACHABLE = np.iinfo(np.int32).max


@njit(cache=True)
def _bfs_into(free: np.ndarray, sr: int, sc: int, out: np.ndarray, queue: np.ndarray) -> None:
    h, w = free.shape
    out[:, :] = UNREACHABLE
    if not free[sr, sc]:
        return
    out[sr, sc] = 0
    queue[0] = sr * w + sc
    head, tail = 0, 1
    while head < tail:
        cell = queue[head]
        head += 1
        r, c = cell // w, cell % w
        d = out[r, c] + 1
        if r > 0 and free[r - 1, c] and out[r - 1, c] == UNREACHABLE:
            out[r - 1, c] = d
            queue[tail] = cell - w
            tail += 1
        if r + 1 < h and free[r + 1, c] and out[r + 1, c] == UNREACHABLE:
            out[r + 1, c] = d
            queue[tail] = cell + w
            tail += 1
        if c > 0 and free[r, c - 1] and out[r, c - 1] == UNREACHABLE:
            out[r, c - 1] = d
            queue[tail] = cell - 1
            tail += 1
        if c + 1 < w and free[r, c + 1] and out[r, c + 1] == UNREACHABLE:
            out[r, c + 1] = d
            queue[tail] = cell + 1
            tail += 1


@njit(cache=True, parallel=True)
def _bfs_many(free: np.ndarray, sources: np.ndarray, out: np.ndarray) -> None:
    h, w = free.shape
    for i in prange(sources.shape[0]):
        queue = np.empty(h * w, dtype=np.int64)
        _bfs_into(free, sources[i, 0], sources[i, 1], out[i], queue)


def bfs_distance(grid: np.ndarray, source) -> np.ndarray:
    """(H, W) int32 distances from `source` (row, col); obstacles and unreachable cells are
    `UNREACHABLE`. `grid` is a bool array, True = obstacle."""
    free = ~np.asarray(grid, dtype=bool)
    out = np.empty(free.shape, dtype=np.int32)
    _bfs_into(free, int(source[0]), int(source[1]), out, np.empty(free.size, dtype=np.int64))
    return out


def bfs_distances(grid: np.ndarray, sources: np.ndarray) -> np.ndarray:
    """(K, H, W) int32 distance fields, one per source row of `sources` (K, 2), in parallel."""
    free = ~np.asarray(grid, dtype=bool)
    sources = np.ascontiguousarray(np.asarray(sources, dtype=np.int64).reshape(-1, 2))
    out = np.empty((sources.shape[0],) + free.shape, dtype=np.int32)
    _bfs_many(free, sources, out)
    return out
