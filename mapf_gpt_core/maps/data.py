"""MapData: a grid (2-D bool, True = obstacle, indexed (row, col)) plus where starts and goals
may go."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mapf_gpt_core.errors import MapError


@dataclass(eq=False)   # numpy fields: identity equality, not an ambiguous element-wise one
class MapData:
    """A grid plus where starts and goals may go.

    `start_mask` / `goal_mask` are (H, W) bool arrays of cells where random starts / goals are
    allowed (always free cells). `fixed_starts` / `fixed_goals` map a POGEMA letter to the
    (row, col) of that agent's fixed start / goal; those cells are kept out of both masks.
    """
    grid: np.ndarray
    start_mask: np.ndarray = None
    goal_mask: np.ndarray = None
    fixed_starts: dict = field(default_factory=dict)
    fixed_goals: dict = field(default_factory=dict)
    name: str = ""

    def __post_init__(self):
        self.grid = as_grid(self.grid)
        free = ~self.grid
        self.start_mask = free.copy() if self.start_mask is None else np.asarray(self.start_mask, bool) & free
        self.goal_mask = free.copy() if self.goal_mask is None else np.asarray(self.goal_mask, bool) & free
        if self.start_mask.shape != self.grid.shape or self.goal_mask.shape != self.grid.shape:
            raise MapError("start_mask and goal_mask must have the grid's shape")

    @property
    def shape(self) -> tuple[int, int]:
        return self.grid.shape


def as_grid(grid) -> np.ndarray:
    g = np.asarray(grid)
    if g.ndim != 2 or g.shape[0] == 0 or g.shape[1] == 0:
        raise MapError(f"a grid must be a non-empty 2-D array, got shape {g.shape}")
    return np.ascontiguousarray(g.astype(bool, copy=False))
