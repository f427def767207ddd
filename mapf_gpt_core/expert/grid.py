"""Flat-cell view of a grid for the compiled solvers.

A cell is `row * W + col` of the full grid; `neighbors[cell]` holds the free 4-neighbours in
POGEMA action order (up, down, left, right), -1 where there is none; obstacle cells have no
neighbours. Distance tables are `dist[agent, cell]`, the BFS distance from the cell to the
agent's goal (UNREACHABLE where none).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from mapf_gpt_core.distances import _bfs_into


@njit(cache=True)
def _goal_fields(free, goals, inverse, out):
    """BFS once per distinct goal (serially: these tables are small and thread start-up
    costs more than the work), then copy rows for repeated goals."""
    h, w = free.shape
    queue = np.empty(h * w, dtype=np.int64)
    field = np.empty((h, w), dtype=np.int32)
    done = np.full(goals.shape[0], -1, dtype=np.int64)
    for i in range(inverse.shape[0]):
        u = inverse[i]
        if done[u] == -1:
            _bfs_into(free, goals[u, 0], goals[u, 1], field, queue)
            out[i] = field.ravel()
            done[u] = i
        else:
            out[i] = out[done[u]]


def build_neighbors(grid: np.ndarray) -> np.ndarray:
    free = ~np.asarray(grid, dtype=bool)
    h, w = free.shape
    idx = np.arange(h * w, dtype=np.int32).reshape(h, w)
    out = np.full((h, w, 4), -1, dtype=np.int32)
    up = np.zeros_like(free)
    up[1:] = free[1:] & free[:-1]
    out[..., 0] = np.where(up, idx - w, -1)
    down = np.zeros_like(free)
    down[:-1] = free[:-1] & free[1:]
    out[..., 1] = np.where(down, idx + w, -1)
    left = np.zeros_like(free)
    left[:, 1:] = free[:, 1:] & free[:, :-1]
    out[..., 2] = np.where(left, idx - 1, -1)
    right = np.zeros_like(free)
    right[:, :-1] = free[:, :-1] & free[:, 1:]
    out[..., 3] = np.where(right, idx + 1, -1)
    return np.ascontiguousarray(out.reshape(h * w, 4))


def goal_distance_table(grid: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """(N, H*W) int32: dist[i, cell] = distance from cell to goal i. Repeated goals share one BFS."""
    goals = np.asarray(goals, dtype=np.int64).reshape(-1, 2)
    free = ~np.asarray(grid, dtype=bool)
    h, w = free.shape
    cells = goals[:, 0] * w + goals[:, 1]
    uniq, inverse = np.unique(cells, return_inverse=True)
    ugoals = np.stack([uniq // w, uniq % w], axis=1).astype(np.int64)
    out = np.empty((len(goals), h * w), dtype=np.int32)
    _goal_fields(free, ugoals, np.asarray(inverse, dtype=np.int64).reshape(-1), out)
    return out


def to_cells(positions: np.ndarray, width: int) -> np.ndarray:
    p = np.asarray(positions, dtype=np.int64).reshape(-1, 2)
    return (p[:, 0] * width + p[:, 1]).astype(np.int32)


def to_positions(cells: np.ndarray, width: int) -> np.ndarray:
    c = np.asarray(cells, dtype=np.int64)
    return np.stack([c // width, c % width], axis=-1)
