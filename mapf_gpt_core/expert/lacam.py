"""LaCAM and LaCAM* (Okumura, AAAI 2023 / IJCAI 2023), the whole search compiled with Numba.

High level: a depth-first search over configurations (one cell per agent). Each high-level
node keeps a lazily grown constraint tree (low level): a low-level node at depth d fixes the
next cells of the first d agents in the node's priority order. Popping a low-level node
expands its children (the next agent's 5 choices, shuffled) and asks PIBT for a successor
that honours the constraints. A successor already seen is not duplicated: LaCAM re-pushes the
known node (with a small chance the root instead, a random restart), which makes the search
complete: it ends either at the goal configuration or with every configuration exhausted,
which proves the instance unsolvable.

LaCAM* keeps going after the first goal: it prunes nodes with f = g + h >= best cost,
records the neighbour graph between configurations and, whenever a known configuration is
reached again, propagates cheaper g-values through that graph (Dijkstra-style rewiring,
label-correcting with a FIFO queue), so the goal's parent chain improves over time. Edge
cost is LaCAM's sum-of-loss: the number of agents not resting on their goal across the
transition. h is the sum of distances, admissible for it, so an empty OPEN after a goal
means the loss is optimal. The best plan by the literature sum of costs (last arrival) seen
so far is kept and returned, so the anytime answer never gets worse than the first one.

Storage is flat preallocated arrays (virtual memory is only touched as the search grows);
configurations are deduplicated by an open-addressing hash table.
"""
from __future__ import annotations

import time

import numpy as np
from numba import njit, objmode

from .pibt import (apply_constraint, initial_priorities, pibt_config, rand_below, rand_float,
                   update_priorities)

# indices into the stats array returned by lacam_search
ST_FOUND, ST_EXHAUSTED, ST_ITERS, ST_NODES, ST_LLNODES, ST_T_FIRST, ST_OUT_OF_MEMORY, \
    ST_IMPROVEMENTS, ST_FIRST_SOC = range(9)
NUM_STATS = 9


@njit(cache=True)
def _now():
    t = 0.0
    with objmode(t="float64"):
        t = time.perf_counter()
    return t


@njit(cache=True)
def _hash(q):
    h = np.uint64(14695981039346656037)
    for i in range(q.shape[0]):
        h = (h ^ np.uint64(q[i])) * np.uint64(1099511628211)
    h ^= h >> np.uint64(33)
    h *= np.uint64(0xFF51AFD7ED558CCD)
    h ^= h >> np.uint64(33)
    h *= np.uint64(0xC4CEB9FE1A85EC53)
    h ^= h >> np.uint64(33)
    return h


@njit(cache=True)
def _same(a, b):
    for i in range(a.shape[0]):
        if a[i] != b[i]:
            return False
    return True


@njit(cache=True)
def edge_loss(a, b, goals):
    c = 0
    for i in range(a.shape[0]):
        if a[i] != goals[i] or b[i] != goals[i]:
            c += 1
    return c


@njit(cache=True)
def heuristic(q, dist):
    s = 0
    for i in range(q.shape[0]):
        s += dist[i, q[i]]
    return s


@njit(cache=True)
def path_soc(path, goals):
    """Literature sum of costs: each agent costs the last time it arrives at its goal."""
    t_len, n = path.shape
    total = 0
    for i in range(n):
        last = 0
        for t in range(t_len - 1, -1, -1):
            if path[t, i] != goals[i]:
                last = t + 1
                break
        total += last
    return total


@njit(cache=True)
def _grow1(a, cap):
    out = np.empty(cap, dtype=a.dtype)
    out[: a.shape[0]] = a
    return out


@njit(cache=True)
def _grow2(a, cap):
    out = np.empty((cap, a.shape[1]), dtype=a.dtype)
    out[: a.shape[0]] = a
    return out


@njit(cache=True)
def _backtrack(node, parent, cfg):
    length = 0
    m = node
    while m != -1:
        length += 1
        m = parent[m]
    n = cfg.shape[1]
    out = np.empty((length, n), dtype=np.int32)
    m = node
    k = length - 1
    while m != -1:
        out[k] = cfg[m]
        k -= 1
        m = parent[m]
    return out


@njit(cache=True)
def lacam_search(nbr, dist, start, goals, rng, time_limit, anytime, max_nodes, max_ll,
                 restart_rate, after_first, use_swap, max_iters=0):
    """Returns (plan (T+1, N) int32, stats float64[NUM_STATS]).

    plan is the best solution found, or when none was found the path to the configuration
    closest to the goal (smallest h). With `anytime`, the search goes on after the first
    solution until `after_first` seconds pass without an improvement (or `time_limit`).
    `max_iters` > 0 also stops the anytime search that many high-level iterations after the
    first solution: a budget that does not depend on the machine (the first solution itself
    is reached the same way with or without it).
    stats: see the ST_* indices."""
    t0 = _now()
    n = start.shape[0]
    ncell = nbr.shape[0]
    stats = np.zeros(NUM_STATS, dtype=np.float64)
    stats[ST_T_FIRST] = -1.0

    # arrays start small and double on demand up to max_nodes / max_ll entries
    node_cap = min(max_nodes, 4096)
    ll_cap = min(max_ll, 32768)
    # high-level nodes
    cfg = np.empty((node_cap, n), dtype=np.int32)
    prio = np.empty((node_cap, n), dtype=np.float64)
    order = np.empty((node_cap, n), dtype=np.int32)
    parent = np.empty(node_cap, dtype=np.int32)
    g = np.empty(node_cap, dtype=np.int64)
    hval = np.empty(node_cap, dtype=np.int64)
    nhash = np.empty(node_cap, dtype=np.uint64)
    ll_head = np.empty(node_cap, dtype=np.int32)
    ll_tail = np.empty(node_cap, dtype=np.int32)
    e_head = np.empty(node_cap, dtype=np.int32)
    in_queue = np.zeros(node_cap, dtype=np.bool_)
    # low-level nodes (constraint trees); the agent of depth d is order[node, d - 1]
    ll_parent = np.empty(ll_cap, dtype=np.int32)
    ll_cell = np.empty(ll_cap, dtype=np.int32)
    ll_depth = np.empty(ll_cap, dtype=np.int32)
    ll_next = np.empty(ll_cap, dtype=np.int32)
    # neighbour graph for LaCAM* rewiring
    e_to = np.empty(ll_cap, dtype=np.int32)
    e_next = np.empty(ll_cap, dtype=np.int32)
    e_cost = np.empty(ll_cap, dtype=np.int32)
    tsize = 1
    while tsize < 2 * node_cap:
        tsize *= 2
    mask = np.uint64(tsize - 1)
    table = np.full(tsize, -1, dtype=np.int32)
    open_cap = 1024
    open_ = np.empty(open_cap, dtype=np.int32)
    fifo = np.empty(node_cap + 1, dtype=np.int32)

    # PIBT workspace
    occ_now = np.full(ncell, -1, dtype=np.int32)
    occ_next = np.full(ncell, -1, dtype=np.int32)
    cand = np.empty((n, 5), dtype=np.int32)
    ncand = np.zeros(n, dtype=np.int32)
    ci = np.zeros(n, dtype=np.int32)
    stack = np.empty(n + 1, dtype=np.int32)
    swap_with = np.full(n, -1, dtype=np.int32)
    q_new = np.empty(n, dtype=np.int32)
    cons = np.full(n, -1, dtype=np.int32)
    cells = np.empty(5, dtype=np.int32)

    # root
    cfg[0] = start
    initial_priorities(start, dist, prio[0])
    order[0] = np.argsort(-prio[0], kind="mergesort").astype(np.int32)
    parent[0] = -1
    g[0] = 0
    hval[0] = heuristic(start, dist)
    nhash[0] = _hash(start)
    ll_parent[0] = -1
    ll_cell[0] = -1
    ll_depth[0] = 0
    ll_next[0] = -1
    ll_head[0] = 0
    ll_tail[0] = 0
    e_head[0] = -1
    table[nhash[0] & mask] = 0
    n_nodes = 1
    n_ll = 1
    n_edges = 0
    open_[0] = 0
    top = 1
    goal_node = -1
    best_h_node = 0
    best_plan = np.empty((0, n), dtype=np.int32)
    best_soc = -1
    last_gain = 0.0
    iters = 0
    out_of_memory = False
    timed_out = False

    first_iter = 0
    while top > 0:
        if max_iters > 0 and goal_node != -1 and iters - first_iter >= max_iters:
            break  # the improvement budget is spent
        iters += 1
        if (iters & 31) == 0:
            elapsed = _now() - t0
            if elapsed > time_limit:
                timed_out = True
                break
            if goal_node != -1 and elapsed - last_gain > after_first:
                break  # LaCAM* stalled: hand the rest of the time to the refiner
        node = open_[top - 1]

        if goal_node == -1 and hval[node] == 0 and _same(cfg[node], goals):
            goal_node = node
            stats[ST_T_FIRST] = _now() - t0
            last_gain = stats[ST_T_FIRST]
            first_iter = iters
            best_plan = _backtrack(node, parent, cfg)
            best_soc = path_soc(best_plan, goals)
            stats[ST_FIRST_SOC] = best_soc
            if not anytime:
                break
        if goal_node != -1 and g[node] + hval[node] >= g[goal_node]:
            top -= 1
            continue
        c = ll_head[node]
        if c == -1:
            top -= 1  # every constraint of this configuration has been tried
            continue
        ll_head[node] = ll_next[c]
        if ll_head[node] == -1:
            ll_tail[node] = -1

        # constraints along the low-level path, applied in priority order so that the swap
        # checks see the earlier ones
        d = ll_depth[c]
        q_from = cfg[node]
        for a in range(n):
            occ_now[q_from[a]] = a
            q_new[a] = -1
        m = c
        while ll_depth[m] > 0:
            a = order[node, ll_depth[m] - 1]
            cons[a] = ll_cell[m]
            m = ll_parent[m]
        ok = True
        for idx in range(d):
            a = order[node, idx]
            if ok and not apply_constraint(a, cons[a], q_from, q_new, occ_now, occ_next):
                ok = False
            cons[a] = -1
        if not ok:
            # inconsistent constraints: so are all their refinements, so none is queued
            for a in range(n):
                if q_new[a] != -1:
                    occ_next[q_new[a]] = -1
                occ_now[q_from[a]] = -1
            continue

        # low-level expansion: the next agent in order gets each of its choices that does not
        # already clash with these constraints
        if d < n:
            if n_ll + 6 > ll_cap or n_edges + 2 > ll_cap:
                if ll_cap >= max_ll:
                    for a in range(n):
                        if q_new[a] != -1:
                            occ_next[q_new[a]] = -1
                        occ_now[q_from[a]] = -1
                    out_of_memory = True
                    break
                ll_cap = min(2 * ll_cap, max_ll)
                ll_parent = _grow1(ll_parent, ll_cap)
                ll_cell = _grow1(ll_cell, ll_cap)
                ll_depth = _grow1(ll_depth, ll_cap)
                ll_next = _grow1(ll_next, ll_cap)
                e_to = _grow1(e_to, ll_cap)
                e_next = _grow1(e_next, ll_cap)
                e_cost = _grow1(e_cost, ll_cap)
            i = order[node, d]
            v = q_from[i]
            k = 0
            cells[k] = v
            k += 1
            for a in range(4):
                u = nbr[v, a]
                if u >= 0:
                    cells[k] = u
                    k += 1
            for a in range(k - 1, 0, -1):
                b = rand_below(rng, a + 1)
                tmp = cells[a]
                cells[a] = cells[b]
                cells[b] = tmp
            for a in range(k):
                u = cells[a]
                if occ_next[u] != -1:
                    continue  # vertex conflict with a constraint
                j = occ_now[u]
                if j != -1 and j != i and q_new[j] == v:
                    continue  # swap with a constraint
                m = n_ll
                n_ll += 1
                ll_parent[m] = c
                ll_cell[m] = u
                ll_depth[m] = d + 1
                ll_next[m] = -1
                if ll_tail[node] == -1:
                    ll_head[node] = m
                else:
                    ll_next[ll_tail[node]] = m
                ll_tail[node] = m

        # successor: PIBT for the unconstrained agents
        ok = pibt_config(q_from, q_new, order[node], nbr, dist, goals, occ_now, occ_next,
                         cand, ncand, ci, stack, swap_with, use_swap, rng)
        for a in range(n):
            occ_now[q_from[a]] = -1
        if not ok:
            continue

        # known configuration?
        hh = _hash(q_new)
        slot = hh & mask
        known = -1
        while table[slot] != -1:
            m = table[slot]
            if nhash[m] == hh and _same(cfg[m], q_new):
                known = m
                break
            slot = (slot + np.uint64(1)) & mask
        cost = edge_loss(q_from, q_new, goals)

        push = -1
        if known != -1:
            # neighbour edge (deduplicated), then propagate cheaper g-values from `node`
            e = e_head[node]
            while e != -1 and e_to[e] != known:
                e = e_next[e]
            if e == -1:
                e = n_edges
                n_edges += 1
                e_to[e] = known
                e_cost[e] = cost
                e_next[e] = e_head[node]
                e_head[node] = e
            goal_improved = False
            if anytime:
                qh = 0
                qt = 0
                fifo[qt] = node
                qt = (qt + 1) % fifo.shape[0]
                in_queue[node] = True
                while qh != qt:
                    src = fifo[qh]
                    qh = (qh + 1) % fifo.shape[0]
                    in_queue[src] = False
                    e = e_head[src]
                    while e != -1:
                        dst = e_to[e]
                        gv = g[src] + e_cost[e]
                        if gv < g[dst]:
                            g[dst] = gv
                            parent[dst] = src
                            if dst == goal_node:
                                goal_improved = True
                            if not in_queue[dst]:
                                in_queue[dst] = True
                                fifo[qt] = dst
                                qt = (qt + 1) % fifo.shape[0]
                            if goal_node != -1 and g[dst] + hval[dst] < g[goal_node]:
                                if top == open_cap:
                                    bigger = np.empty(open_cap * 2, dtype=np.int32)
                                    bigger[:open_cap] = open_
                                    open_ = bigger
                                    open_cap *= 2
                                open_[top] = dst
                                top += 1
                        e = e_next[e]
            if goal_improved:
                plan = _backtrack(goal_node, parent, cfg)
                soc = path_soc(plan, goals)
                stats[ST_IMPROVEMENTS] += 1
                if soc < best_soc:
                    last_gain = _now() - t0
                if soc <= best_soc:
                    best_soc = soc
                    best_plan = plan
            push = known
            if rand_float(rng) < restart_rate:
                push = 0
        else:
            if n_nodes >= node_cap:
                if node_cap >= max_nodes:
                    out_of_memory = True
                    break
                node_cap = min(2 * node_cap, max_nodes)
                cfg = _grow2(cfg, node_cap)
                prio = _grow2(prio, node_cap)
                order = _grow2(order, node_cap)
                parent = _grow1(parent, node_cap)
                g = _grow1(g, node_cap)
                hval = _grow1(hval, node_cap)
                nhash = _grow1(nhash, node_cap)
                ll_head = _grow1(ll_head, node_cap)
                ll_tail = _grow1(ll_tail, node_cap)
                e_head = _grow1(e_head, node_cap)
                in_queue = np.zeros(node_cap, dtype=np.bool_)
                fifo = np.empty(node_cap + 1, dtype=np.int32)
                while tsize < 2 * node_cap:
                    tsize *= 2
                mask = np.uint64(tsize - 1)
                table = np.full(tsize, -1, dtype=np.int32)
                for x in range(n_nodes):
                    sl = nhash[x] & mask
                    while table[sl] != -1:
                        sl = (sl + np.uint64(1)) & mask
                    table[sl] = x
                slot = hh & mask
                while table[slot] != -1:
                    slot = (slot + np.uint64(1)) & mask
            m = n_nodes
            n_nodes += 1
            cfg[m] = q_new
            update_priorities(prio[node], q_new, goals, prio[m])
            order[m] = np.argsort(-prio[m], kind="mergesort").astype(np.int32)
            parent[m] = node
            g[m] = g[node] + cost
            hval[m] = heuristic(q_new, dist)
            nhash[m] = hh
            table[slot] = m
            r = n_ll
            n_ll += 1
            ll_parent[r] = -1
            ll_cell[r] = -1
            ll_depth[r] = 0
            ll_next[r] = -1
            ll_head[m] = r
            ll_tail[m] = r
            e_head[m] = -1
            e = n_edges
            n_edges += 1
            e_to[e] = m
            e_cost[e] = cost
            e_next[e] = e_head[node]
            e_head[node] = e
            if hval[m] < hval[best_h_node]:
                best_h_node = m
            push = m
        if goal_node == -1 or g[push] + hval[push] < g[goal_node]:
            if top == open_cap:
                bigger = np.empty(open_cap * 2, dtype=np.int32)
                bigger[:open_cap] = open_
                open_ = bigger
                open_cap *= 2
            open_[top] = push
            top += 1

    if goal_node != -1:
        stats[ST_FOUND] = 1.0
        plan = best_plan
    else:
        plan = _backtrack(best_h_node, parent, cfg)
    stats[ST_EXHAUSTED] = 1.0 if (top == 0 and not timed_out and not out_of_memory) else 0.0
    stats[ST_ITERS] = iters
    stats[ST_NODES] = n_nodes
    stats[ST_LLNODES] = n_ll
    stats[ST_OUT_OF_MEMORY] = 1.0 if out_of_memory else 0.0
    return plan, stats
