"""Cost-to-go windows for the MAPF-GPT observation (the first 121 tokens).

Every agent sees the 11x11 window around its own cell. Each window cell holds the exact
4-connected shortest-path distance D(x) to the agent's goal, relative to the agent's own
distance m, encoded as MAPF-GPT does:

- token 41 (-80): D(x) undefined (obstacle, off the map, or cannot reach the goal);
- token 42 (-40): m undefined (the agent cannot reach its goal) but D(x) is defined, or
  D(x) - m < -20;
- token 43 (+40): D(x) - m > 20;
- token 20 + v otherwise, v = D(x) - m.

Exact distances without a full-map field per agent. Each step an agent falls in one of three
modes:

0. *Manhattan*: no obstacle lies in the box spanned by the goal and the (on-map part of the)
   window, so every window cell's distance is its Manhattan distance to the goal (any
   monotone path inside that box is free). Tested with a 2-D prefix sum of obstacles; needs
   no memory. Every agent on an empty map is in this mode.
1. *Own cell unreachable* (different connected components): the window needs only the
   component labels (the goal's component shows as 42, everything else as 41).
2. *Patch*: the agent owns a slot holding exact distances on a (11+2S)^2 patch around its
   window, shifted towards the goal (agents mostly walk that way, and the part of the
   patch between agent and goal costs no extra BFS area). A patch is computed by a BFS from
   the goal restricted to a box R (the box spanned by goal and patch, plus a margin). The restricted distance d_R(x)
   is an upper bound; it is exact when no path that leaves R can be shorter. A path that
   leaves R first crosses R's border from an inside cell b to an outside free cell y, so it is
   at least d_R(b) + 1 + |y - x|_1 long; the minimum of that over each border is a 1-D L1
   distance transform. Cells whose bound is not met are stored as unknown; if any *window*
   cell is unknown, R grows (up to the whole map, where everything is exact). A patch is
   recomputed when the window moves onto an unknown or outside cell, or the goal changes.
   Slots live in a pool limited by a memory budget; when more agents need patches than fit,
   the least recently used slots are recomputed later (tokens never depend on the budget).

Where the budget holds whole-map fields for twice as many goals as there are agents (small and
medium maps), mode 2 reads the window from the goal cell's cached full-map BFS field instead
(mapf_gpt_core.goalfields): it never needs recomputing while the agent walks, and a goal that
changes (lifelong MAPF) costs one BFS per goal cell not yet cached, stopped once it covers the
window of the agent that needs it, to D(agent) + 20 (completed later if another agent needs
more).
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

from mapf_gpt_core.maps import connected_components
# (VALUE_LIMIT and TOKEN_ABOVE are named here too, for importers of this module)
from mapf_gpt_core.costtogo_values import (TOKEN_ABOVE, TOKEN_BELOW, TOKEN_UNDEFINED,  # noqa: F401
                                          TOKEN_ZERO, VALUE_LIMIT, WINDOW_RADIUS, WINDOW_SIDE,
                                          encode_value, greedy_bits)
from mapf_gpt_core.numba_cache import drop_stale

drop_stale("costtogo")  # this module compiles costtogo_values.py's kernels into its own

MODE_MANHATTAN, MODE_UNREACHABLE, MODE_PATCH = 0, 1, 2
_UNDEF = -1  # patch value: obstacle, off the map or not connected to the goal
_UNKNOWN = -2  # patch value: not certified exact
_INF = np.int64(1) << 40

PATCH_SLACK = 20  # cells of patch beyond the window on each side
FIRST_MARGIN = 8  # initial margin of the BFS box around goal and patch (grows x4)
DEFAULT_MEMORY_BUDGET = 512 * 2**20


# --- static map data ---------------------------------------------------------------------

def obstacle_prefix_sum(grid: np.ndarray) -> np.ndarray:
    """(H+1, W+1) int32 S with S[r, c] = number of obstacles in grid[:r, :c]."""
    s = np.zeros((grid.shape[0] + 1, grid.shape[1] + 1), dtype=np.int32)
    np.cumsum(np.cumsum(grid, axis=0, dtype=np.int32), axis=1, dtype=np.int32, out=s[1:, 1:])
    return s


@njit(cache=True, inline="always")
def _obstacles_in(prefix, r0, r1, c0, c1):
    return prefix[r1 + 1, c1 + 1] - prefix[r0, c1 + 1] - prefix[r1 + 1, c0] + prefix[r0, c0]


# --- per-step kernels ----------------------------------------------------------------------

@njit(cache=True, inline="always")
def _fill_manhattan(out, i, r, c, gr, gc, h, w):
    # |v| <= 10 inside the window, so no clipping; off-map cells are undefined
    m_r, m_c = abs(r - gr), abs(c - gc)
    t = 0
    for rr in range(r - WINDOW_RADIUS, r + WINDOW_RADIUS + 1):
        if rr < 0 or rr >= h:
            for _ in range(WINDOW_SIDE):
                out[i, t] = TOKEN_UNDEFINED
                t += 1
            continue
        row_part = abs(rr - gr) - m_r + TOKEN_ZERO - m_c
        for cc in range(c - WINDOW_RADIUS, c + WINDOW_RADIUS + 1):
            if 0 <= cc < w:
                out[i, t] = row_part + abs(cc - gc)
            else:
                out[i, t] = TOKEN_UNDEFINED
            t += 1


@njit(cache=True, inline="always")
def _fill_unreachable(out, i, labels, r, c, goal_label, h, w):
    t = 0
    for rr in range(r - WINDOW_RADIUS, r + WINDOW_RADIUS + 1):
        for cc in range(c - WINDOW_RADIUS, c + WINDOW_RADIUS + 1):
            inside = 0 <= rr < h and 0 <= cc < w
            out[i, t] = TOKEN_BELOW if inside and labels[rr, cc] == goal_label \
                else TOKEN_UNDEFINED
            t += 1


@njit(cache=True, inline="always")
def _classify_one(k, prefix, labels, positions, goals, order, slot_of, slot_origin, slot_goal,
                  pool, mode, valid, out, bits, pos_s, goals_s):
    """Agent order[k]: its mode; the window of Manhattan and unreachable agents, and of patch
    agents whose slot still covers the window (valid). Also writes rank-ordered copies of the
    cells (pos_s, goals_s) for the agent-block pass."""
    h, w = labels.shape
    side = pool.shape[1]
    i = order[k]
    r, c = positions[i, 0], positions[i, 1]
    gr, gc = goals[i, 0], goals[i, 1]
    pos_s[k, 0], pos_s[k, 1] = r, c
    goals_s[k, 0], goals_s[k, 1] = gr, gc
    wr0, wr1 = max(r - WINDOW_RADIUS, 0), min(r + WINDOW_RADIUS, h - 1)
    wc0, wc1 = max(c - WINDOW_RADIUS, 0), min(c + WINDOW_RADIUS, w - 1)
    valid[i] = False
    if _obstacles_in(prefix, min(wr0, gr), max(wr1, gr), min(wc0, gc), max(wc1, gc)) == 0:
        mode[i] = MODE_MANHATTAN
        _fill_manhattan(out, i, r, c, gr, gc, h, w)
        bits[i] = greedy_bits(out[i])
        return
    goal_label = labels[gr, gc]
    if labels[r, c] != goal_label:
        mode[i] = MODE_UNREACHABLE
        _fill_unreachable(out, i, labels, r, c, goal_label, h, w)
        bits[i] = 0
        return
    mode[i] = MODE_PATCH
    s = slot_of[i]
    if s < 0 or slot_goal[s, 0] != gr or slot_goal[s, 1] != gc:
        return
    # the whole window, off-map part included, must lie in the patch (stored undefined there)
    pr, pc = r - slot_origin[s, 0], c - slot_origin[s, 1]
    if pr < WINDOW_RADIUS or pc < WINDOW_RADIUS or pr + WINDOW_RADIUS >= side \
            or pc + WINDOW_RADIUS >= side:
        return
    valid[i] = _fill_from_patch(out, i, pool[s], pr, pc)
    if valid[i]:
        bits[i] = greedy_bits(out[i])


@njit(cache=True, parallel=True)
def _classify_parallel(prefix, labels, positions, goals, order, slot_of, slot_origin, slot_goal,
                       pool, mode, valid, out, bits, pos_s, goals_s):
    for k in prange(order.shape[0]):
        _classify_one(k, prefix, labels, positions, goals, order, slot_of, slot_origin,
                      slot_goal, pool, mode, valid, out, bits, pos_s, goals_s)


@njit(cache=True)
def _classify_serial(prefix, labels, positions, goals, order, slot_of, slot_origin, slot_goal,
                     pool, mode, valid, out, bits, pos_s, goals_s):
    for k in range(order.shape[0]):
        _classify_one(k, prefix, labels, positions, goals, order, slot_of, slot_origin,
                      slot_goal, pool, mode, valid, out, bits, pos_s, goals_s)


@njit(cache=True, inline="always")
def _fill_from_patch(out, i, patch, pr, pc):
    """Window of agent i from its patch (agent at patch cell pr, pc); False if the window
    touches an uncertified cell (the row is then left incomplete)."""
    m = patch[pr, pc]
    t = 0
    for a in range(pr - WINDOW_RADIUS, pr + WINDOW_RADIUS + 1):
        for b in range(pc - WINDOW_RADIUS, pc + WINDOW_RADIUS + 1):
            d = patch[a, b]
            if d == _UNKNOWN:
                return False
            out[i, t] = encode_value(d, m)
            t += 1
    return True


@njit(cache=True, inline="always")
def _lower_envelope(t: np.ndarray) -> None:
    """In place: t[k] <- min_j t[j] + |j - k| (1-D L1 distance transform)."""
    n = t.shape[0]
    for k in range(1, n):
        if t[k - 1] + 1 < t[k]:
            t[k] = t[k - 1] + 1
    for k in range(n - 2, -1, -1):
        if t[k + 1] + 1 < t[k]:
            t[k] = t[k + 1] + 1


@njit(cache=True)
def _compute_patch(free, labels, gr, gc, r, c, out, first_margin):
    """Exact distances to goal (gr, gc) on the patch out (side x side) around the window of
    (r, c); returns the patch origin (row, col). Window cells are always certified."""
    h, w = free.shape
    side = out.shape[0]
    slack = (side - WINDOW_SIDE) // 2
    half = (slack * 7) // 10  # shifted towards the goal: agents mostly walk that way
    o_r = r + min(max(gr - r, -half), half) - WINDOW_RADIUS - slack
    o_c = c + min(max(gc - c, -half), half) - WINDOW_RADIUS - slack
    qr0, qr1 = max(o_r, 0), min(o_r + side - 1, h - 1)
    qc0, qc1 = max(o_c, 0), min(o_c + side - 1, w - 1)
    wr0, wr1 = max(r - WINDOW_RADIUS, 0), min(r + WINDOW_RADIUS, h - 1)
    wc0, wc1 = max(c - WINDOW_RADIUS, 0), min(c + WINDOW_RADIUS, w - 1)
    goal_label = labels[gr, gc]
    margin = first_margin
    while True:
        br0, br1 = max(min(qr0, gr) - margin, 0), min(max(qr1, gr) + margin, h - 1)
        bc0, bc1 = max(min(qc0, gc) - margin, 0), min(max(qc1, gc) + margin, w - 1)
        bh, bw = br1 - br0 + 1, bc1 - bc0 + 1
        # one array with a blocked frame: -2 blocked, -1 free and unvisited, >= 0 distance
        stride = bw + 2
        dist = np.full((bh + 2) * stride, -2, dtype=np.int32)
        for lr in range(bh):
            base = (lr + 1) * stride + 1
            for lc in range(bw):
                if free[br0 + lr, bc0 + lc]:
                    dist[base + lc] = -1
        queue = np.empty(bh * bw, dtype=np.int32)
        start = (gr - br0 + 1) * stride + (gc - bc0 + 1)
        dist[start] = 0
        queue[0] = start
        head, tail = 0, 1
        while head < tail:
            cell = queue[head]
            head += 1
            d = dist[cell] + 1
            nb = cell - stride
            if dist[nb] == -1:
                dist[nb] = d
                queue[tail] = nb
                tail += 1
            nb = cell + stride
            if dist[nb] == -1:
                dist[nb] = d
                queue[tail] = nb
                tail += 1
            nb = cell - 1
            if dist[nb] == -1:
                dist[nb] = d
                queue[tail] = nb
                tail += 1
            nb = cell + 1
            if dist[nb] == -1:
                dist[nb] = d
                queue[tail] = nb
                tail += 1
        # Lower bounds on paths leaving the box through each side (infinite on a map border).
        top = np.full(bw, _INF, dtype=np.int64)
        bottom = np.full(bw, _INF, dtype=np.int64)
        left = np.full(bh, _INF, dtype=np.int64)
        right = np.full(bh, _INF, dtype=np.int64)
        if br0 > 0:
            for k in range(bw):
                v = dist[stride + 1 + k]
                if v >= 0 and free[br0 - 1, bc0 + k]:
                    top[k] = v
            _lower_envelope(top)
        if br1 < h - 1:
            for k in range(bw):
                v = dist[bh * stride + 1 + k]
                if v >= 0 and free[br1 + 1, bc0 + k]:
                    bottom[k] = v
            _lower_envelope(bottom)
        if bc0 > 0:
            for k in range(bh):
                v = dist[(k + 1) * stride + 1]
                if v >= 0 and free[br0 + k, bc0 - 1]:
                    left[k] = v
            _lower_envelope(left)
        if bc1 < w - 1:
            for k in range(bh):
                v = dist[(k + 1) * stride + bw]
                if v >= 0 and free[br0 + k, bc1 + 1]:
                    right[k] = v
            _lower_envelope(right)
        window_ok = True
        for pr in range(side):
            xr = o_r + pr
            for pc in range(side):
                xc = o_c + pc
                if xr < 0 or xr >= h or xc < 0 or xc >= w or labels[xr, xc] != goal_label:
                    out[pr, pc] = _UNDEF
                    continue
                lr, lc = xr - br0, xc - bc0
                d = dist[(lr + 1) * stride + lc + 1]
                bound = top[lc] + lr + 2
                bound = min(bound, bottom[lc] + (bh - 1 - lr) + 2)
                bound = min(bound, left[lr] + lc + 2)
                bound = min(bound, right[lr] + (bw - 1 - lc) + 2)
                if d >= 0 and d <= bound:
                    out[pr, pc] = d
                else:
                    out[pr, pc] = _UNKNOWN
                    if wr0 <= xr <= wr1 and wc0 <= xc <= wc1:
                        window_ok = False
        if window_ok:
            return o_r, o_c
        margin *= 4


@njit(cache=True, inline="always")
def _compute_patch_of(i, free, labels, positions, goals, slot_of, slot_origin, slot_goal, pool,
                      first_margin, out, bits):
    """Patch of agent i (it owns slot_of[i]), then its window."""
    s = slot_of[i]
    r, c = positions[i, 0], positions[i, 1]
    o_r, o_c = _compute_patch(free, labels, goals[i, 0], goals[i, 1], r, c, pool[s],
                              first_margin)
    slot_origin[s, 0] = o_r
    slot_origin[s, 1] = o_c
    slot_goal[s, 0] = goals[i, 0]
    slot_goal[s, 1] = goals[i, 1]
    _fill_from_patch(out, i, pool[s], r - o_r, c - o_c)
    bits[i] = greedy_bits(out[i])


@njit(cache=True, parallel=True)
def _compute_patches_parallel(free, labels, positions, goals, agents, slot_of, slot_origin,
                              slot_goal, pool, first_margin, out, bits):
    for k in prange(agents.shape[0]):
        _compute_patch_of(agents[k], free, labels, positions, goals, slot_of, slot_origin,
                          slot_goal, pool, first_margin, out, bits)


@njit(cache=True)
def _compute_patches_serial(free, labels, positions, goals, agents, slot_of, slot_origin,
                            slot_goal, pool, first_margin, out, bits):
    for k in range(agents.shape[0]):
        _compute_patch_of(agents[k], free, labels, positions, goals, slot_of, slot_origin,
                          slot_goal, pool, first_margin, out, bits)


PARALLEL_MIN_AGENTS = 4096  # below this a serial pass beats waking the worker threads


class CostToGo:
    """Fills the cost-to-go part of the tokens for all agents of one grid, exactly, with
    bounded memory (see the module docstring).

    memory_budget_bytes caps the patch pool (at least one patch is always kept); besides it
    the object holds O(H*W) int32 maps (component labels, obstacle prefix sums).
    patch_slack and first_margin only trade memory against recomputation; tokens do not
    depend on them."""

    def __init__(self, grid: np.ndarray, memory_budget_bytes: int | None = None,
                 patch_slack: int = PATCH_SLACK, first_margin: int = FIRST_MARGIN):
        if int(patch_slack) < 0 or int(first_margin) < 1:
            raise ValueError("patch_slack must be >= 0 and first_margin >= 1")
        self.grid = np.ascontiguousarray(grid, dtype=bool)
        self.free = ~self.grid
        self.labels, _ = connected_components(self.grid)  # -1 on obstacles
        self.prefix = obstacle_prefix_sum(self.grid)
        self.side = WINDOW_SIDE + 2 * int(patch_slack)
        self.first_margin = int(first_margin)
        budget = DEFAULT_MEMORY_BUDGET if memory_budget_bytes is None else memory_budget_bytes
        self.budget = int(budget)
        self.fields = None  # GoalFieldCache, when whole-map fields fit (see reset)
        self.max_slots = max(1, int(budget) // (self.side * self.side * 4))
        self.pool = np.empty((0, self.side, self.side), dtype=np.int32)
        self.slot_origin = np.zeros((0, 2), dtype=np.int64)
        self.slot_goal = np.full((0, 2), -1, dtype=np.int64)
        self.slot_agent = np.full(0, -1, dtype=np.int64)
        self.slot_used = np.zeros(0, dtype=np.int64)
        self.patches_computed = 0  # statistics, for benchmarks
        self.reset(0)

    def reset(self, num_agents: int) -> None:
        # Whole-map distance fields per goal cell (mapf_gpt_core.goalfields) when the budget
        # holds twice as many as there are agents (or one per free cell): then goals that
        # change cost one BFS per new goal cell; else per-agent patches.
        h, w = self.grid.shape
        wanted = min(2 * num_agents, int(self.free.sum()))
        if num_agents and self.budget // (h * w * 4) >= max(wanted, 1):
            if self.fields is None:
                from mapf_gpt_core.goalfields import GoalFieldCache
                self.fields = GoalFieldCache(self.grid, self.budget)
        else:
            self.fields = None
        self.slot_of = np.full(num_agents, -1, dtype=np.int64)
        self.slot_agent[:] = -1
        self.slot_goal[:] = -1
        self.mode = np.zeros(num_agents, dtype=np.int8)
        self.valid = np.zeros(num_agents, dtype=np.bool_)
        self.clock = 0

    def _grow_pool(self, wanted: int) -> None:
        size = self.pool.shape[0]
        if wanted <= size or size >= self.max_slots:
            return
        new = min(self.max_slots, max(wanted, 2 * size, 16))
        pool = np.empty((new, self.side, self.side), dtype=np.int32)
        pool[:size] = self.pool
        self.pool = pool
        self.slot_origin = np.concatenate([self.slot_origin, np.zeros((new - size, 2), np.int64)])
        self.slot_goal = np.concatenate([self.slot_goal, np.full((new - size, 2), -1, np.int64)])
        self.slot_agent = np.concatenate([self.slot_agent, np.full(new - size, -1, np.int64)])
        self.slot_used = np.concatenate([self.slot_used, np.zeros(new - size, np.int64)])

    def _assign_slots(self, chunk: np.ndarray) -> None:
        """Give every agent of chunk a slot, evicting slots of agents outside chunk (LRU)."""
        lacking = chunk[self.slot_of[chunk] < 0]
        if lacking.size == 0:
            return
        self._grow_pool(int(np.count_nonzero(self.slot_agent >= 0)) + lacking.size)
        owner = self.slot_agent
        in_chunk = np.zeros(self.slot_of.shape[0], dtype=bool)
        in_chunk[chunk] = True
        owned = owner >= 0
        evictable = ~owned
        evictable[owned] = ~in_chunk[owner[owned]]
        cand = np.flatnonzero(evictable)
        # free slots first, then least recently used
        key = np.where(owned[cand], self.slot_used[cand], -1)
        cand = cand[np.argsort(key, kind="stable")][:lacking.size]
        assert cand.size == lacking.size, "slot pool smaller than the chunk"
        prev = owner[cand]
        self.slot_of[prev[prev >= 0]] = -1
        owner[cand] = lacking
        self.slot_goal[cand] = -1  # nothing valid in it yet
        self.slot_of[lacking] = cand

    def fill(self, positions: np.ndarray, goals: np.ndarray, out: np.ndarray,
             bits: np.ndarray, order: np.ndarray | None = None,
             ordered: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """Write window tokens into out[:, :121] and greedy bits (uint8) into bits. `order`
        (a permutation of the agents, e.g. sorted by row) is the processing order; if
        `ordered` is given, (positions[order], goals[order]) are written into its two arrays."""
        n = positions.shape[0]
        if n == 0:
            return
        if order is None:
            order = np.arange(n)
        if ordered is None:
            ordered = (np.empty((n, 2), np.int64), np.empty((n, 2), np.int64))
        self.clock += 1
        pool = self.pool if self.pool.shape[0] else np.empty((1, self.side, self.side), np.int32)
        classify = _classify_parallel if n >= PARALLEL_MIN_AGENTS else _classify_serial
        classify(self.prefix, self.labels, positions, goals, order, self.slot_of,
                 self.slot_origin, self.slot_goal, pool, self.mode, self.valid, out, bits,
                 ordered[0], ordered[1])
        todo = order[(self.mode[order] == MODE_PATCH) & ~self.valid[order]]
        if self.fields is not None:
            self._fill_from_fields(todo, positions, goals, out, bits)
            return
        done = order[self.valid[order]]
        self.slot_used[self.slot_of[done]] = self.clock  # windows already written from them
        # patch agents without a usable patch: compute (in chunks when the pool is small)
        for begin in range(0, todo.size, self.max_slots):
            chunk = todo[begin:begin + self.max_slots]
            self._assign_slots(chunk)
            compute = _compute_patches_parallel if chunk.size > 1 else _compute_patches_serial
            compute(self.free, self.labels, positions, goals, chunk, self.slot_of,
                    self.slot_origin, self.slot_goal, self.pool, self.first_margin, out, bits)
            self.patches_computed += int(chunk.size)
            self.slot_used[self.slot_of[chunk]] = self.clock

    def _fill_from_fields(self, todo, positions, goals, out, bits) -> None:
        """Windows of the patch-mode agents `todo` from the cached field of each goal cell
        (a new field's BFS stops where it covers the first agent needing it; an agent it
        does not cover gets the field completed)."""
        from mapf_gpt_core.goalfields import fill_windows

        if todo.size == 0:
            return
        cache = self.fields
        h, w = self.grid.shape
        cells = goals[todo, 0] * w + goals[todo, 1]
        unique, first = np.unique(cells, return_index=True)
        near = positions[todo[first], 0] * w + positions[todo[first], 1]
        short = np.empty(todo.size, dtype=np.bool_)
        for begin in range(0, unique.size, cache.capacity):
            part = unique[begin:begin + cache.capacity]
            cache.ensure(part, near[begin:begin + cache.capacity])
            agents = todo if part.size == unique.size else todo[np.isin(cells, part)]
            mask = short[:agents.size]
            if fill_windows(out, bits, agents, positions, goals, cache.fields,
                            cache.slot_of_cell, cache.radius, self.labels, mask):
                again = agents[mask]
                cache.complete(np.unique(goals[again, 0] * w + goals[again, 1]))
                fill_windows(out, bits, again, positions, goals, cache.fields,
                             cache.slot_of_cell, cache.radius, self.labels, short[:again.size])
