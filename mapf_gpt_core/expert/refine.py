"""Anytime refinement of a feasible plan by large neighbourhood search (MAPF-LNS, Li et al. 2021;
LaCAM3 pairs LaCAM* with the same kind of refiner). Compiled with Numba.

Each iteration picks a few agents (a neighbourhood), takes their paths out, and replans them
one by one, in random order, with space-time A* against everybody else's fixed paths (no vertex
conflicts, no swaps, no entering a cell where an agent already rests on its goal, and an agent
only finishes at its goal once nobody passes there later). The new paths are kept when the
literature sum of costs does not get worse, else the old ones are restored: the plan stays
valid after every iteration and its cost never increases.

Neighbourhoods (chosen by adaptive weights, as in ALNS): random agents; agents whose paths
cross the ideal shortest path of a delayed agent (agent-based); agents passing through a
small region around a random intersection (map-based).
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .lacam import _now
from .pibt import rand_below, rand_float


@njit(cache=True)
def space_time_astar(start, goal, dist_a, nbr, res, park, tmax, fmax, stamp, stamp_id, parent, out,
                     pool_cell, pool_t, pool_next):
    """Shortest (earliest final arrival) path for one agent against reservations.
    res[t, cell] = agent there at t (-1 free); park[cell] = time from which an agent rests there
    (-1 none). Only arrivals by time fmax count (LNS passes what the neighbourhood can still
    afford, which prunes hopeless searches early). Writes cells for t = 0..L into out and
    returns L, or -1 when there is none.

    OPEN is a bucket queue: f = t + h takes small integer values and never decreases along
    the search (h is consistent), so it is one LIFO list per f value (LIFO prefers the newest,
    deepest states among equal f). Measured 3-5x faster than a binary heap with the same
    answers. pool_* hold the generated states, at most (tmax+1) * cells of them."""
    # the agent may only finish at its goal after the last time someone else is there
    last_other = -1
    for t in range(tmax, -1, -1):
        if res[t, goal] != -1:
            last_other = t
            break
    if park[goal] != -1:
        return -1  # someone rests on our goal forever
    f0 = dist_a[start]
    if f0 > fmax:
        return -1
    nb = fmax - f0 + 1
    heads = np.full(nb, -1, dtype=np.int32)
    stamp[0, start] = stamp_id
    parent[0, start] = -1
    pool_cell[0] = start
    pool_t[0] = 0
    pool_next[0] = -1
    heads[0] = 0
    used = 1
    cur = 0
    while True:
        while cur < nb and heads[cur] == -1:
            cur += 1
        if cur >= nb:
            return -1
        e = heads[cur]
        heads[cur] = pool_next[e]
        v = pool_cell[e]
        t = pool_t[e]
        if v == goal and t > last_other:
            length = t
            c = v
            for s in range(t, -1, -1):
                out[s] = c
                c = parent[s, c]
            return length
        if t == tmax:
            continue
        t1 = t + 1
        for a in range(5):
            u = v if a == 4 else nbr[v, a]
            if u < 0:
                continue
            if stamp[t1, u] == stamp_id:
                continue
            if res[t1, u] != -1:
                continue
            if park[u] != -1 and t1 >= park[u]:
                continue
            j = res[t, u]
            if j != -1 and u != v and res[t1, v] == j:
                continue  # swap
            stamp[t1, u] = stamp_id
            parent[t1, u] = v
            f = t1 + dist_a[u]
            if f > fmax:
                continue
            b = f - f0
            pool_cell[used] = u
            pool_t[used] = t1
            pool_next[used] = heads[b]
            heads[b] = used
            used += 1


@njit(cache=True)
def _reserve(i, P, L, goals, res, park, tmax):
    for t in range(L[i] + 1):
        res[t, P[i, t]] = i
    park[goals[i]] = L[i]


@njit(cache=True)
def _release(i, P, L, goals, res, park):
    for t in range(L[i] + 1):
        res[t, P[i, t]] = -1
    park[goals[i]] = -1


@njit(cache=True)
def _add_from_cells(cells, ncells, res, tmax, k, cnt, chosen, mark, rng, buf):
    """Add up to k - cnt agents (random among those that visit any of `cells`)."""
    nb = 0
    for x in range(ncells):
        c = cells[x]
        for t in range(tmax + 1):
            j = res[t, c]
            if j != -1 and not mark[j]:
                mark[j] = True  # temporarily, to deduplicate
                buf[nb] = j
                nb += 1
    for x in range(nb):
        mark[buf[x]] = False
    # random subset of the candidates
    for x in range(nb - 1, 0, -1):
        y = rand_below(rng, x + 1)
        tmp = buf[x]
        buf[x] = buf[y]
        buf[y] = tmp
    for x in range(nb):
        if cnt >= k:
            break
        chosen[cnt] = buf[x]
        mark[buf[x]] = True
        cnt += 1
    return cnt


@njit(cache=True)
def lns_refine(plan, goals, nbr, dist, time_limit, rng, nbhd_size, slack, max_iters=0):
    """Improve a valid joint plan (T+1, N) of cells. Returns (plan, iterations, accepted).
    Stops at `time_limit` seconds or, with `max_iters` > 0, after that many iterations; then
    the adaptive weights also price an iteration by its work (a nominal 0.05 ms per replanned
    agent) instead of the clock, so the refinement never depends on the machine."""
    t0 = _now()
    t_len, n = plan.shape
    ncell = nbr.shape[0]
    L = np.zeros(n, dtype=np.int64)
    for i in range(n):
        for t in range(t_len - 1, -1, -1):
            if plan[t, i] != goals[i]:
                L[i] = t + 1
                break
    tmax = t_len - 1 + slack
    P = np.empty((n, tmax + 1), dtype=np.int32)
    for i in range(n):
        for t in range(tmax + 1):
            P[i, t] = plan[t, i] if t < t_len else goals[i]
    res = np.full((tmax + 1, ncell), -1, dtype=np.int32)
    park = np.full(ncell, -1, dtype=np.int64)
    for i in range(n):
        _reserve(i, P, L, goals, res, park, tmax)
    stamp = np.zeros((tmax + 1, ncell), dtype=np.int32)
    parent = np.empty((tmax + 1, ncell), dtype=np.int32)
    pool_cell = np.empty((tmax + 1) * ncell, dtype=np.int32)
    pool_t = np.empty((tmax + 1) * ncell, dtype=np.int32)
    pool_next = np.empty((tmax + 1) * ncell, dtype=np.int32)
    stamp_id = 0
    k = min(nbhd_size, n)  # largest neighbourhood; each iteration draws a size by weight
    n_sizes = 0
    sizes = np.empty(8, dtype=np.int64)
    sz = 2
    while sz < k:
        sizes[n_sizes] = sz
        n_sizes += 1
        sz *= 2
    sizes[n_sizes] = k
    n_sizes += 1
    size_w = np.ones(n_sizes, dtype=np.float64)
    chosen = np.empty(n, dtype=np.int64)
    mark = np.zeros(n, dtype=np.bool_)
    buf = np.empty(n, dtype=np.int64)
    old_P = np.empty((max(k, 1), tmax + 1), dtype=np.int32)
    old_L = np.empty(max(k, 1), dtype=np.int64)
    path = np.empty(tmax + 1, dtype=np.int32)
    region = np.empty(ncell, dtype=np.int32)
    seen = np.zeros(ncell, dtype=np.int32)
    weights = np.ones(3, dtype=np.float64)
    soc = 0
    for i in range(n):
        soc += L[i]
    iters = 0
    accepted = 0
    # intersections for map-based neighbourhoods
    n_inter = 0
    inter = np.empty(ncell, dtype=np.int32)
    for c in range(ncell):
        deg = 0
        for a in range(4):
            if nbr[c, a] >= 0:
                deg += 1
        if deg >= 3:
            inter[n_inter] = c
            n_inter += 1
    if soc == 0:
        return plan, 0, 0
    kmax = k
    while True:
        # one iteration can take milliseconds on big maps: check the clock every time
        t_iter = _now()
        if t_iter - t0 > time_limit or (max_iters > 0 and iters >= max_iters):
            break
        iters += 1
        # choose a strategy by weight
        wsum = weights[0] + weights[1] + weights[2]
        r = rand_float(rng) * wsum
        strategy = 0 if r < weights[0] else (1 if r < weights[0] + weights[1] else 2)
        if strategy == 2 and n_inter == 0:
            strategy = 0
        r = rand_float(rng) * size_w[:n_sizes].sum()
        si = 0
        while si < n_sizes - 1 and r >= size_w[si]:
            r -= size_w[si]
            si += 1
        k = sizes[si]
        cnt = 0
        if strategy == 1:
            # a delayed agent (weighted by delay), then agents on its ideal path
            total_delay = 0
            for i in range(n):
                total_delay += L[i] - dist[i, P[i, 0]]
            if total_delay == 0:
                break  # every agent is on a shortest path: optimal
            x = rand_below(rng, total_delay)
            a = 0
            for i in range(n):
                x -= L[i] - dist[i, P[i, 0]]
                if x < 0:
                    a = i
                    break
            chosen[0] = a
            mark[a] = True
            cnt = 1
            # ideal path: steepest descent of the distance field, random among ties
            c = P[a, 0]
            m = 0
            region[m] = c
            m += 1
            while dist[a, c] > 0:
                best = -1
                nties = 0
                for d in range(4):
                    u = nbr[c, d]
                    if u >= 0 and dist[a, u] == dist[a, c] - 1:
                        nties += 1
                        if rand_below(rng, nties) == 0:
                            best = u
                c = best
                region[m] = c
                m += 1
            cnt = _add_from_cells(region, m, res, tmax, k, cnt, chosen, mark, rng, buf)
        elif strategy == 2:
            # agents through a small region around a random intersection (BFS ball)
            stamp_id += 1
            c0 = inter[rand_below(rng, n_inter)]
            m = 0
            region[m] = c0
            seen[c0] = stamp_id
            m += 1
            head = 0
            while head < m and m < 2 * k:
                c = region[head]
                head += 1
                for d in range(4):
                    u = nbr[c, d]
                    if u >= 0 and seen[u] != stamp_id and m < 2 * k:
                        seen[u] = stamp_id
                        region[m] = u
                        m += 1
            cnt = _add_from_cells(region, m, res, tmax, k, cnt, chosen, mark, rng, buf)
        if cnt < k:
            # top up with random agents
            while cnt < k:
                a = rand_below(rng, n)
                if not mark[a]:
                    mark[a] = True
                    chosen[cnt] = a
                    cnt += 1
        # take the neighbourhood out
        old_sum = 0
        for x in range(cnt):
            i = chosen[x]
            old_P[x] = P[i]
            old_L[x] = L[i]
            old_sum += L[i]
            _release(i, P, L, goals, res, park)
        # random replanning order
        for x in range(cnt - 1, 0, -1):
            y = rand_below(rng, x + 1)
            tmp = chosen[x]
            chosen[x] = chosen[y]
            chosen[y] = tmp
            tmp2 = old_L[x]
            old_L[x] = old_L[y]
            old_L[y] = tmp2
            for t in range(tmax + 1):
                tp = old_P[x, t]
                old_P[x, t] = old_P[y, t]
                old_P[y, t] = tp
        new_sum = 0
        planned = 0
        ok = True
        rest_lb = 0
        for x in range(cnt):
            rest_lb += dist[chosen[x], P[chosen[x], 0]]
        for x in range(cnt):
            i = chosen[x]
            rest_lb -= dist[i, P[i, 0]]
            stamp_id += 1
            # what this agent may cost so that the neighbourhood does not get worse
            fmax = min(tmax, old_sum - new_sum - rest_lb)
            length = space_time_astar(P[i, 0], goals[i], dist[i], nbr, res, park, tmax, fmax,
                                      stamp, stamp_id, parent, path, pool_cell, pool_t, pool_next)
            if length < 0:
                ok = False
                break
            new_sum += length
            for t in range(length + 1):
                P[i, t] = path[t]
            for t in range(length + 1, tmax + 1):
                P[i, t] = goals[i]
            L[i] = length
            _reserve(i, P, L, goals, res, park, tmax)
            planned += 1
        cost_ms = 0.05 * cnt if max_iters > 0 else 1000.0 * (_now() - t_iter)
        if ok and new_sum <= old_sum:
            gain = old_sum - new_sum
            soc -= gain
            accepted += 1
            # reward gain per millisecond, so that sizes that are slow to replan lose weight
            rate = (gain + 0.01) / max(cost_ms, 0.01)
            weights[strategy] = 0.9 * weights[strategy] + 0.1 * rate
            size_w[si] = 0.9 * size_w[si] + 0.1 * rate
        else:
            for x in range(planned):
                _release(chosen[x], P, L, goals, res, park)
            for x in range(cnt):
                i = chosen[x]
                P[i] = old_P[x]
                L[i] = old_L[x]
                _reserve(i, P, L, goals, res, park, tmax)
            rate = 0.01 / max(cost_ms, 0.01)
            weights[strategy] = 0.9 * weights[strategy] + 0.1 * rate
            size_w[si] = 0.9 * size_w[si] + 0.1 * rate
        for x in range(cnt):
            mark[chosen[x]] = False
        if stamp_id > 2000000000:
            stamp[:, :] = 0
            seen[:] = 0
            stamp_id = 0
    t_new = 0
    for i in range(n):
        if L[i] > t_new:
            t_new = L[i]
    out = np.empty((t_new + 1, n), dtype=np.int32)
    for i in range(n):
        for t in range(t_new + 1):
            out[t, i] = P[i, t]
    return out, iters, accepted

