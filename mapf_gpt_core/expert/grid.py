"""Flat-cell view of a grid for the compiled solvers.

A cell is `row * W + col` of the full grid; `neighbors[cell]` holds the free 4-neighbours in
POGEMA action order (up, down, left, right), -1 where there is none; obstacle cells have no
neighbours. Distance tables are `dist[agent, cell]`, the BFS distance from the cell to the
agent's goal (UNREACHABLE where none).
"""
from __future__ import annotations

import numpy as np

from mapf_gpt_core.distances import bfs_distances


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
    uniq, inverse = np.unique(goals, axis=0, return_inverse=True)
    fields = bfs_distances(grid, uniq).reshape(len(uniq), -1)
    return np.ascontiguousarray(fields[np.asarray(inverse).reshape(-1)])


def to_cells(positions: np.ndarray, width: int) -> np.ndarray:
    p = np.asarray(positions, dtype=np.int64).reshape(-1, 2)
    return (p[:, 0] * width + p[:, 1]).astype(np.int32)


def to_positions(cells: np.ndarray, width: int) -> np.ndarray:
    c = np.asarray(cells, dtype=np.int64)
    return np.stack([c // width, c % width], axis=-1)
