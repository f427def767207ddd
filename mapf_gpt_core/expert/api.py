"""`solve`: the expert's one entry point (PIBT, LaCAM, LaCAM*), from t=0 or from mid-episode.

Cost conventions reported on a Solution:
- `soc`: MAPF literature sum of costs; agent i costs t_i, the last time it arrives at its goal
  and stays (0 for an agent that rests on its goal throughout).
- `pogema_soc`: what POGEMA's metrics (on_target='nothing') report when the plan is executed
  as the rest of an episode of which `steps_taken` steps are already done: c_i = k_i + 1 with
  POGEMA's per-agent step index k_i (set when the agent is on its goal, unset when it leaves,
  except at the final step). An agent already resting on its goal at the start of the plan is
  assumed to have arrived at step `steps_taken` (the history is unknown here; the true value
  can only be smaller). From t=0 a solved plan gives sum(max(t_i, 1)).
- `makespan`: T, the number of steps of the plan; `lower_bound`: sum of shortest distances.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from mapf_gpt_core.distances import UNREACHABLE
from mapf_gpt_core.errors import InstanceError, OptionError

from .grid import build_neighbors, goal_distance_table, to_cells, to_positions
from .lacam import (ST_EXHAUSTED, ST_FIRST_SOC, ST_FOUND, ST_IMPROVEMENTS, ST_ITERS,
                    ST_LLNODES, ST_NODES, ST_OUT_OF_MEMORY, ST_T_FIRST, lacam_search)
from .lacam import path_soc
from .pibt import initial_priorities, make_rng, pibt_rollout
from .refine import lns_refine

ALGORITHMS = ("lacam*", "lacam", "pibt")

# LaCAM* searches on after its first solution until it goes this share of the time limit
# without an improvement (it is strong at untangling the long first plans of corridor maps);
# the rest goes to LNS refinement, much faster at polishing plans on open maps
_LACAM_STAR_SHARE = 0.1
_LNS_SIZE = 16
# then independent LaCAM restarts until this share of the time limit has passed
_RESTART_SHARE = 0.2
_RESTART_PATIENCE = 6  # ... or until this many restarts in a row gave nothing better
# LaCAM3's swap emulation inside PIBT: needed in corridors (mazes), where PIBT deadlocks
_USE_SWAP = True
# With a work budget B, LaCAM*'s anytime search gets B / 8 iterations and LNS B: about the
# split the time shares give (a LaCAM* iteration costs several LNS iterations).
_BUDGET_PER_LACAM_ITER = 8


def _restarts(plan, start_cells, goal_cells, nbr, dist, rng, node_cap, ll_cap, deadline, stats):
    """More LaCAM first solutions from fresh random streams until `deadline`; keep the plan
    with the lowest sum of costs. Their quality varies a lot on corridor maps (a factor of 2
    on mazes), and LNS polishes a good start much faster than a bad one."""
    best, best_soc = plan, int(path_soc(plan, goal_cells))
    count = 0
    since_gain = 0
    while since_gain < _RESTART_PATIENCE:
        left = deadline - time.perf_counter()
        if left <= 0:
            break
        sub = np.array([rng[0] ^ np.uint64(0x9E3779B97F4A7C15 * (count + 1) % 2**64)], np.uint64)
        cand, st = lacam_search(nbr, dist, start_cells, goal_cells, sub, left, False, node_cap,
                                ll_cap, 0.001, 0.0, _USE_SWAP, 0)
        count += 1
        since_gain += 1
        if st[ST_FOUND]:
            soc = int(path_soc(cand, goal_cells))
            if soc < best_soc:
                best, best_soc = cand, soc
                since_gain = 0
    stats.update(restarts=count, restart_best_soc=best_soc)
    return best


def _lns_slack(plan, h, w):
    """Extra steps beyond the current makespan that replanned paths may use."""
    return int(max(16, min(h + w, 2 * (len(plan) - 1))))


# memory the high-level search may address (virtual; pages are only touched as it grows)
_NODE_BYTES_BUDGET = 400e6
_LL_BYTES_BUDGET = 200e6
_LNS_BYTES_BUDGET = 600e6


@dataclass
class Solution:
    status: str
    paths: np.ndarray  # (T+1, N, 2) int64 (row, col)
    soc: int
    pogema_soc: int
    makespan: int
    lower_bound: int
    runtime: float
    time_to_first_solution: float | None
    stats: dict = field(default_factory=dict)

    @property
    def solved(self) -> bool:
        return self.status == "solved"

    def to_dict(self) -> dict:
        return {
            "status": self.status, "soc": int(self.soc), "pogema_soc": int(self.pogema_soc),
            "makespan": int(self.makespan), "lower_bound": int(self.lower_bound),
            "time_to_first_solution": self.time_to_first_solution, "runtime": self.runtime,
            "paths": np.asarray(self.paths).transpose(1, 0, 2).tolist(),
            "stats": self.stats,
        }


def literature_costs(on_goal: np.ndarray) -> np.ndarray:
    """(T+1, N) bool -> (N,) last arrival times (0 for agents on their goal throughout)."""
    t_len = on_goal.shape[0]
    off = ~on_goal
    any_off = off.any(axis=0)
    last_off = t_len - 1 - np.argmax(off[::-1], axis=0)
    return np.where(any_off, last_off + 1, 0).astype(np.int64)


def pogema_costs(on_goal: np.ndarray, steps_taken: int = 0) -> np.ndarray:
    """POGEMA's per-agent costs c_i = k_i + 1 for a plan run as steps steps_taken+1 ... of an
    episode that ends with the plan (see the module docstring)."""
    t_len, n = on_goal.shape
    s = int(steps_taken)
    if t_len == 1:  # nothing left to execute
        return np.full(n, max(s, 1), dtype=np.int64)
    unset = np.iinfo(np.int64).min
    k = np.where(on_goal[0] & (s > 0), s - 1, unset).astype(np.int64)
    last = t_len - 1
    for t in range(1, last):
        idx = s + t - 1
        k = np.where(on_goal[t], np.where(k == unset, idx, k), unset)
    k = np.where(k == unset, s + last - 1, k)
    return k + 1


def _validate_input(grid, starts, goals):
    grid = np.asarray(grid)
    if grid.ndim != 2 or grid.size == 0:
        raise InstanceError(f"grid must be a non-empty 2-D array, got shape {grid.shape}")
    grid = grid.astype(bool)
    h, w = grid.shape
    starts = np.asarray(starts, dtype=np.int64)
    goals = np.asarray(goals, dtype=np.int64)
    if starts.ndim != 2 or starts.shape[1] != 2:
        raise InstanceError(f"starts must have shape (N, 2), got {starts.shape}")
    if goals.shape != starts.shape:
        raise InstanceError(f"goals must have the shape of starts {starts.shape}, got {goals.shape}")
    for name, pos in (("start", starts), ("goal", goals)):
        out = (pos[:, 0] < 0) | (pos[:, 0] >= h) | (pos[:, 1] < 0) | (pos[:, 1] >= w)
        if out.any():
            i = int(np.argmax(out))
            raise InstanceError(f"agent {i}: {name} {pos[i].tolist()} is outside the {h}x{w} map")
        on_obstacle = grid[pos[:, 0], pos[:, 1]]
        if on_obstacle.any():
            i = int(np.argmax(on_obstacle))
            raise InstanceError(f"agent {i}: {name} {pos[i].tolist()} is an obstacle")
    cells = starts[:, 0] * w + starts[:, 1]
    uniq, first, counts = np.unique(cells, return_index=True, return_counts=True)
    if (counts > 1).any():
        c = uniq[np.argmax(counts > 1)]
        who = np.nonzero(cells == c)[0][:2].tolist()
        raise InstanceError(f"agents {who[0]} and {who[1]} share the start {starts[who[0]].tolist()}")
    return grid, starts, goals


def _infeasible_reason(starts, goals, dist, start_cells):
    w_cells = goals[:, 0] * (10 ** 9) + goals[:, 1]
    uniq, counts = np.unique(w_cells, return_counts=True)
    if (counts > 1).any():
        c = uniq[np.argmax(counts > 1)]
        who = np.nonzero(w_cells == c)[0][:2].tolist()
        return f"agents {who[0]} and {who[1]} share the goal {goals[who[0]].tolist()}"
    d0 = dist[np.arange(len(starts)), start_cells]
    bad = np.nonzero(d0 == UNREACHABLE)[0]
    if len(bad):
        i = int(bad[0])
        return (f"agent {i}: goal {goals[i].tolist()} is not reachable from its start "
                f"{starts[i].tolist()} (different connected components)")
    return None


def solve(grid, starts, goals, time_limit: float = 2.0, seed: int = 0,
          algorithm: str = "lacam*", max_steps: int | None = None,
          steps_taken: int = 0, budget: int | None = None) -> Solution:
    """Plan collision-free paths from `starts` to `goals` (both (N, 2) (row, col)).

    `time_limit` (seconds) bounds the whole call; LaCAM* returns its best plan at the limit
    (or earlier when it proves the plan optimal for its objective). `max_steps` is the episode
    length limit and `steps_taken` the steps of that episode already done: a plan may use at
    most max_steps - steps_taken steps (longer ones are cut there, status "timeout").

    Determinism: for a seed, "pibt" and "lacam" return the same plan every time (unless they
    hit the time limit); "lacam*" always reaches the same first solution (stats["first_soc"]),
    and how far it improves on it depends on how much work fits in the time limit.
    `budget` (an int) bounds that improvement by counted work instead of seconds: at most
    budget / 8 LaCAM* iterations after the first solution, restarts until a run of them gives
    nothing better, and `budget` LNS iterations. With time_limit=math.inf the plan then depends
    only on the instance, the seed and the budget, never on the machine or its load.
    Memory: the distance table takes 4 * N * H * W bytes."""
    t0 = time.perf_counter()
    if algorithm not in ALGORITHMS:
        raise OptionError(f"unknown algorithm {algorithm!r}; choose one of {', '.join(ALGORITHMS)}")
    if not time_limit > 0:
        raise OptionError(f"time_limit must be positive, got {time_limit}")
    if steps_taken < 0:
        raise OptionError(f"steps_taken must be >= 0, got {steps_taken}")
    if budget is not None and (isinstance(budget, bool) or int(budget) != budget or budget < 1):
        raise OptionError(f"budget must be a positive integer or None, got {budget!r}")
    budget = int(budget) if budget is not None else 0
    grid, starts, goals = _validate_input(grid, starts, goals)
    h, w = grid.shape
    n = len(starts)
    horizon = None
    if max_steps is not None:
        horizon = int(max_steps) - int(steps_taken)
        if horizon < 0:
            raise OptionError(f"steps_taken={steps_taken} exceeds max_steps={max_steps}")

    stats: dict = {"algorithm": algorithm, "seed": int(seed), "num_agents": n,
                   "steps_taken": int(steps_taken)}
    if budget:
        stats["budget"] = budget
    if n == 0:
        return _finish("solved", np.zeros((1, 0, 2), np.int64), goals, 0, t0, 0.0, stats,
                       steps_taken)
    nbr = build_neighbors(grid)
    start_cells = to_cells(starts, w)
    goal_cells = to_cells(goals, w)
    dist = goal_distance_table(grid, goals)
    reason = _infeasible_reason(starts, goals, dist, start_cells)
    if reason is not None:
        stats["reason"] = reason
        return _finish("infeasible", starts[None].copy(), goals, 0, t0, None, stats,
                       steps_taken)
    lower_bound = int(dist[np.arange(n), start_cells].astype(np.int64).sum())
    rng = make_rng(seed)
    remaining = max(time_limit - (time.perf_counter() - t0), 1e-3)
    default_horizon = max(256, h * w)
    first_time = None

    if algorithm == "pibt":
        prio = np.empty(n, dtype=np.float64)
        initial_priorities(start_cells, dist, prio)
        limit = horizon if horizon is not None else default_horizon
        plan, done = pibt_rollout(start_cells, goal_cells, nbr, dist, limit, remaining, rng, prio,
                                  _USE_SWAP)
        status = "solved" if done else "timeout"
        if done:
            first_time = time.perf_counter() - t0
        else:
            stats["reason"] = "PIBT did not bring every agent to its goal within the limits"
    else:
        anytime = algorithm == "lacam*"
        node_cap = int(np.clip(_NODE_BYTES_BUDGET / (16 * n + 64), 1000, 2_000_000))
        ll_cap = int(np.clip(_LL_BYTES_BUDGET / 28, 10_000, 8_000_000))
        t_search = time.perf_counter()
        # with a budget, LaCAM*'s improvement stops by iterations, not after a quiet spell
        after_first = math.inf if budget else _LACAM_STAR_SHARE * remaining
        plan, st = lacam_search(nbr, dist, start_cells, goal_cells, rng, remaining, anytime,
                                node_cap, ll_cap, 0.001, after_first, _USE_SWAP,
                                max(1, budget // _BUDGET_PER_LACAM_ITER) if budget else 0)
        stats.update(iterations=int(st[ST_ITERS]), nodes=int(st[ST_NODES]),
                     low_level_nodes=int(st[ST_LLNODES]),
                     improvements=int(st[ST_IMPROVEMENTS]),
                     out_of_memory=bool(st[ST_OUT_OF_MEMORY]))
        if st[ST_FOUND]:
            status = "solved"
            first_time = (t_search - t0) + float(st[ST_T_FIRST])
            stats["first_soc"] = int(st[ST_FIRST_SOC])
            stats["lacam_star_soc"] = int(path_soc(plan, goal_cells))
            stats["optimal_loss"] = bool(st[ST_EXHAUSTED]) and anytime
            if anytime and not stats["optimal_loss"]:
                restart_share = 1.0 if budget else _RESTART_SHARE  # budget: patience decides
                plan = _restarts(plan, start_cells, goal_cells, nbr, dist, rng, node_cap, ll_cap,
                                 t0 + restart_share * time_limit, stats)
            left = time_limit - (time.perf_counter() - t0)
            slack = _lns_slack(plan, h, w)
            # LNS keeps six (horizon x cells) int32 tables: skip it where they would not fit
            lns_bytes = 24 * (len(plan) + slack) * h * w
            if anytime and lns_bytes > _LNS_BYTES_BUDGET:
                stats["lns_skipped"] = f"needs {lns_bytes / 1e6:.0f} MB of tables"
            elif anytime and left > 0.001 and not stats["optimal_loss"]:
                plan, it, acc = lns_refine(plan, goal_cells, nbr, dist, left, rng, _LNS_SIZE,
                                           slack, budget)
                stats.update(lns_iterations=int(it), lns_accepted=int(acc))
        elif st[ST_EXHAUSTED]:
            stats["reason"] = ("LaCAM explored every reachable configuration without reaching "
                               "the goals: no plan exists")
            return _finish("infeasible", starts[None].copy(), goals, lower_bound, t0, None,
                           stats, steps_taken)
        else:
            # best effort: the path to the configuration closest to the goals, then PIBT
            stats["reason"] = ("out of memory" if st[ST_OUT_OF_MEMORY] else "time limit") + \
                " before LaCAM found a plan; returning a partial plan"
            status = "timeout"
            last = plan[-1].copy()
            prio = np.empty(n, dtype=np.float64)
            initial_priorities(last, dist, prio)
            limit = (horizon if horizon is not None else default_horizon) - (len(plan) - 1)
            if limit > 0:
                tail, done = pibt_rollout(last, goal_cells, nbr, dist, limit,
                                          max(0.01, 0.05 * time_limit), rng, prio, _USE_SWAP)
                plan = np.concatenate([plan, tail[1:]], axis=0)
                if done:
                    status = "solved"
                    first_time = time.perf_counter() - t0
                    stats["reason"] = "LaCAM timed out; the PIBT continuation reached the goals"

    if horizon is not None and len(plan) - 1 > horizon:
        plan = plan[: horizon + 1]
        if status == "solved":
            status = "timeout"
            stats["reason"] = f"the plan needs more than max_steps - steps_taken = {horizon} steps"
    paths = to_positions(plan, w)
    return _finish(status, paths, goals, lower_bound, t0, first_time, stats, steps_taken)


def _finish(status, paths, goals, lower_bound, t0, first_time, stats, steps_taken):
    paths = np.asarray(paths, dtype=np.int64)
    on_goal = np.all(paths == goals[None], axis=2)
    if status == "solved":
        # drop trailing steps where every agent already rests on its goal
        all_on = on_goal.all(axis=1)
        not_all = np.nonzero(~all_on)[0]
        t_end = int(not_all[-1]) + 1 if len(not_all) else 0
        paths = paths[: t_end + 1]
        on_goal = on_goal[: t_end + 1]
    soc = int(literature_costs(on_goal).sum())
    costs = pogema_costs(on_goal, steps_taken)
    pogema = int(costs.sum())
    stats["pogema_makespan"] = int(costs.max()) if len(costs) else 0
    return Solution(status=status, paths=paths, soc=soc, pogema_soc=pogema,
                    makespan=len(paths) - 1, lower_bound=int(lower_bound or 0),
                    runtime=time.perf_counter() - t0,
                    time_to_first_solution=None if first_time is None else float(first_time),
                    stats=stats)
