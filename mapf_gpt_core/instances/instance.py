"""Instance: a grid plus one start and one goal per agent, validated on construction."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mapf_gpt_core.errors import InstanceError
from mapf_gpt_core.maps.components import connected_components


@dataclass(eq=False)   # numpy fields: identity equality, not an ambiguous element-wise one
class Instance:
    """grid (H, W) bool, True = obstacle; starts / goals (N, 2) int64 (row, col). Validated on
    construction: starts distinct, goals distinct, all on free cells inside the map, and each
    goal in the connected component of its start."""
    grid: np.ndarray
    starts: np.ndarray
    goals: np.ndarray
    name: str = ""

    def __post_init__(self):
        self.grid = np.ascontiguousarray(np.asarray(self.grid, dtype=bool))
        if self.grid.ndim != 2 or 0 in self.grid.shape:
            raise InstanceError(f"grid must be a non-empty 2-D array, got shape {self.grid.shape}")
        self.starts = _as_cells(self.starts, "starts")
        self.goals = _as_cells(self.goals, "goals")
        if len(self.starts) != len(self.goals):
            raise InstanceError(f"{len(self.starts)} starts but {len(self.goals)} goals")
        check_cells(self.grid, self.starts, "start")
        check_cells(self.grid, self.goals, "goal")
        check_distinct(self.grid.shape, self.starts, "start")
        check_distinct(self.grid.shape, self.goals, "goal")
        labels, _ = connected_components(self.grid)
        ls = labels[self.starts[:, 0], self.starts[:, 1]]
        lg = labels[self.goals[:, 0], self.goals[:, 1]]
        bad = np.flatnonzero(ls != lg)
        if bad.size:
            i = int(bad[0])
            raise InstanceError(f"agent {i}: goal {tuple(self.goals[i].tolist())} is not reachable from start "
                                f"{tuple(self.starts[i].tolist())} (different connected components)")

    @property
    def num_agents(self) -> int:
        return len(self.starts)


def _as_cells(cells, what: str) -> np.ndarray:
    a = np.asarray(cells)
    if a.size == 0:
        return np.zeros((0, 2), np.int64)
    if a.ndim != 2 or a.shape[1] != 2:
        raise InstanceError(f"{what} must have shape (N, 2), got {a.shape}")
    if not np.issubdtype(a.dtype, np.integer):
        if not np.all(np.isfinite(a)) or not np.all(a == np.round(a)):
            raise InstanceError(f"{what} must be integer (row, col) cells")
    return np.ascontiguousarray(a.astype(np.int64))


def check_cells(grid: np.ndarray, cells: np.ndarray, what: str) -> None:
    """InstanceError naming the first agent whose cell is off the map or on an obstacle."""
    h, w = grid.shape
    off = (cells[:, 0] < 0) | (cells[:, 0] >= h) | (cells[:, 1] < 0) | (cells[:, 1] >= w)
    if off.any():
        i = int(np.flatnonzero(off)[0])
        raise InstanceError(f"agent {i}: {what} {tuple(int(v) for v in cells[i])} is off the {h}x{w} map")
    blocked = grid[cells[:, 0], cells[:, 1]]
    if blocked.any():
        i = int(np.flatnonzero(blocked)[0])
        raise InstanceError(f"agent {i}: {what} {tuple(int(v) for v in cells[i])} is an obstacle")


def check_distinct(shape, cells: np.ndarray, what: str) -> None:
    """InstanceError naming two agents that share a cell (O(N + H*W), no sort)."""
    flat = cells[:, 0] * shape[1] + cells[:, 1]
    counts = np.bincount(flat, minlength=shape[0] * shape[1])
    if cells.shape[0] and counts.max() > 1:
        cell = int(np.argmax(counts > 1))
        i, j = np.flatnonzero(flat == cell)[:2]
        raise InstanceError(f"agents {i} and {j} share the {what} {divmod(cell, shape[1])}")
