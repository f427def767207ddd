"""PIBT: Priority Inheritance with Backtracking (Okumura et al., 2019/2022), compiled.

One call of `pibt_config` turns a configuration (one cell per agent) into the next one:
agents are visited in priority order; each takes its best free neighbouring cell (by distance
to its goal, random tie-break); if that cell holds an agent that has not moved yet, that agent
inherits the priority and must move away first, and if it cannot, the first agent tries its
next candidate (backtracking). The result never has vertex conflicts or edge swaps; following
and rotations of 3+ agents happen naturally, which is exactly what POGEMA's `soft` rule lets
through, so a PIBT/LaCAM plan executes unchanged in the simulator.

The recursion of the published algorithm is written with an explicit stack (each agent is on
it at most once), so Numba compiles it without recursive typing. Cells are flat indices
`row * W + col` of the full grid; `nbr[cell]` lists up to 4 free neighbours (-1 = none).
The same kernel is the configuration generator of LaCAM (it honours pre-set constraints) and
of the collision shield (mapf_gpt_core.shield), which adds two things, both inert for the
expert (empty arrays):

- a ranking bias: candidate keys become `dist_weight * (PIBT's key) + bias[i, action]`, so
  a policy's probabilities can reorder the candidates (the expert passes no bias: its keys
  are exactly PIBT's);
- a distance view: `dist` is either the full (N, H*W) table (`view` of shape (0, 2)), or
  each agent's (side x side) window of distances relative to its own (`view[i]` = the
  window's top-left (row, col), `view[N]` = (W, side)). Cells outside a window read as
  UNREACHABLE, and the swap checks then assume no swap is needed.
"""
from __future__ import annotations

import time

import numpy as np
from numba import njit, objmode

UNREACHABLE = np.int32(np.iinfo(np.int32).max)  # as mapf_gpt_core.distances
# what the expert passes for "no distance window" and "no ranking bias"
_NO_VIEW = np.zeros((0, 2), dtype=np.int64)
_NO_BIAS = np.zeros((0, 5), dtype=np.float64)
_MULT = np.uint64(2685821657736338717)
_INV53 = 1.0 / 9007199254740992.0


@njit(cache=True, inline="always")
def rand_u64(rng):
    """xorshift64*: tiny, deterministic, independent of NumPy's global state."""
    x = rng[0]
    x ^= x >> np.uint64(12)
    x ^= x << np.uint64(25)
    x ^= x >> np.uint64(27)
    rng[0] = x
    return x * _MULT


@njit(cache=True, inline="always")
def rand_float(rng):
    return np.float64(rand_u64(rng) >> np.uint64(11)) * _INV53


@njit(cache=True, inline="always")
def rand_below(rng, n):
    return np.int64(rand_u64(rng) >> np.uint64(33)) % n


def make_rng(seed: int) -> np.ndarray:
    # splitmix-style scramble so that nearby seeds give unrelated streams; never zero
    x = (int(seed) * 0x9E3779B97F4A7C15 + 0x632BE59BD9B4E019) & 0xFFFFFFFFFFFFFFFF
    x ^= x >> 31
    return np.array([x or 1], dtype=np.uint64)


@njit(cache=True, inline="always")
def dist_at(dist, view, i, u):
    """Agent i's distance to its goal from cell u: a table entry, or a window entry."""
    if view.shape[0] == 0:
        return dist[i, u]
    width = view[view.shape[0] - 1, 0]
    side = view[view.shape[0] - 1, 1]
    r = u // width - view[i, 0]
    c = u % width - view[i, 1]
    if r < 0 or r >= side or c < 0 or c >= side:
        return UNREACHABLE
    return dist[i, r * side + c]


@njit(cache=True)
def _fill_candidates(i, q_from, nbr, dist, view, bias, dist_weight, occ_now, cand, ncand, rng):
    """Own cell plus free neighbours, sorted by distance to goal; among equals a cell nobody
    occupies now comes first, then a random tie-break. With a bias (N, 5) (the shield), each
    key is dist_weight * that key + bias[i, action]."""
    keys = np.empty(5, dtype=np.float64)
    v = q_from[i]
    cand[i, 0] = v
    keys[0] = dist_at(dist, view, i, v) + 0.5 + 0.49 * rand_float(rng)  # own cell: occupied by i
    if bias.shape[0] != 0:
        keys[0] = dist_weight * keys[0] + bias[i, 0]
    k = 1
    for d in range(4):
        u = nbr[v, d]
        if u >= 0:
            cand[i, k] = u
            keys[k] = (dist_at(dist, view, i, u) + (0.5 if occ_now[u] != -1 else 0.0)
                       + 0.49 * rand_float(rng))
            if bias.shape[0] != 0:
                keys[k] = dist_weight * keys[k] + bias[i, d + 1]
            k += 1
    # insertion sort, at most 5 entries
    for a in range(1, k):
        key = keys[a]
        c = cand[i, a]
        b = a - 1
        while b >= 0 and keys[b] > key:
            keys[b + 1] = keys[b]
            cand[i, b + 1] = cand[i, b]
            b -= 1
        keys[b + 1] = key
        cand[i, b + 1] = c
    ncand[i] = k


@njit(cache=True)
def _degree_ignoring(v, exclude, nbr, occ_now, goals):
    """Free neighbours of v other than `exclude` and other than dead ends where an agent rests
    on its goal (those need not move). Returns (count, the last such neighbour)."""
    cnt = 0
    other = -1
    for d in range(4):
        u = nbr[v, d]
        if u < 0 or u == exclude:
            continue
        k = occ_now[u]
        if k != -1 and goals[k] == u:
            deg_u = 0
            for e in range(4):
                if nbr[u, e] >= 0:
                    deg_u += 1
            if deg_u == 1:
                continue
        cnt += 1
        other = u
    return cnt, other


@njit(cache=True)
def _swap_required(pusher, puller, v_pusher, v_puller, nbr, dist, view, occ_now, goals):
    """Pusher and puller face each other in a corridor with no branch where one could step
    aside before the pusher gets past: then PIBT alone deadlocks and a swap is needed.
    A distance the view does not hold (outside a window) answers no."""
    steps = 0
    while steps < nbr.shape[0]:
        d_ahead = dist_at(dist, view, pusher, v_puller)
        d_here = dist_at(dist, view, pusher, v_pusher)
        if d_ahead == UNREACHABLE or d_here == UNREACHABLE:
            return False
        if not d_ahead < d_here:
            break
        steps += 1
        cnt, other = _degree_ignoring(v_puller, v_pusher, nbr, occ_now, goals)
        if cnt >= 2:
            return False  # a branch ahead: they can pass each other there
        if cnt == 0:
            break
        v_pusher = v_puller
        v_puller = other
    back = dist_at(dist, view, puller, v_pusher)
    stay = dist_at(dist, view, puller, v_puller)
    d_pusher_ahead = dist_at(dist, view, pusher, v_puller)
    d_pusher_here = dist_at(dist, view, pusher, v_pusher)
    if (back == UNREACHABLE or stay == UNREACHABLE or d_pusher_ahead == UNREACHABLE
            or d_pusher_here == UNREACHABLE):
        return False
    return (back < stay) and (v_pusher == goals[pusher] or d_pusher_ahead < d_pusher_here)


@njit(cache=True)
def _swap_possible(v_pusher_origin, v_puller_origin, nbr, occ_now, goals):
    """Walking backwards from the puller, is there a branch where the two can swap?"""
    v_pusher = v_pusher_origin
    v_puller = v_puller_origin
    steps = 0
    while v_puller != v_pusher_origin and steps < nbr.shape[0]:
        steps += 1
        cnt, other = _degree_ignoring(v_puller, v_pusher, nbr, occ_now, goals)
        if cnt >= 2:
            return True
        if cnt == 0:
            return False
        v_pusher = v_puller
        v_puller = other
    return False


@njit(cache=True)
def _swap_partner(i, q_from, q_to, nbr, dist, view, occ_now, goals, cand):
    """The 'swap' of LaCAM3's PIBT: the agent that i should pull behind it (or -1)."""
    best = cand[i, 0]
    j = occ_now[best]
    if (j != -1 and j != i and q_to[j] == -1
            and _swap_required(i, j, q_from[i], q_from[j], nbr, dist, view, occ_now, goals)
            and _swap_possible(q_from[j], q_from[i], nbr, occ_now, goals)):
        return j
    # clearing: a neighbour k behind i that i should make way for, seen one step ahead
    if best != q_from[i]:
        v = q_from[i]
        for d in range(4):
            u = nbr[v, d]
            if u < 0:
                continue
            k = occ_now[u]
            if (k != -1 and best != q_from[k]
                    and _swap_required(k, i, v, best, nbr, dist, view, occ_now, goals)
                    and _swap_possible(best, v, nbr, occ_now, goals)):
                return k
    return -1


@njit(cache=True)
def _prepare(i, q_from, q_to, nbr, dist, view, bias, dist_weight, goals, occ_now, cand, ncand,
             ci, swap_with, use_swap, rng):
    _fill_candidates(i, q_from, nbr, dist, view, bias, dist_weight, occ_now, cand, ncand, rng)
    ci[i] = 0
    swap_with[i] = -1
    if use_swap:
        j = _swap_partner(i, q_from, q_to, nbr, dist, view, occ_now, goals, cand)
        if j != -1:
            swap_with[i] = j
            k = ncand[i]
            for a in range(k // 2):
                tmp = cand[i, a]
                cand[i, a] = cand[i, k - 1 - a]
                cand[i, k - 1 - a] = tmp


@njit(cache=True)
def _pull(i, q_from, q_to, occ_next, ci, swap_with):
    """After i secured its first (reversed) choice, the swap partner follows into i's cell."""
    j = swap_with[i]
    if j != -1 and ci[i] == 1 and q_to[j] == -1 and occ_next[q_from[i]] == -1:
        occ_next[q_from[i]] = j
        q_to[j] = q_from[i]


@njit(cache=True)
def _pibt_agent(root, q_from, q_to, nbr, dist, view, bias, dist_weight, goals, occ_now, occ_next,
                cand, ncand, ci, stack, swap_with, use_swap, rng):
    """PIBT for agent `root` (which has no next cell yet). True when it secured a cell."""
    _prepare(root, q_from, q_to, nbr, dist, view, bias, dist_weight, goals, occ_now, cand, ncand,
             ci, swap_with, use_swap, rng)
    stack[0] = root
    sp = 1
    returning = False
    result = False
    while sp > 0:
        i = stack[sp - 1]
        if returning:
            returning = False
            if result:
                # the child moved out of the way: i keeps its reserved cell
                _pull(i, q_from, q_to, occ_next, ci, swap_with)
                sp -= 1
                returning = True
                continue
        outcome = 0  # 0: every candidate failed, 1: secured a cell, 2: pushed an agent
        while ci[i] < ncand[i]:
            u = cand[i, ci[i]]
            ci[i] += 1
            if occ_next[u] != -1:
                continue  # vertex conflict
            k = occ_now[u]
            if k != -1 and q_to[k] == q_from[i]:
                continue  # edge swap with an agent that already decided
            occ_next[u] = i
            q_to[i] = u
            if k == -1 or k == i or q_to[k] != -1:
                outcome = 1
                break
            # priority inheritance: k must leave u first
            _prepare(k, q_from, q_to, nbr, dist, view, bias, dist_weight, goals, occ_now, cand,
                     ncand, ci, swap_with, use_swap, rng)
            stack[sp] = k
            sp += 1
            outcome = 2
            break
        if outcome == 2:
            continue
        if outcome == 0:
            # stay; the agent that pushed us (if any) tries its next candidate
            occ_next[q_from[i]] = i
            q_to[i] = q_from[i]
            result = False
        else:
            _pull(i, q_from, q_to, occ_next, ci, swap_with)
            result = True
        sp -= 1
        returning = True
    return result


@njit(cache=True)
def apply_constraint(i, u, q_from, q_to, occ_now, occ_next):
    """Fix agent i's next cell to u (LaCAM's low-level constraint). False on a conflict."""
    if occ_next[u] != -1:
        return False
    k = occ_now[u]
    if k != -1 and k != i and q_to[k] == q_from[i]:
        return False
    occ_next[u] = i
    q_to[i] = u
    return True


@njit(cache=True)
def pibt_config(q_from, q_to, order, nbr, dist, goals, occ_now, occ_next, cand, ncand, ci, stack,
                swap_with, use_swap, rng):
    """Complete q_to (entries -1 are free, others are constraints already applied with
    `apply_constraint`) in priority `order`. Expects occ_now filled for q_from and occ_next
    for the constrained agents; both are cleared again before returning. False when some
    agent cannot get a cell (only possible with constraints)."""
    return ranked_config(q_from, q_to, order, nbr, dist, _NO_VIEW, _NO_BIAS, 1.0, goals, occ_now,
                         occ_next, cand, ncand, ci, stack, swap_with, use_swap, rng)


@njit(cache=True)
def ranked_config(q_from, q_to, order, nbr, dist, view, bias, dist_weight, goals, occ_now,
                  occ_next, cand, ncand, ci, stack, swap_with, use_swap, rng):
    """pibt_config with a ranking bias and a distance view (module docstring)."""
    n = q_from.shape[0]
    ok = True
    for idx in range(n):
        i = order[idx]
        if q_to[i] == -1:
            if not _pibt_agent(i, q_from, q_to, nbr, dist, view, bias, dist_weight, goals,
                               occ_now, occ_next, cand, ncand, ci, stack, swap_with, use_swap,
                               rng):
                ok = False
                break
    for i in range(n):
        if q_to[i] != -1:
            occ_next[q_to[i]] = -1
    return ok


@njit(cache=True)
def update_priorities(prev, q, goals, out):
    """PIBT's priority rule: +1 per step away from the goal, back to the fractional
    tie-breaker (from the initial distance) once on the goal."""
    for i in range(q.shape[0]):
        if q[i] != goals[i]:
            out[i] = prev[i] + 1.0
        else:
            out[i] = prev[i] - np.floor(prev[i])


@njit(cache=True)
def initial_priorities(q, dist, out):
    n = q.shape[0]
    m = 0
    for i in range(n):
        if dist[i, q[i]] > m:
            m = dist[i, q[i]]
    for i in range(n):
        out[i] = dist[i, q[i]] / (m + 1.0)


@njit(cache=True)
def pibt_rollout(start, goals, nbr, dist, max_steps, time_limit, rng, init_prio, use_swap):
    """Run PIBT step by step until every agent is on its goal (or the step / time limit).
    Returns (configs (T+1, N) int32, reached_all_goals)."""
    n = start.shape[0]
    ncell = nbr.shape[0]
    occ_now = np.full(ncell, -1, dtype=np.int32)
    occ_next = np.full(ncell, -1, dtype=np.int32)
    cand = np.empty((n, 5), dtype=np.int32)
    ncand = np.zeros(n, dtype=np.int32)
    ci = np.zeros(n, dtype=np.int32)
    stack = np.empty(n + 1, dtype=np.int32)
    swap_with = np.full(n, -1, dtype=np.int32)
    prio = init_prio.copy()
    prio2 = np.empty(n, dtype=np.float64)
    cap = 64
    out = np.empty((cap, n), dtype=np.int32)
    out[0] = start
    t = 0
    done = True
    for i in range(n):
        if start[i] != goals[i]:
            done = False
    t0 = 0.0
    with objmode(t0="float64"):
        t0 = time.perf_counter()
    while not done and t < max_steps:
        if (t & 15) == 15:
            now = 0.0
            with objmode(now="float64"):
                now = time.perf_counter()
            if now - t0 > time_limit:
                break
        if t + 1 >= cap:
            bigger = np.empty((cap * 2, n), dtype=np.int32)
            bigger[:cap] = out
            out = bigger
            cap *= 2
        q_from = out[t]
        q_to = out[t + 1]
        q_to[:] = -1
        order = np.argsort(-prio, kind="mergesort")
        for i in range(n):
            occ_now[q_from[i]] = i
        pibt_config(q_from, q_to, order, nbr, dist, goals, occ_now, occ_next, cand, ncand, ci,
                    stack, swap_with, use_swap, rng)
        for i in range(n):
            occ_now[q_from[i]] = -1
        update_priorities(prio, q_to, goals, prio2)
        prio[:] = prio2
        t += 1
        done = True
        for i in range(n):
            if q_to[i] != goals[i]:
                done = False
                break
    return out[: t + 1].copy(), done

