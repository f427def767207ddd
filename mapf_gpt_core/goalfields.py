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

from mapf_gpt_core.costtogo import WINDOW_RADIUS, encode_value, greedy_bits

PARALLEL_MIN_FIELDS = 8  # fewer BFS than this run serially (waking threads costs more)


@njit(cache=True, inline="always")
def _bfs_framed(free_p, wp, start, field, queue):
    """BFS over a map framed by one blocked cell on every side (flat, row stride wp): no
    bounds checks. field (flat, framed) gets the distance, -1 where the start cannot reach."""
    field[:] = -1
    field[start] = 0
    queue[0] = start
    head, tail = 0, 1
    while head < tail:
        cell = queue[head]
        head += 1
        d = field[cell] + 1
        nb = cell - wp
        if free_p[nb] and field[nb] < 0:
            field[nb] = d
            queue[tail] = nb
            tail += 1
        nb = cell + wp
        if free_p[nb] and field[nb] < 0:
            field[nb] = d
            queue[tail] = nb
            tail += 1
        nb = cell - 1
        if free_p[nb] and field[nb] < 0:
            field[nb] = d
            queue[tail] = nb
            tail += 1
        nb = cell + 1
        if free_p[nb] and field[nb] < 0:
            field[nb] = d
            queue[tail] = nb
            tail += 1
    field[start] = 0


@njit(cache=True)
def _fields_serial(free_p, w, cells, slots, fields):
    wp = w + 2
    queue = np.empty(free_p.shape[0], dtype=np.int32)
    for k in range(cells.shape[0]):
        r, c = cells[k] // w, cells[k] % w
        _bfs_framed(free_p, wp, (r + 1) * wp + c + 1, fields[slots[k]], queue)


@njit(cache=True, parallel=True)
def _fields_parallel(free_p, w, cells, slots, fields):
    wp = w + 2
    for k in prange(cells.shape[0]):
        queue = np.empty(free_p.shape[0], dtype=np.int32)
        r, c = cells[k] // w, cells[k] % w
        _bfs_framed(free_p, wp, (r + 1) * wp + c + 1, fields[slots[k]], queue)


@njit(cache=True)
def fill_windows(out, bits, agents, positions, goals, fields, slot_of_cell, h, w):
    """Window tokens out[i, :121] and greedy bits of each agent i of `agents` from the field
    of its goal cell (which must be cached and reachable from the agent)."""
    wp = w + 2
    for k in range(agents.shape[0]):
        i = agents[k]
        f = fields[slot_of_cell[goals[i, 0] * w + goals[i, 1]]]
        r, c = positions[i, 0], positions[i, 1]
        m = f[(r + 1) * wp + c + 1]
        t = 0
        for rr in range(r - WINDOW_RADIUS, r + WINDOW_RADIUS + 1):
            inside_r = 0 <= rr < h
            base = (rr + 1) * wp + 1
            for cc in range(c - WINDOW_RADIUS, c + WINDOW_RADIUS + 1):
                d = f[base + cc] if inside_r and 0 <= cc < w else -1
                out[i, t] = encode_value(d, m)
                t += 1
        bits[i] = greedy_bits(out[i])


class GoalFieldCache:
    """`GoalFieldCache(grid, budget_bytes)`: `ensure(cells)` makes sure the fields of the given
    flat goal cells (row * W + col, distinct, at most `capacity`) are cached, computing the
    missing ones and evicting the least recently used others; `slot_of_cell[cell]` is then
    the field's row in `fields`: distances on the map framed by one cell, flat
    ((H + 2) * (W + 2) int32, -1 where the goal cannot be reached)."""

    def __init__(self, grid: np.ndarray, budget_bytes: int):
        grid = np.ascontiguousarray(grid, dtype=bool)
        h, w = grid.shape
        self.shape = (h, w)
        free_p = np.zeros((h + 2, w + 2), dtype=np.bool_)
        free_p[1:-1, 1:-1] = ~grid
        self.free_p = free_p.ravel()
        self.field_bytes = (h + 2) * (w + 2) * 4
        self.capacity = int(min(int(budget_bytes) // self.field_bytes, int((~grid).sum())))
        self.fields = np.empty((0, self.free_p.size), dtype=np.int32)
        self.slot_of_cell = np.full(h * w, -1, dtype=np.int64)
        self.cell_of_slot = np.full(0, -1, dtype=np.int64)
        self.used = np.zeros(0, dtype=np.int64)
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
        fields = np.empty((new, self.free_p.size), dtype=np.int32)
        fields[:size] = self.fields
        self.fields = fields
        self.cell_of_slot = np.concatenate([self.cell_of_slot, np.full(new - size, -1, np.int64)])
        self.used = np.concatenate([self.used, np.zeros(new - size, np.int64)])

    def ensure(self, cells: np.ndarray) -> None:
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
        compute = _fields_parallel if k >= PARALLEL_MIN_FIELDS else _fields_serial
        compute(self.free_p, self.shape[1], missing, cand, self.fields)
        self.fields_computed += int(k)
