"""Plan checker: every solution the expert returns must pass it (tests call it on all of them).

A plan is a (T+1, N, 2) array of (row, col) positions. Valid means: row 0 equals the starts,
every step is a wait or a 4-neighbour move onto a free cell inside the map, no two agents share
a cell at any time (vertex conflict), no two agents swap cells in one step (edge conflict),
and (unless `require_goals=False`) every agent is on its goal in the last row. Following and
rotations of 3+ agents are allowed, as in POGEMA's `soft` collision rule.
"""
from __future__ import annotations

import numpy as np

from mapf_gpt_core import ACTION_MOVES
from mapf_gpt_core.errors import MapfGptError


class PlanError(MapfGptError, ValueError):
    """A plan breaks a rule; `agent`, `step` and `kind` say where and which."""

    def __init__(self, message: str, agent: int | None = None, step: int | None = None,
                 kind: str = ""):
        super().__init__(message)
        self.agent = agent
        self.step = step
        self.kind = kind


def validate_plan(grid, starts, goals, paths, require_goals: bool = True) -> None:
    grid = np.asarray(grid, dtype=bool)
    if grid.ndim != 2:
        raise PlanError(f"grid must be 2-D, got shape {grid.shape}", kind="input")
    h, w = grid.shape
    paths = np.asarray(paths)
    starts = np.asarray(starts, dtype=np.int64).reshape(-1, 2)
    goals = np.asarray(goals, dtype=np.int64).reshape(-1, 2)
    n = len(starts)
    if paths.ndim != 3 or paths.shape[2] != 2 or paths.shape[1] != n or paths.shape[0] < 1:
        raise PlanError(f"paths must have shape (T+1, {n}, 2), got {paths.shape}", kind="shape")
    if len(goals) != n:
        raise PlanError(f"{n} starts but {len(goals)} goals", kind="input")
    paths = paths.astype(np.int64)

    bad = np.nonzero(np.any(paths[0] != starts, axis=1))[0]
    if len(bad):
        i = int(bad[0])
        raise PlanError(f"agent {i}: plan starts at {paths[0, i].tolist()}, not at its start "
                        f"{starts[i].tolist()}", agent=i, step=0, kind="start")

    inside = (paths[..., 0] >= 0) & (paths[..., 0] < h) & (paths[..., 1] >= 0) & (paths[..., 1] < w)
    if not inside.all():
        t, i = map(int, np.argwhere(~inside)[0])
        raise PlanError(f"agent {i} at step {t}: {paths[t, i].tolist()} is outside the "
                        f"{h}x{w} map", agent=i, step=t, kind="outside")
    blocked = grid[paths[..., 0], paths[..., 1]]
    if blocked.any():
        t, i = map(int, np.argwhere(blocked)[0])
        raise PlanError(f"agent {i} at step {t}: {paths[t, i].tolist()} is an obstacle",
                        agent=i, step=t, kind="obstacle")

    if len(paths) > 1:
        step = np.abs(np.diff(paths, axis=0)).sum(axis=2)
        if (step > 1).any():
            t, i = map(int, np.argwhere(step > 1)[0])
            raise PlanError(f"agent {i} at step {t + 1}: jumps from {paths[t, i].tolist()} to "
                            f"{paths[t + 1, i].tolist()} (not a wait or a 4-neighbour move)",
                            agent=i, step=t + 1, kind="move")

    cells = paths[..., 0] * w + paths[..., 1]  # (T+1, N)
    if n > 1:
        srt = np.sort(cells, axis=1)
        dup = srt[:, 1:] == srt[:, :-1]
        if dup.any():
            t, k = map(int, np.argwhere(dup)[0])
            who = np.nonzero(cells[t] == srt[t, k])[0]
            raise PlanError(f"vertex conflict at step {t}: agents {int(who[0])} and {int(who[1])} "
                            f"both at {paths[t, who[0]].tolist()}", agent=int(who[0]), step=t,
                            kind="vertex")
        if len(paths) > 1:
            _check_swaps(cells, paths, h * w)

    if require_goals:
        bad = np.nonzero(np.any(paths[-1] != goals, axis=1))[0]
        if len(bad):
            i = int(bad[0])
            raise PlanError(f"agent {i}: ends at {paths[-1, i].tolist()}, not at its goal "
                            f"{goals[i].tolist()}", agent=i, step=len(paths) - 1, kind="goal")


def _check_swaps(cells: np.ndarray, paths: np.ndarray, ncell: int) -> None:
    src, dst = cells[:-1], cells[1:]
    moving = src != dst
    t_idx, a_idx = np.nonzero(moving)
    if len(t_idx) == 0:
        return
    s, d = src[t_idx, a_idx], dst[t_idx, a_idx]
    key = (t_idx * ncell + s) * ncell + d
    rev = (t_idx * ncell + d) * ncell + s
    hit = np.isin(rev, key)
    if hit.any():
        k = int(np.argmax(hit))
        t, i = int(t_idx[k]), int(a_idx[k])
        j = int(a_idx[(key == rev[k])][0])
        raise PlanError(f"swap conflict at step {t + 1}: agents {min(i, j)} and {max(i, j)} "
                        f"exchange {paths[t, i].tolist()} and {paths[t + 1, i].tolist()}",
                        agent=min(i, j), step=t + 1, kind="swap")


def paths_to_actions(paths) -> np.ndarray:
    """(T+1, N, 2) positions -> (T, N) int64 POGEMA actions (0 wait, 1 up, 2 down, 3 left, 4 right)."""
    paths = np.asarray(paths, dtype=np.int64)
    if paths.ndim != 3 or paths.shape[2] != 2:
        raise ValueError(f"paths must have shape (T+1, N, 2), got {paths.shape}")
    delta = np.diff(paths, axis=0)  # (T, N, 2)
    code = (delta[..., 0] + 1) * 3 + (delta[..., 1] + 1)
    lut = np.full(9, -1, dtype=np.int64)
    for a, (dr, dc) in enumerate(ACTION_MOVES.tolist()):
        lut[(dr + 1) * 3 + (dc + 1)] = a
    ok = (np.abs(delta) <= 1).all(axis=2)
    actions = np.where(ok, lut[np.clip(code, 0, 8)], -1)
    if (actions < 0).any():
        t, i = map(int, np.argwhere(actions < 0)[0])
        raise ValueError(f"agent {i} at step {t + 1}: move {delta[t, i].tolist()} is not an action")
    return actions
