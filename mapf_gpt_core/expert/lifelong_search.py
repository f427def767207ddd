"""Lifelong planners: the `search` planner (windowed PIBT + LNS) and lifelong PIBT, compiled.

Both are functions of the world as it is now: `step(positions, goals) -> actions` takes every
agent's (row, col) and its current goal and returns the POGEMA actions (0 wait, 1 up, 2 down,
3 left, 4 right) of the next step. The moves they return never have vertex conflicts or edge
swaps, so every one of them executes under POGEMA's `soft` collision rule. Neither looks at
goals beyond the current one: a new goal is seen when it is given.

`search` (`WindowedSearch`) follows the windowed scheme of WPPL (Jiang et al. 2024, the League of
Robot Runners 2023 winner): every step it plans a window of `window` steps for all agents and
executes the first one.

1. Start plans, both conflict-free: (a) PIBT run for `window` steps from the current positions
   with the lifelong priorities below (mapf_gpt_core.expert.pibt's kernel, its swap rule on);
   (b) the previous step's plan shifted by one step, extended by one PIBT step. The cheaper one
   is kept.
2. The window's cost is the sum over agents of: the first step t (1..window) at which the agent
   stands on its goal, or `window` + its BFS distance to its goal from where the window leaves it.
3. Large neighbourhood search refines it for `iterations` rounds: take `neighbourhood` agents
   out, replan them one by one in random order against everybody else's reserved window
   (no vertex conflicts, no swaps), each with an exact dynamic program over (time, cell,
   reached-goal) that minimises that agent's cost, and keep the new paths when the total does not
   get worse (else restore the old ones). Neighbourhoods alternate between random agents and
   the agents in the way of a delayed one (found along its shortest path to its goal).
4. Execute the first step of the refined plan; keep the plan for the next step's start (1b).

Lifelong PIBT (`LifelongPIBT`) is PIBT run one step at a time: an agent's priority grows by one
every step and falls back to its tie-breaker when it reaches a goal (and is given the next one).
Both take the stall rule with `patience` > 0 (mapf_gpt_core.expert.stall): an agent whose distance
to its goal has not improved for that many steps draws a fresh random tie-breaker priority.

Distances are BFS tables per goal cell, computed when a goal is first seen and cached for the
episode (mapf_gpt_core.expert.grid).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from mapf_gpt_core.errors import MapfGptError
from .grid import build_neighbors, goal_distance_table
from .pibt import make_rng, pibt_config, rand_below
from .stall import StallRule, check_patience

ACTIONS_OF_DIRECTION = np.array([1, 2, 3, 4], dtype=np.int64)  # nbr order up, down, left, right
_BIG = np.int64(1) << np.int64(40)


class SearchError(MapfGptError, ValueError):
    """Settings or inputs a lifelong planner cannot use."""


@dataclass(frozen=True)
class SearchConfig:
    """The `search` planner's settings (module docstring). Chosen on generated maps."""
    window: int = 8           # steps planned ahead
    iterations: int = 48      # LNS rounds per step
    neighbourhood: int = 8    # agents replanned together in one round
    seed: int = 0             # the planner's own random stream
    patience: int = 0         # the stall rule over its PIBT priorities (0: off; .stall)

    def __post_init__(self):
        if int(self.window) < 1:
            raise SearchError(f"window must be >= 1, got {self.window}")
        if int(self.iterations) < 0:
            raise SearchError(f"iterations must be >= 0, got {self.iterations}")
        if int(self.neighbourhood) < 1:
            raise SearchError(f"neighbourhood must be >= 1, got {self.neighbourhood}")
        check_patience(self.patience, "patience", SearchError)


# ---------------------------------------------------------------------------------------------
# Compiled pieces

@njit(cache=True)
def _agent_cost(P, i, goal, dist, w):
    for t in range(1, w + 1):
        if P[t, i] == goal:
            return np.int64(t)
    return np.int64(w) + np.int64(dist[i, P[w, i]])


@njit(cache=True)
def _costs(P, goals, dist, w, out):
    total = np.int64(0)
    for i in range(P.shape[1]):
        out[i] = _agent_cost(P, i, goals[i], dist, w)
        total += out[i]
    return total


@njit(cache=True)
def _pibt_steps(P, t0, w, goals, nbr, dist, prio0, occ_now, occ_next, cand, ncand, ci, stack,
                swap_with, rng):
    """Fill P[t0+1 .. w] by PIBT from P[t0], priorities evolving as in lifelong PIBT."""
    n = P.shape[1]
    prio = prio0.copy()
    for t in range(t0, w):
        q_from = P[t]
        q_to = P[t + 1]
        for i in range(n):
            q_to[i] = -1
        order = np.argsort(-prio, kind="mergesort")
        for i in range(n):
            occ_now[q_from[i]] = i
        pibt_config(q_from, q_to, order, nbr, dist, goals, occ_now, occ_next, cand, ncand, ci,
                    stack, swap_with, True, rng)
        for i in range(n):
            occ_now[q_from[i]] = -1
        for i in range(n):
            if q_to[i] != goals[i]:
                prio[i] += 1.0
            else:
                prio[i] -= np.floor(prio[i])


@njit(cache=True)
def _reserve(P, a, res, w):
    for t in range(w + 1):
        res[t, P[t, a]] = a


@njit(cache=True)
def _release(P, a, res, w):
    for t in range(w + 1):
        if res[t, P[t, a]] == a:
            res[t, P[t, a]] = -1


@njit(cache=True)
def _plan_agent(start, goal, dist_i, nbr, res, w, stamp, sid, tau, par, layer, nlayer, out):
    """The cheapest conflict-free window for one agent against `res` (module docstring, 3).
    States are (t, cell, reached) encoded as cell * 2 + reached; tau[t, s] the first arrival of a
    reached state; par[t, s] the state it came from. Returns the cost (or -1: none) and writes
    the cells for t = 0..w into out."""
    s0 = start * 2
    stamp[0, s0] = sid
    tau[0, s0] = 0
    par[0, s0] = -1
    layer[0, 0] = s0
    nlayer[0] = 1
    for t in range(w):
        nlayer[t + 1] = 0
        for k in range(nlayer[t]):
            s = layer[t, k]
            v = s >> 1
            f = s & 1
            for a in range(5):
                u = v if a == 4 else nbr[v, a]
                if u < 0:
                    continue
                if res[t + 1, u] != -1:
                    continue
                if u != v:
                    o = res[t, u]
                    if o != -1 and res[t + 1, v] == o:
                        continue  # swap with o
                g = f
                tv = tau[t, s]
                if f == 0 and u == goal:
                    g = 1
                    tv = t + 1
                s2 = u * 2 + g
                if stamp[t + 1, s2] != sid:
                    stamp[t + 1, s2] = sid
                    tau[t + 1, s2] = tv
                    par[t + 1, s2] = s
                    layer[t + 1, nlayer[t + 1]] = s2
                    nlayer[t + 1] += 1
                elif g == 1 and tv < tau[t + 1, s2]:
                    tau[t + 1, s2] = tv
                    par[t + 1, s2] = s
    best = _BIG
    bs = -1
    for k in range(nlayer[w]):
        s = layer[w, k]
        if s & 1:
            c = np.int64(tau[w, s])
        else:
            c = np.int64(w) + np.int64(dist_i[s >> 1])
        if c < best:
            best = c
            bs = s
    if bs == -1:
        return np.int64(-1)
    s = bs
    for t in range(w, -1, -1):
        out[t] = s >> 1
        s = par[t, s]
    return best


@njit(cache=True)
def _pick_neighbourhood(mode, P, cost, goals, dist, nbr, res, w, k, rng, mark, nb):
    """Fill nb with up to k distinct agents; returns how many."""
    n = P.shape[1]
    cnt = 0
    if mode == 1:
        # a delayed agent and those in its way along its shortest path
        a = -1
        for _ in range(n):
            c = rand_below(rng, n)
            if cost[c] > dist[c, P[0, c]]:
                a = c
                break
        if a != -1:
            nb[0] = a
            mark[a] = 1
            cnt = 1
            v = P[0, a]
            for t in range(w + 1):
                if cnt >= k:
                    break
                for tt in range(w + 1):
                    o = res[tt, v]
                    if o != -1 and mark[o] == 0 and cnt < k:
                        mark[o] = 1
                        nb[cnt] = o
                        cnt += 1
                # step along a shortest path (random among the best)
                best = dist[a, v]
                nxt = -1
                m = 0
                for d in range(4):
                    u = nbr[v, d]
                    if u >= 0 and dist[a, u] < best:
                        m += 1
                        if rand_below(rng, m) == 0:
                            nxt = u
                if nxt == -1:
                    break
                v = nxt
    tries = 0
    while cnt < k and cnt < n and tries < 4 * n:
        tries += 1
        c = rand_below(rng, n)
        if mark[c] == 0:
            mark[c] = 1
            nb[cnt] = c
            cnt += 1
    for j in range(cnt):
        mark[nb[j]] = 0
    return cnt


@njit(cache=True)
def search_step(q, goals, nbr, dist, prio, prev, has_prev, w, iterations, k, rng, occ_now,
                occ_next, res, stamp, tau, par, layer, nlayer, sid0, P, cost):
    """One step of `search` (module docstring). P (w+1, N) receives the refined plan (prev may
    be the same array as P). Returns the next stamp id."""
    n = q.shape[0]
    cand = np.empty((n, 5), dtype=np.int32)
    ncand = np.zeros(n, dtype=np.int32)
    ci = np.zeros(n, dtype=np.int32)
    stack = np.empty(n + 1, dtype=np.int32)
    swap_with = np.full(n, -1, dtype=np.int32)
    fresh = np.empty((w + 1, n), dtype=np.int32)
    fresh[0] = q
    _pibt_steps(fresh, 0, w, goals, nbr, dist, prio, occ_now, occ_next, cand, ncand, ci, stack,
                swap_with, rng)
    fresh_cost = np.empty(n, dtype=np.int64)
    total = _costs(fresh, goals, dist, w, fresh_cost)
    use_prev = False
    if has_prev:
        ok = True
        for i in range(n):
            if prev[1, i] != q[i]:
                ok = False
                break
        if ok:
            shifted = np.empty((w + 1, n), dtype=np.int32)
            shifted[:w] = prev[1:]
            # priorities one step on
            prio1 = prio.copy()
            _pibt_steps(shifted, w - 1, w, goals, nbr, dist, prio1, occ_now, occ_next, cand,
                        ncand, ci, stack, swap_with, rng)
            shifted_cost = np.empty(n, dtype=np.int64)
            st = _costs(shifted, goals, dist, w, shifted_cost)
            if st < total:
                P[:] = shifted
                cost[:] = shifted_cost
                total = st
                use_prev = True
    if not use_prev:
        P[:] = fresh
        cost[:] = fresh_cost
    if iterations == 0 or n == 0:
        return sid0
    res[:] = -1
    for i in range(n):
        _reserve(P, i, res, w)
    mark = np.zeros(n, dtype=np.int8)
    nb = np.empty(min(k, n), dtype=np.int64)
    old = np.empty((w + 1, min(k, n)), dtype=np.int32)
    oldc = np.empty(min(k, n), dtype=np.int64)
    path = np.empty(w + 1, dtype=np.int32)
    sid = sid0
    for it in range(iterations):
        m = _pick_neighbourhood(it & 1, P, cost, goals, dist, nbr, res, w, min(k, n), rng, mark, nb)
        # random order
        for j in range(m - 1, 0, -1):
            r = rand_below(rng, j + 1)
            tmp = nb[j]
            nb[j] = nb[r]
            nb[r] = tmp
        before = np.int64(0)
        for j in range(m):
            a = nb[j]
            old[:, j] = P[:, a]
            oldc[j] = cost[a]
            before += cost[a]
            _release(P, a, res, w)
        after = np.int64(0)
        done = 0
        for j in range(m):
            a = nb[j]
            sid += 1
            c = _plan_agent(q[a], goals[a], dist[a], nbr, res, w, stamp, sid, tau, par, layer,
                            nlayer, path)
            if c < 0:
                break
            P[:, a] = path
            cost[a] = c
            _reserve(P, a, res, w)
            after += c
            done += 1
        if done < m or after > before:
            for j in range(done):
                _release(P, nb[j], res, w)
            for j in range(m):
                a = nb[j]
                P[:, a] = old[:, j]
                cost[a] = oldc[j]
                _reserve(P, a, res, w)
    return sid


@njit(cache=True)
def lifelong_pibt_step(q, goals, nbr, dist, prio, rng, occ_now, occ_next):
    """One PIBT step from q in priority order; returns the next cells."""
    n = q.shape[0]
    q_to = np.full(n, -1, dtype=np.int32)
    cand = np.empty((n, 5), dtype=np.int32)
    ncand = np.zeros(n, dtype=np.int32)
    ci = np.zeros(n, dtype=np.int32)
    stack = np.empty(n + 1, dtype=np.int32)
    swap_with = np.full(n, -1, dtype=np.int32)
    order = np.argsort(-prio, kind="mergesort")
    for i in range(n):
        occ_now[q[i]] = i
    pibt_config(q, q_to, order, nbr, dist, goals, occ_now, occ_next, cand, ncand, ci, stack,
                swap_with, True, rng)
    for i in range(n):
        occ_now[q[i]] = -1
    return q_to


@njit(cache=True)
def _moves_to_actions(q, q1, width):
    n = q.shape[0]
    out = np.zeros(n, dtype=np.int64)
    for i in range(n):
        d = q1[i] - q[i]
        if d == -width:
            out[i] = 1
        elif d == width:
            out[i] = 2
        elif d == -1:
            out[i] = 3
        elif d == 1:
            out[i] = 4
    return out


# ---------------------------------------------------------------------------------------------
# Planners

class _Lifelong:
    """Shared state: the grid's neighbour table, per-goal distance rows, lifelong priorities."""

    def __init__(self, grid, seed: int = 0, patience: int = 0):
        check_patience(patience, "patience", SearchError)
        self.patience = patience
        self.seed = seed
        self._stall: StallRule | None = None
        self.grid = np.asarray(grid, dtype=bool)
        if self.grid.ndim != 2 or self.grid.size == 0:
            raise SearchError(f"grid must be a non-empty 2-D array, got shape {self.grid.shape}")
        self.h, self.w = self.grid.shape
        self.nbr = build_neighbors(self.grid)
        self._rows: dict[int, np.ndarray] = {}
        self.rng = make_rng(seed)
        self.occ_now = np.full(self.h * self.w, -1, dtype=np.int32)
        self.occ_next = np.full(self.h * self.w, -1, dtype=np.int32)
        self._goals: np.ndarray | None = None
        self.prio: np.ndarray | None = None
        self.dist: np.ndarray | None = None

    def _cells(self, xy, what: str) -> np.ndarray:
        a = np.asarray(xy, dtype=np.int64)
        if a.ndim != 2 or a.shape[1] != 2:
            raise SearchError(f"{what} must be an (N, 2) array of (row, col), got shape {a.shape}")
        if a.size and (a.min() < 0 or (a[:, 0] >= self.h).any() or (a[:, 1] >= self.w).any()):
            raise SearchError(f"{what}: a cell lies outside the {self.h}x{self.w} map")
        if a.size and self.grid[a[:, 0], a[:, 1]].any():
            raise SearchError(f"{what}: a cell is an obstacle")
        return (a[:, 0] * self.w + a[:, 1]).astype(np.int32)

    def _row(self, cell: int) -> np.ndarray:
        row = self._rows.get(cell)
        if row is None:
            row = goal_distance_table(self.grid, np.array([[cell // self.w, cell % self.w]]))[0]
            self._rows[cell] = row
        return row

    def _update(self, q: np.ndarray, g: np.ndarray) -> None:
        n = q.shape[0]
        if self._goals is None or self._goals.shape[0] != n:
            self.dist = np.empty((n, self.h * self.w), dtype=np.int32)
            for i in range(n):
                self.dist[i] = self._row(int(g[i]))
            d0 = self.dist[np.arange(n), q].astype(np.float64)
            self.prio = d0 / (d0.max(initial=0.0) + 1.0)
            self._goals = g.copy()
            self._stall = StallRule(n, self.patience, self.seed) if self.patience else None
            self._new_episode(n)
            return
        changed = np.flatnonzero(g != self._goals)
        for i in changed:
            self.dist[i] = self._row(int(g[i]))
        # lifelong priorities: a new goal resets to the tie-breaker, else one more step waited
        self.prio += 1.0
        self.prio[changed] -= np.floor(self.prio[changed])
        self._goals = g.copy()
        if self._stall is not None:
            self._stall.reset(changed)
            self._stall.apply(self.dist[np.arange(n), q], self.prio)

    def _new_episode(self, n: int) -> None:
        pass

    def reset(self) -> None:
        self._goals = None

    def step(self, positions, goals) -> np.ndarray:
        q = self._cells(positions, "positions")
        g = self._cells(goals, "goals")
        if q.shape != g.shape:
            raise SearchError(f"{q.shape[0]} positions but {g.shape[0]} goals")
        if np.unique(q).size != q.size:
            raise SearchError("two agents stand on one cell")
        self._update(q, g)
        if (self.dist[np.arange(q.size), q] == np.iinfo(np.int32).max).any():
            raise SearchError("an agent's goal is not reachable from where it stands")
        q1 = self._next(q, g)
        return _moves_to_actions(q, q1, self.w)


class LifelongPIBT(_Lifelong):
    """PIBT one step at a time with lifelong priorities (module docstring); `patience` > 0
    adds the stall rule (mapf_gpt_core.expert.stall)."""

    def _next(self, q, g):
        return lifelong_pibt_step(q, g, self.nbr, self.dist, self.prio, self.rng, self.occ_now,
                                  self.occ_next)


class WindowedSearch(_Lifelong):
    """The `search` planner: windowed PIBT + LNS, replanned every step (module docstring)."""

    def __init__(self, grid, config: SearchConfig | None = None):
        self.config = config or SearchConfig()
        super().__init__(grid, self.config.seed, self.config.patience)
        w = int(self.config.window)
        c = self.h * self.w
        self.res = np.full((w + 1, c), -1, dtype=np.int32)
        self.stamp = np.zeros((w + 1, 2 * c), dtype=np.int64)
        self.tau = np.zeros((w + 1, 2 * c), dtype=np.int32)
        self.par = np.zeros((w + 1, 2 * c), dtype=np.int32)
        self.layer = np.zeros((w + 1, 2 * c), dtype=np.int32)
        self.nlayer = np.zeros(w + 1, dtype=np.int64)
        self.sid = 0
        self.plan: np.ndarray | None = None
        self.cost: np.ndarray | None = None
        self.has_prev = False

    def _new_episode(self, n: int) -> None:
        w = int(self.config.window)
        self.plan = np.empty((w + 1, n), dtype=np.int32)
        self.cost = np.empty(n, dtype=np.int64)
        self.has_prev = False

    def _next(self, q, g):
        cfg = self.config
        self.sid = search_step(q, g, self.nbr, self.dist, self.prio, self.plan, self.has_prev,
                               int(cfg.window), int(cfg.iterations), int(cfg.neighbourhood),
                               self.rng, self.occ_now, self.occ_next, self.res, self.stamp,
                               self.tau, self.par, self.layer, self.nlayer, self.sid, self.plan,
                               self.cost)
        self.has_prev = True
        return self.plan[1].copy()
