"""The no-model baseline: every agent steps along a shortest path to its goal and waits when
the next cell is occupied right now.

Rule (deterministic): the action is the first of up, down, left, right that decreases the
agent's BFS distance to its goal; wait on the goal, when the goal is unreachable, or when the
chosen cell holds an agent at the current positions.

It scales to large fleets without a distance field per goal:
- when the rectangle spanned by an agent and its goal is obstacle-free (an O(1) prefix-sum
  test), the shortest path is a staircase and the move is read off the offset;
- otherwise the agent gets a path from one BFS grown from its goal until it reaches the agent
  (early exit), stored in a shared pool and followed while the agent stays on it. An agent
  only ever waits or takes the planned move, so a plan is rebuilt only if someone moves the
  agent off it.
"""
from __future__ import annotations

import numpy as np
from numba import njit

_NO_PLAN = -1
_UNREACHABLE = -2


@njit(cache=True, inline="always")
def _move_to(cell, nxt, w):
    d = nxt - cell
    if d == -w:
        return 1
    if d == w:
        return 2
    if d == -1:
        return 3
    return 4


@njit(cache=True)
def _choose(free, csum, pos, goals, pool, ptr, end, stuck, actions, need):
    """actions[i] from the staircase rule or the stored plan; need[i] = a plan is missing."""
    h, w = free.shape
    n_need = 0
    for i in range(pos.shape[0]):
        r, c = pos[i, 0], pos[i, 1]
        gr, gc = goals[i, 0], goals[i, 1]
        need[i] = False
        if r == gr and c == gc:
            actions[i] = 0
            continue
        r0, r1 = min(r, gr), max(r, gr) + 1
        c0, c1 = min(c, gc), max(c, gc) + 1
        if csum[r1, c1] - csum[r0, c1] - csum[r1, c0] + csum[r0, c0] == 0:
            if gr < r:
                actions[i] = 1
            elif gr > r:
                actions[i] = 2
            elif gc < c:
                actions[i] = 3
            else:
                actions[i] = 4
            continue
        cell = r * w + c
        p = ptr[i]
        if p == _UNREACHABLE and stuck[i] == cell:
            actions[i] = 0
            continue
        if p >= 0 and pool[p] != cell and p + 1 < end[i] and pool[p + 1] == cell:
            p += 1
            ptr[i] = p
        if p >= 0 and pool[p] == cell and p + 1 < end[i]:
            actions[i] = _move_to(cell, pool[p + 1], w)
        else:
            actions[i] = 0
            need[i] = True
            n_need += 1
    return n_need


@njit(cache=True)
def _plan(free, pos, goals, agents, stamp, dist, queue, out):
    """For each listed agent, a BFS from its goal until it reaches the agent, then the walk
    back taking the first distance-decreasing neighbour in the order up, down, left, right.
    Returns (cells, offsets): agent k's path is cells[offsets[k]:offsets[k+1]], agent cell
    first, goal last; a path of length 0 means unreachable."""
    h, w = free.shape
    offsets = np.zeros(agents.size + 1, np.int64)
    used = 0
    for k in range(agents.size):
        i = agents[k]
        s = pos[i, 0] * w + pos[i, 1]
        g = goals[i, 0] * w + goals[i, 1]
        mark = stamp[h * w] + 1
        stamp[h * w] = mark
        stamp[g] = mark
        dist[g] = 0
        queue[0] = g
        head, tail = 0, 1
        found = s == g
        while head < tail and not found:
            cell = queue[head]
            head += 1
            r, c = cell // w, cell % w
            for m in range(4):
                if m == 0:
                    if r == 0:
                        continue
                    nxt = cell - w
                elif m == 1:
                    if r + 1 >= h:
                        continue
                    nxt = cell + w
                elif m == 2:
                    if c == 0:
                        continue
                    nxt = cell - 1
                else:
                    if c + 1 >= w:
                        continue
                    nxt = cell + 1
                if stamp[nxt] == mark or not free[nxt // w, nxt % w]:
                    continue
                stamp[nxt] = mark
                dist[nxt] = dist[cell] + 1
                queue[tail] = nxt
                tail += 1
                if nxt == s:
                    found = True
                    break
        if not found:
            offsets[k + 1] = used
            continue
        length = dist[s] + 1
        if used + length > out.size:
            grown = np.empty(max(2 * out.size, used + length), out.dtype)
            grown[:used] = out[:used]
            out = grown
        cell = s
        out[used] = cell
        for step in range(1, length):
            r, c = cell // w, cell % w
            want = dist[cell] - 1
            if r > 0 and stamp[cell - w] == mark and dist[cell - w] == want:
                cell = cell - w
            elif r + 1 < h and stamp[cell + w] == mark and dist[cell + w] == want:
                cell = cell + w
            elif c > 0 and stamp[cell - 1] == mark and dist[cell - 1] == want:
                cell = cell - 1
            else:
                cell = cell + 1
            out[used + step] = cell
        used += length
        offsets[k + 1] = used
    return out[:used], offsets


@njit(cache=True)
def _wait_if_occupied(pos, actions, occupied, w):
    for i in range(pos.shape[0]):
        occupied[pos[i, 0] * w + pos[i, 1]] = True
    for i in range(pos.shape[0]):
        a = actions[i]
        if a == 0:
            continue
        cell = pos[i, 0] * w + pos[i, 1]
        if a == 1:
            nxt = cell - w
        elif a == 2:
            nxt = cell + w
        elif a == 3:
            nxt = cell - 1
        else:
            nxt = cell + 1
        if occupied[nxt]:
            actions[i] = 0
    for i in range(pos.shape[0]):
        occupied[pos[i, 0] * w + pos[i, 1]] = False


class ShortestPathPolicy:
    """Shortest-path-and-wait baseline for fixed goals. `act_from_positions(positions)` gives
    the (N,) int64 actions for the current (N, 2) positions."""

    def __init__(self, grid, goals):
        self.grid = np.ascontiguousarray(np.asarray(grid, dtype=bool))
        if self.grid.ndim != 2 or 0 in self.grid.shape:
            raise ValueError(f"grid must be a non-empty 2-D array, got shape {self.grid.shape}")
        self.goals = np.ascontiguousarray(np.asarray(goals, dtype=np.int64))
        if self.goals.ndim != 2 or self.goals.shape[1] != 2:
            raise ValueError(f"goals must have shape (N, 2), got {self.goals.shape}")
        h, w = self.grid.shape
        g = self.goals
        off = (g[:, 0] < 0) | (g[:, 0] >= h) | (g[:, 1] < 0) | (g[:, 1] >= w)
        if off.any():
            i = int(np.flatnonzero(off)[0])
            raise ValueError(f"agent {i}: goal {tuple(g[i].tolist())} is off the {h}x{w} map")
        blocked = self.grid[g[:, 0], g[:, 1]]
        if blocked.any():
            i = int(np.flatnonzero(blocked)[0])
            raise ValueError(f"agent {i}: goal {tuple(g[i].tolist())} is an obstacle")
        n = len(g)
        self._free = ~self.grid
        self._csum = np.zeros((h + 1, w + 1), np.int32)
        self._csum[1:, 1:] = np.cumsum(np.cumsum(self.grid, 0, dtype=np.int32), 1, dtype=np.int32)
        self._ptr = np.full(n, _NO_PLAN, np.int64)
        self._end = np.zeros(n, np.int64)
        self._stuck = np.full(n, -1, np.int64)
        self._pool = np.empty(0, np.int64)
        self._actions = np.zeros(n, np.int64)
        self._need = np.zeros(n, np.bool_)
        self._occupied = np.zeros(h * w, np.bool_)
        self._bfs = None     # (stamp, dist, queue), allocated on the first plan

    def act_from_positions(self, positions) -> np.ndarray:
        pos = np.ascontiguousarray(np.asarray(positions, dtype=np.int64))
        if pos.shape != self.goals.shape:
            raise ValueError(f"positions must have shape {self.goals.shape}, got {pos.shape}")
        actions = self._actions
        n_need = _choose(self._free, self._csum, pos, self.goals, self._pool, self._ptr,
                         self._end, self._stuck, actions, self._need)
        if n_need:
            self._replan(pos, np.flatnonzero(self._need))
            _choose(self._free, self._csum, pos, self.goals, self._pool, self._ptr,
                    self._end, self._stuck, actions, self._need)
        _wait_if_occupied(pos, actions, self._occupied, self.grid.shape[1])
        return actions.copy()

    def _replan(self, pos, agents):
        h, w = self.grid.shape
        if self._bfs is None:
            self._bfs = (np.zeros(h * w + 1, np.int64), np.empty(h * w, np.int64),
                         np.empty(h * w, np.int64))
        cells, offsets = _plan(self._free, pos, self.goals, agents.astype(np.int64), *self._bfs,
                               np.empty(1024, np.int64))
        # Plans of agents that were moved off their paths become garbage; compact when the
        # pool is mostly garbage so it stays proportional to the live plans.
        live = self._ptr >= 0
        live[agents] = False
        if self._pool.size > 4 * (cells.size + 1024) and self._pool.size > 2 * int((self._end - np.maximum(self._ptr, 0))[live].sum()):
            self._compact(live)
        base = self._pool.size
        self._pool = np.concatenate([self._pool, cells])
        lengths = np.diff(offsets)
        reach = lengths > 0
        self._ptr[agents] = np.where(reach, base + offsets[:-1], _UNREACHABLE)
        self._end[agents] = base + offsets[1:]
        self._stuck[agents] = np.where(reach, -1, pos[agents, 0] * w + pos[agents, 1])

    def _compact(self, live):
        keep = np.flatnonzero(live)
        lengths = self._end[keep] - self._ptr[keep]
        starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
        idx = np.repeat(self._ptr[keep] - starts, lengths) + np.arange(lengths.sum())
        self._pool = self._pool[idx]
        self._ptr[keep] = starts
        self._end[keep] = starts + lengths
        dead = ~live & (self._ptr >= 0)
        self._ptr[dead] = _NO_PLAN
