"""Full-map distance fields cached per goal cell, in bounded memory (the cost-to-go of goals
that change: lifelong MAPF).

On maps whose field is small (64 x 64: 16 KiB), one BFS from a goal cell gives every agent
heading there its exact window for as long as it keeps that goal, wherever it walks: no patch
to recompute when the window moves. A field is computed the first time a goal cell is needed
(in lifelong episodes: on the first observation after an agent's arrival gives it that goal)
and kept, keyed by the cell, so a goal cell that comes back (a sequence cycling, a station two
agents share, a generator redrawing it) costs nothing. The cache holds at most
`budget_bytes // (H * W * 4)` fields and evicts the least recently used; CostToGo uses it
only when that is at least twice the number of agents (else its per-agent patches). Tokens
never depend on it: both are exact distances.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

from mapf_gpt_core.costtogo_values import (TOKEN_ABOVE, TOKEN_UNDEFINED, VALUE_LIMIT, WINDOW_RADIUS,
                                          encode_value, greedy_bits)
from mapf_gpt_core.numba_cache import drop_stale

drop_stale("goalfields")  # this module compiles costtogo_values.py's kernels into its own

PARALLEL_MIN_FIELDS = 8  # fewer BFS than this run serially (waking threads costs more)
FULL = np.int64(1) << 40  # radius of a field computed over the whole component
_BLOCKED, _UNSEEN = -2, -1
REACH = VALUE_LIMIT  # cells farther than D(agent) + this all read +40 (token 43)


@njit(cache=True, inline="always")
def _bfs_framed(template, wp, start, target, field, queue):
    """BFS from `start` over a framed map (flat, row stride wp). `field` starts as `template`
    (-2 blocked or frame, -1 free) and gets exact distances. With `target` >= 0 the BFS stops
    once every cell within D(target) + 20 is labelled (farther cells all encode as +40): returns that radius (FULL when it
    ran to the end). Cells left at -1 are farther than the radius or unreachable."""
    field[:] = template
    field[start] = 0
    queue[0] = start
    head, tail = 0, 1
    limit = FULL
    while head < tail:
        cell = queue[head]
        head += 1
        d = field[cell]
        if d > limit:
            return limit
        if cell == target:
            limit = d + REACH
        d += 1
        nb = cell - wp
        if field[nb] == _UNSEEN:
            field[nb] = d
            queue[tail] = nb
            tail += 1
        nb = cell + wp
        if field[nb] == _UNSEEN:
            field[nb] = d
            queue[tail] = nb
            tail += 1
        nb = cell - 1
        if field[nb] == _UNSEEN:
            field[nb] = d
            queue[tail] = nb
            tail += 1
        nb = cell + 1
        if field[nb] == _UNSEEN:
            field[nb] = d
            queue[tail] = nb
            tail += 1
    return FULL


@njit(cache=True)
def _fields_serial(template, w, cells, targets, slots, fields, radius):
    wp = w + 2
    queue = np.empty(template.shape[0], dtype=np.int32)
    for k in range(cells.shape[0]):
        r, c = cells[k] // w, cells[k] % w
        t = targets[k]
        tp = -1 if t < 0 else (t // w + 1) * wp + t % w + 1
        radius[slots[k]] = _bfs_framed(template, wp, (r + 1) * wp + c + 1, tp,
                                       fields[slots[k]], queue)


@njit(cache=True, parallel=True)
def _fields_parallel(template, w, cells, targets, slots, fields, radius):
    wp = w + 2
    for k in prange(cells.shape[0]):
        queue = np.empty(template.shape[0], dtype=np.int32)
        r, c = cells[k] // w, cells[k] % w
        t = targets[k]
        tp = -1 if t < 0 else (t // w + 1) * wp + t % w + 1
        radius[slots[k]] = _bfs_framed(template, wp, (r + 1) * wp + c + 1, tp,
                                       fields[slots[k]], queue)


@njit(cache=True)
def fill_windows(out, bits, agents, positions, goals, fields, slot_of_cell, radius, labels,
                 short):
    """Window tokens out[i, :121] and greedy bits of each agent i of `agents` from the field
    of its goal cell (cached, the agent in the goal's component). A free cell the field did
    not reach is beyond its radius (>= D(agent) + 20: token 43) when it lies in the goal's
    component (`labels`), else undefined. An agent standing beyond radius - 20 gets short[k]
    = True and no window; returns how many."""
    h, w = labels.shape
    wp = w + 2
    n_short = 0
    for k in range(agents.shape[0]):
        i = agents[k]
        s = slot_of_cell[goals[i, 0] * w + goals[i, 1]]
        f = fields[s]
        r, c = positions[i, 0], positions[i, 1]
        m = f[(r + 1) * wp + c + 1]
        goal_label = labels[goals[i, 0], goals[i, 1]]
        if m < 0 or m + REACH > radius[s]:
            short[k] = True
            n_short += 1
            continue
        short[k] = False
        t = 0
        for rr in range(r - WINDOW_RADIUS, r + WINDOW_RADIUS + 1):
            inside_r = 0 <= rr < h
            base = (rr + 1) * wp + 1
            for cc in range(c - WINDOW_RADIUS, c + WINDOW_RADIUS + 1):
                if inside_r and 0 <= cc < w:
                    d = f[base + cc]
                    if d >= 0:
                        out[i, t] = encode_value(d, m)
                    elif d == _UNSEEN and labels[rr, cc] == goal_label:
                        out[i, t] = TOKEN_ABOVE
                    else:
                        out[i, t] = TOKEN_UNDEFINED
                else:
                    out[i, t] = TOKEN_UNDEFINED
                t += 1
        bits[i] = greedy_bits(out[i])
    return n_short


class GoalFieldCache:
    """`GoalFieldCache(grid, budget_bytes)`: `ensure(cells)` makes sure the fields of the given
    flat goal cells (row * W + col, distinct, at most `capacity`) are cached, computing the
    missing ones and evicting the least recently used others; `slot_of_cell[cell]` is then
    the field's row in `fields`: distances on the map framed by one cell, flat
    ((H + 2) * (W + 2) int32: -2 blocked, -1 unreachable or beyond the field's `radius`)."""

    def __init__(self, grid: np.ndarray, budget_bytes: int):
        grid = np.ascontiguousarray(grid, dtype=bool)
        h, w = grid.shape
        self.shape = (h, w)
        template = np.full((h + 2, w + 2), _BLOCKED, dtype=np.int32)
        template[1:-1, 1:-1][~grid] = _UNSEEN
        self.template = template.ravel()
        self.field_bytes = (h + 2) * (w + 2) * 4
        self.capacity = int(min(int(budget_bytes) // self.field_bytes, int((~grid).sum())))
        self.fields = np.empty((0, self.template.size), dtype=np.int32)
        self.slot_of_cell = np.full(h * w, -1, dtype=np.int64)
        self.cell_of_slot = np.full(0, -1, dtype=np.int64)
        self.used = np.zeros(0, dtype=np.int64)
        self.radius = np.zeros(0, dtype=np.int64)
        self.assigned = 0   # slots 0..assigned-1 have held a field
        self.clock = 0
        self.fields_computed = 0  # statistics, for benchmarks

    @property
    def nbytes(self) -> int:
        return self.fields.nbytes

    def _grow(self, wanted: int) -> None:
        size = self.fields.shape[0]
        if wanted <= size:
            return
        new = min(self.capacity, max(wanted, 2 * size, 16))
        fields = np.empty((new, self.template.size), dtype=np.int32)
        fields[:size] = self.fields
        self.fields = fields
        self.cell_of_slot = np.concatenate([self.cell_of_slot, np.full(new - size, -1, np.int64)])
        self.used = np.concatenate([self.used, np.zeros(new - size, np.int64)])
        self.radius = np.concatenate([self.radius, np.zeros(new - size, np.int64)])

    def ensure(self, cells: np.ndarray, targets: np.ndarray | None = None) -> None:
        """`targets` (flat cells, one per cell, -1 none): a new field's BFS may stop once it
        covers the window of an agent standing there (the agent walking towards the goal
        stays covered); `complete` finishes a field that turns out too short."""
        if cells.size > self.capacity:
            raise ValueError(f"{cells.size} goal fields at once, the cache holds {self.capacity}")
        self.clock += 1
        have = self.slot_of_cell[cells]
        self.used[have[have >= 0]] = self.clock
        missing = cells[have < 0]
        k = missing.size
        if k == 0:
            return
        fresh = min(k, self.capacity - self.assigned)   # never-used slots first
        self._grow(self.assigned + fresh)
        cand = np.arange(self.assigned, self.assigned + fresh, dtype=np.int64)
        self.assigned += fresh
        if fresh < k:   # then the least recently used, never one needed now
            old = np.flatnonzero(self.used[:self.assigned] < self.clock)
            old = old[np.argpartition(self.used[old], k - fresh - 1)[:k - fresh]]
            prev = self.cell_of_slot[old]
            self.slot_of_cell[prev] = -1
            cand = np.concatenate([cand, old])
        self.cell_of_slot[cand] = missing
        self.slot_of_cell[missing] = cand
        self.used[cand] = self.clock
        far = (np.full(k, -1, np.int64) if targets is None
               else np.asarray(targets, np.int64)[have < 0])
        self._compute(missing, far, cand)

    def _compute(self, cells, targets, slots) -> None:
        compute = _fields_parallel if cells.size >= PARALLEL_MIN_FIELDS else _fields_serial
        compute(self.template, self.shape[1], cells, targets, slots, self.fields, self.radius)
        self.fields_computed += int(cells.size)

    def complete(self, cells: np.ndarray) -> None:
        """Recompute the (cached) fields of `cells` over the whole component."""
        self._compute(cells, np.full(cells.size, -1, np.int64), self.slot_of_cell[cells])
