"""Seeded instance sampling: POGEMA's own placement, anywhere on the masks, or each goal
within a BFS distance of its start (vectorized or compiled), and the pair distances."""
from __future__ import annotations

import numpy as np
from numba import njit

from mapf_gpt_core.errors import InstanceError
from mapf_gpt_core.instances.instance import Instance
from mapf_gpt_core.maps.components import connected_components
from mapf_gpt_core.maps.data import MapData
from mapf_gpt_core.maps.spec import load_map

_MAX_ROUNDS = 64


def generate_instance(map_or_grid, num_agents: int, seed: int = 0, max_distance: int | None = None,
                      name: str = "") -> Instance:
    """Sample an Instance of `num_agents` agents.

    Agents with fixed POGEMA letters come first (sorted by letter); the others get distinct
    random starts from `start_mask` and distinct random goals from `goal_mask` (never a fixed
    agent's cells, never their own start), each goal reachable from its start and, when
    `max_distance` is given, at BFS distance <= max_distance. `map_or_grid` is a MapData, a grid
    or a map spec for `load_map`.

    On a map without masks or letters and without `max_distance`, this is exactly POGEMA's
    placement (`pogema_positions`): `generate_instance(load_map("random:HxW:d", seed), n, seed)`
    gives the starts and goals of pogema 1.4's GridConfig(height=H, width=W, density=d,
    num_agents=n, seed=seed)."""
    md = map_or_grid if isinstance(map_or_grid, MapData) else load_map(map_or_grid, seed)
    n = int(num_agents)
    if n != num_agents or n < 1:
        raise InstanceError(f"num_agents must be a positive integer, got {num_agents!r}")
    if max_distance is not None and int(max_distance) < 1:
        raise InstanceError(f"max_distance must be >= 1, got {max_distance}")
    rng = np.random.default_rng(seed)
    grid = md.grid
    h, w = grid.shape
    letters = sorted(md.fixed_starts)[:n]
    fixed_s = np.array([md.fixed_starts[k] for k in letters], np.int64).reshape(-1, 2)
    fixed_g = np.array([md.fixed_goals[k] for k in letters], np.int64).reshape(-1, 2)
    start_ok = md.start_mask.ravel().copy()
    goal_ok = md.goal_mask.ravel().copy()
    for cells in list(md.fixed_starts.values()) + list(md.fixed_goals.values()):
        start_ok[cells[0] * w + cells[1]] = False
        goal_ok[cells[0] * w + cells[1]] = False
    k = n - len(letters)
    free = ~grid.ravel()
    pogema_like = not letters and np.array_equal(start_ok, free) and np.array_equal(goal_ok, free)
    if k > 0:
        if max_distance is None and pogema_like:
            s, g = pogema_positions(grid, k, seed)
        elif max_distance is None:
            s, g = _sample_anywhere(grid, start_ok, goal_ok, k, rng)
        else:
            s, g = _sample_near(grid, start_ok, goal_ok, k, int(max_distance), rng)
        starts = np.concatenate([fixed_s, np.stack(np.divmod(s, w), 1)])
        goals = np.concatenate([fixed_g, np.stack(np.divmod(g, w), 1)])
    else:
        starts, goals = fixed_s, fixed_g
    return Instance(grid, starts, goals, name=name or md.name)


@njit(cache=True)
def _pair_in_order(order, comp, n_comp, n):
    """Walk the cells in `order`: a cell becomes the goal of the agent waiting in its
    component, else (while agents are missing and its component has a cell left further on)
    a new agent's start. At most one agent waits per component, so no queue is needed."""
    remaining = np.zeros(n_comp, np.int64)
    for k in range(order.size):
        remaining[comp[k]] += 1
    waiting = np.full(n_comp, -1, np.int64)
    starts = np.empty(n, np.int64)
    goals = np.empty(n, np.int64)
    placed = 0
    done = 0
    for k in range(order.size):
        c = comp[k]
        remaining[c] -= 1
        if waiting[c] >= 0:
            goals[waiting[c]] = order[k]
            waiting[c] = -1
            done += 1
            if done == n:
                break
        elif placed < n and remaining[c] > 0:
            starts[placed] = order[k]
            waiting[c] = placed
            placed += 1
    return starts, goals, done


def pogema_positions(grid, num_agents: int, seed: int):
    """POGEMA's own start / goal placement, reproduced: the free cells in row-major order are
    shuffled by numpy's default_rng(seed), then paired in that order inside each connected
    component (`_pair_in_order`). Returns flat cell indices (starts, goals). Checked against
    every random case of the POGEMA fixtures."""
    grid = np.asarray(grid, bool)
    free_cells = np.flatnonzero(~grid.ravel())
    order = free_cells.copy()
    np.random.default_rng(seed).shuffle(order)
    labels, count = connected_components(grid)
    starts, goals, done = _pair_in_order(order, labels.ravel()[order].astype(np.int64), max(count, 1),
                                         int(num_agents))
    if done < num_agents:
        raise _too_few(int(num_agents), int(done), "not enough free cells in shared components")
    return starts, goals


def _too_few(k: int, placed: int, why: str) -> InstanceError:
    return InstanceError(f"cannot place {k} agents: only {placed} fit ({why})")


def _sample_anywhere(grid, start_ok, goal_ok, k, rng):
    """Distinct starts and goals, goal in the start's component, goal != start."""
    labels, count = connected_components(grid)
    flat_labels = labels.ravel()
    starts = np.empty(0, np.int64)
    goals = np.empty(0, np.int64)
    start_ok = start_ok.copy()
    goal_ok = goal_ok.copy()
    for _ in range(_MAX_ROUNDS):
        need = k - len(starts)
        if need == 0:
            break
        # Only components that still have a free goal cell can take a start.
        goal_cells = np.flatnonzero(goal_ok)
        capacity = np.bincount(flat_labels[goal_cells], minlength=count)
        usable = start_ok & (flat_labels >= 0)
        usable[usable] = capacity[flat_labels[usable]] > 0
        cand = np.flatnonzero(usable)
        if cand.size == 0:
            break
        s = rng.choice(cand, size=min(need, cand.size), replace=False)
        # Rank goal candidates randomly inside each component; the j-th agent of a component
        # gets its component's j-th goal.
        order = np.lexsort((rng.random(goal_cells.size), flat_labels[goal_cells]))
        goal_sorted = goal_cells[order]
        first_goal = np.concatenate([[0], np.cumsum(capacity)[:-1]])
        ls = flat_labels[s]
        agent_order = np.lexsort((rng.random(s.size), ls))
        ls_sorted = ls[agent_order]
        first_agent = np.searchsorted(ls_sorted, ls_sorted, side="left")
        rank = np.empty(s.size, np.int64)
        rank[agent_order] = np.arange(s.size) - first_agent
        ok = rank < capacity[ls]
        g = np.full(s.size, -1, np.int64)
        g[ok] = goal_sorted[first_goal[ls[ok]] + rank[ok]]
        ok &= g != s
        s, g = s[ok], g[ok]
        starts = np.concatenate([starts, s])
        goals = np.concatenate([goals, g])
        start_ok[s] = False
        goal_ok[g] = False
    if len(starts) < k:
        raise _too_few(k, len(starts), "not enough free start / goal cells in shared components")
    return starts, goals


@njit(cache=True)
def _within_distance(free, starts, goals, limit, stamp, dist, queue, out):
    """out[i] = shortest-path distance start->goal if <= limit, else -1, by A* with the
    Manhattan heuristic. The heuristic is consistent and every f value has the parity of the
    start's, so two LIFO buckets (f and f + 2) replace a priority queue. `queue` holds 2*H*W
    cells; the stamp array (stamp[0] is the search counter) avoids clearing between pairs."""
    h, w = free.shape
    half = h * w
    for i in range(starts.shape[0]):
        s, g = starts[i], goals[i]
        out[i] = -1
        mark = stamp[0] + 1
        stamp[0] = mark
        gr, gc = g // w, g % w
        f_now = abs(gr - s // w) + abs(gc - s % w)
        if f_now > limit:
            continue
        stamp[s + 1] = mark
        dist[s] = 0
        cur, nxt_base = 0, half          # bucket f_now at queue[cur:], bucket f_now + 2 at queue[nxt_base:]
        n_cur, n_next = 1, 0
        queue[cur] = s
        while True:
            if n_cur == 0:
                if n_next == 0:
                    break
                cur, nxt_base = nxt_base, cur
                n_cur, n_next = n_next, 0
                f_now += 2
                if f_now > limit:
                    break
            n_cur -= 1
            cell = queue[cur + n_cur]
            r, c = cell // w, cell % w
            gcell = dist[cell]
            if gcell + abs(gr - r) + abs(gc - c) != f_now:
                continue                 # stale: improved since it was pushed
            if cell == g:
                out[i] = gcell
                break
            ng = gcell + 1
            for k in range(4):
                if k == 0:
                    if r == 0:
                        continue
                    nb = cell - w
                elif k == 1:
                    if r + 1 >= h:
                        continue
                    nb = cell + w
                elif k == 2:
                    if c == 0:
                        continue
                    nb = cell - 1
                else:
                    if c + 1 >= w:
                        continue
                    nb = cell + 1
                if not free[nb // w, nb % w]:
                    continue
                if stamp[nb + 1] == mark and dist[nb] <= ng:
                    continue
                stamp[nb + 1] = mark
                dist[nb] = ng
                if ng + abs(gr - nb // w) + abs(gc - nb % w) == f_now:
                    queue[cur + n_cur] = nb
                    n_cur += 1
                else:
                    queue[nxt_base + n_next] = nb
                    n_next += 1


def _obstacle_prefix_sums(grid: np.ndarray) -> np.ndarray:
    csum = np.zeros((grid.shape[0] + 1, grid.shape[1] + 1), np.int32)
    csum[1:, 1:] = np.cumsum(np.cumsum(grid, 0, dtype=np.int32), 1, dtype=np.int32)
    return csum


def _rectangle_blocked(csum, r_a, c_a, r_b, c_b) -> np.ndarray:
    """Whether the rectangle spanned by cells a and b holds an obstacle (vectorized, O(1) each).
    If it does not, their BFS distance is the Manhattan distance (a staircase path exists)."""
    r0, r1 = np.minimum(r_a, r_b), np.maximum(r_a, r_b) + 1
    c0, c1 = np.minimum(c_a, c_b), np.maximum(c_a, c_b) + 1
    return (csum[r1, c1] - csum[r0, c1] - csum[r1, c0] + csum[r0, c0]) > 0


def pair_distances(grid: np.ndarray, starts: np.ndarray, goals: np.ndarray, limit: int | None = None) -> np.ndarray:
    """BFS distance from each start to its own goal ((N,) int64; -1 if unreachable or above
    `limit`). Pairs with an obstacle-free bounding rectangle get their Manhattan distance
    directly; the others an early-exit BFS each, so short pairs are cheap."""
    grid = np.ascontiguousarray(np.asarray(grid, bool))
    h, w = grid.shape
    s = np.asarray(starts, np.int64).reshape(-1, 2)
    g = np.asarray(goals, np.int64).reshape(-1, 2)
    cap = h * w if limit is None else int(limit)
    out = np.abs(s - g).sum(1)
    blocked = _rectangle_blocked(_obstacle_prefix_sums(grid), s[:, 0], s[:, 1], g[:, 0], g[:, 1])
    out[out > cap] = -1
    todo = np.flatnonzero(blocked & (out >= 0))
    if todo.size:
        d = np.empty(todo.size, np.int64)
        _within_distance(~grid, s[todo, 0] * w + s[todo, 1], g[todo, 0] * w + g[todo, 1], cap,
                         np.zeros(h * w + 1, np.int64), np.empty(h * w, np.int64), np.empty(2 * h * w, np.int64), d)
        out[todo] = d
    return out


def _sample_near(grid, start_ok, goal_ok, k, limit, rng):
    """Distinct starts; goals sampled uniformly in the (2*limit+1)^2 box around the start and
    kept when free, allowed, unused and within BFS distance `limit`. The exact BFS runs only
    for pairs whose bounding rectangle contains an obstacle (otherwise distance = Manhattan)."""
    h, w = grid.shape
    free = ~grid
    csum = _obstacle_prefix_sums(grid)
    scratch = (np.zeros(h * w + 1, np.int64), np.empty(h * w, np.int64), np.empty(2 * h * w, np.int64))
    goal_ok = goal_ok.copy()
    start_free = start_ok.copy()
    starts = np.empty(0, np.int64)
    goals = np.empty(0, np.int64)
    for _ in range(8):
        need = k - len(starts)
        if need == 0:
            break
        cand = np.flatnonzero(start_free)
        if cand.size == 0:
            break
        pending = rng.choice(cand, size=min(need, cand.size), replace=False)
        start_free[pending] = False
        pr, pc = np.divmod(pending, w)
        got = np.full(pending.size, -1, np.int64)
        todo = np.arange(pending.size)
        for _ in range(_MAX_ROUNDS):
            if todo.size == 0:
                break
            r = pr[todo] + rng.integers(-limit, limit + 1, todo.size)
            c = pc[todo] + rng.integers(-limit, limit + 1, todo.size)
            ok = (r >= 0) & (r < h) & (c >= 0) & (c < w)
            ok &= np.abs(r - pr[todo]) + np.abs(c - pc[todo]) <= limit
            cell = np.where(ok, r * w + c, 0)
            ok &= goal_ok[cell] & (cell != pending[todo])
            # Exact distance: rectangle obstacle-free -> Manhattan; else bounded BFS.
            blocked = _rectangle_blocked(csum, r.clip(0, h - 1), c.clip(0, w - 1), pr[todo], pc[todo])
            check = np.flatnonzero(ok & blocked)
            if check.size:
                d = np.empty(check.size, np.int64)
                _within_distance(free, pending[todo[check]], cell[check], limit, *scratch, d)
                ok[check] = d >= 0
            # Distinct goals: the first taker of a cell keeps it.
            idx = np.flatnonzero(ok)
            _, first = np.unique(cell[idx], return_index=True)
            winners = idx[first]
            got[todo[winners]] = cell[winners]
            goal_ok[cell[winners]] = False
            keep = np.ones(todo.size, bool)
            keep[winners] = False
            todo = todo[keep]
        placed = got >= 0
        starts = np.concatenate([starts, pending[placed]])
        goals = np.concatenate([goals, got[placed]])
    if len(starts) < k:
        raise _too_few(k, len(starts), f"no free goal within distance {limit} of enough starts")
    return starts, goals
