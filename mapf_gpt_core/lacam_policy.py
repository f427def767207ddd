"""LaCAM with the policy as its configuration generator (`mapf-gpt solve --algorithm
lacam-policy`): LaCAM over CS-PIBT, as in Veerapaneni et al. (ICAPS 2024).

The search is LaCAM's (Okumura, AAAI 2023; mapf_gpt_core.expert.lacam): a depth-first search
over configurations in which each configuration lazily grows a tree of constraints (the next
cells of the first d agents in its priority order); popping a constraint asks the
configuration generator for a successor that honours it, and a successor seen before is
re-pushed instead of duplicated (with a small chance the start instead). That makes it
complete: it ends at the goals or proves that none can be reached. The generator here is
the collision shield's CS-PIBT (the expert's PIBT kernel with LaCAM3's swap), ranking each
agent's moves by the shield's ranking over the policy's probabilities in that configuration.

The policy sees each configuration as it would in an episode that followed the search path:
its observation carries the moves along the path (the last five), so the tokens of a
configuration are made by replaying up to five steps of its ancestors through a tokenizer.
One policy call per configuration the search expands (not per constraint); the high level
runs in Python, the generator compiled. It returns the first solution (no LaCAM* refinement).
"""
from __future__ import annotations

import time
from collections import deque

import numpy as np
from numba import njit

from mapf_gpt_core.errors import OptionError
from mapf_gpt_core.expert import Solution, literature_costs, pogema_costs
from mapf_gpt_core.expert.grid import build_neighbors, goal_distance_table, to_cells, to_positions
from mapf_gpt_core.expert.pibt import (apply_constraint, initial_priorities, make_rng,
                                       ranked_config, update_priorities)
from mapf_gpt_core.instances import Instance
from mapf_gpt_core.numba_cache import drop_stale
from mapf_gpt_core.shield import ShieldConfig, ranking_bias
from mapf_gpt_core.tokenizer import Tokenizer

drop_stale("lacam_policy")  # this module compiles pibt.py's kernels into its own

HISTORY = 5  # moves an observation remembers (the tokenizer's history length)
RESTART_RATE = 0.001  # LaCAM's chance of re-pushing the start instead of a known node
_NO_VIEW = np.zeros((0, 2), dtype=np.int64)


@njit(cache=True)
def _successor(q_from, cons_agents, cons_cells, order, nbr, dist, bias, dist_weight, goals,
               occ_now, occ_next, cand, ncand, ci, stack, swap_with, rng, q_new):
    """Apply the constraints (in priority order), then CS-PIBT for everyone else. False when
    the constraints clash with each other or leave an agent no cell."""
    n = q_from.shape[0]
    for a in range(n):
        occ_now[q_from[a]] = a
        q_new[a] = -1
    ok = True
    for k in range(cons_agents.shape[0]):
        if not apply_constraint(cons_agents[k], cons_cells[k], q_from, q_new, occ_now, occ_next):
            ok = False
            break
    if ok:
        ok = ranked_config(q_from, q_new, order, nbr, dist, _NO_VIEW, bias, dist_weight, goals,
                           occ_now, occ_next, cand, ncand, ci, stack, swap_with, True, rng)
    else:
        for a in range(n):
            if q_new[a] != -1:
                occ_next[q_new[a]] = -1
    for a in range(n):
        occ_now[q_from[a]] = -1
    return ok


class _Node:
    __slots__ = ("cfg", "parent", "prio", "order", "bias", "dist_weight", "tree", "depth")

    def __init__(self, cfg, parent, prio, depth):
        self.cfg = cfg
        self.parent = parent
        self.prio = prio
        self.order = np.argsort(-prio, kind="mergesort").astype(np.int32)
        self.bias = None  # the policy's ranking, made when the node is first expanded
        self.dist_weight = 1.0
        self.tree = deque([((), ())])  # constraints: (agents, cells) tuples, breadth first
        self.depth = depth


class PolicyPreferences:
    """The policy's probabilities in a search configuration, observed with the moves that
    led there (module docstring)."""

    def __init__(self, instance: Instance, policy, width: int):
        self.instance = instance
        self.policy = policy
        self.width = width
        self.tokenizer = Tokenizer(instance.grid)
        self.calls = 0

    def __call__(self, node: _Node) -> tuple[np.ndarray, np.ndarray | None]:
        chain = []
        m = node
        while m is not None and len(chain) <= HISTORY:
            chain.append(to_positions(m.cfg, self.width))
            m = m.parent
        chain.reverse()
        goals = self.instance.goals
        n = len(goals)
        tok = self.tokenizer
        tok.reset(chain[0], goals)
        if len(chain) <= HISTORY:  # the path starts at the start: its first observation
            tokens = tok.update(chain[0], goals, np.full(n, -1, dtype=np.int64))
        for before, after in zip(chain[:-1], chain[1:]):
            tokens = tok.update(after, goals, _moves(before, after))
        self.calls += 1
        decide = getattr(self.policy, "decide", None)
        if callable(decide):
            actions, probabilities = decide(tokens)
        else:
            actions, probabilities = self.policy.act(tokens), None
        return np.asarray(actions, dtype=np.int64), probabilities


def _moves(before, after):
    d = np.asarray(after) - np.asarray(before)
    return np.select([d[:, 0] == -1, d[:, 0] == 1, d[:, 1] == -1, d[:, 1] == 1], [1, 2, 3, 4], 0)


def _plan(node):
    out = []
    while node is not None:
        out.append(node.cfg)
        node = node.parent
    return np.array(out[::-1], dtype=np.int32)


def solve_with_policy(instance: Instance, policy, time_limit: float = 10.0, seed: int = 0,
                      max_steps: int | None = None, ranking: ShieldConfig | None = None
                      ) -> Solution:
    """LaCAM's first solution with CS-PIBT over `policy` (anything with decide or act) as the
    configuration generator; `ranking` is the shield configuration whose ranking it uses
    (default: cs-pibt's blend). Statuses as expert.solve: solved, timeout (time limit, or a
    plan longer than max_steps, which is cut), infeasible (every configuration exhausted)."""
    t0 = time.perf_counter()
    if not time_limit > 0:
        raise OptionError(f"time_limit must be positive, got {time_limit}")
    ranking = ranking or ShieldConfig("cs-pibt")
    grid = instance.grid
    h, w = grid.shape
    n = instance.num_agents
    nbr = build_neighbors(grid)
    dist = goal_distance_table(grid, instance.goals)
    start = to_cells(instance.starts, w)
    goals = to_cells(instance.goals, w)
    lower_bound = int(dist[np.arange(n), start].astype(np.int64).sum())
    rng = make_rng(seed)
    shuffle = np.random.default_rng(seed)
    gumbel = np.random.default_rng(seed + 1)
    preferences = PolicyPreferences(instance, policy, w)
    work = dict(occ_now=np.full(h * w, -1, np.int32), occ_next=np.full(h * w, -1, np.int32),
                cand=np.empty((n, 5), np.int32), ncand=np.zeros(n, np.int32),
                ci=np.zeros(n, np.int32), stack=np.empty(n + 1, np.int32),
                swap_with=np.full(n, -1, np.int32))
    prio = np.empty(n, dtype=np.float64)
    initial_priorities(start, dist, prio)
    root = _Node(start.copy(), None, prio, 0)
    seen = {start.tobytes(): root}
    open_ = [root]
    goal_key = goals.tobytes()
    found = None
    iterations = 0
    status = "infeasible"
    while open_:
        if time.perf_counter() - t0 > time_limit:
            status = "timeout"
            break
        iterations += 1
        node = open_[-1]
        if node.cfg.tobytes() == goal_key:
            found = node
            status = "solved"
            break
        if not node.tree:
            open_.pop()
            continue
        agents, cells = node.tree.popleft()
        d = len(agents)
        if d < n:  # the next agent in order gets each of its cells, shuffled
            i = int(node.order[d])
            v = int(node.cfg[i])
            choices = [v] + [int(u) for u in nbr[v] if u >= 0]
            shuffle.shuffle(choices)
            node.tree.extend((agents + (i,), cells + (u,)) for u in choices)
        if node.bias is None:
            actions, probabilities = preferences(node)
            node.bias, node.dist_weight = ranking_bias(ranking, actions, probabilities, gumbel)
        q_new = np.empty(n, dtype=np.int32)
        ok = _successor(node.cfg, np.array(agents, np.int32), np.array(cells, np.int32),
                        node.order, nbr, dist, node.bias, node.dist_weight, goals,
                        work["occ_now"], work["occ_next"], work["cand"], work["ncand"],
                        work["ci"], work["stack"], work["swap_with"], rng, q_new)
        if not ok:
            continue
        key = q_new.tobytes()
        known = seen.get(key)
        if known is not None:
            open_.append(root if shuffle.random() < RESTART_RATE else known)
            continue
        nxt = np.empty(n, dtype=np.float64)
        update_priorities(node.prio, q_new, goals, nxt)
        child = _Node(q_new, node, nxt, node.depth + 1)
        seen[key] = child
        open_.append(child)

    stats = {"algorithm": "lacam-policy", "seed": int(seed), "num_agents": n,
             "ranking": ranking.describe(), "iterations": iterations, "nodes": len(seen),
             "policy_calls": preferences.calls}
    first_time = None
    if found is not None:
        plan = _plan(found)
        first_time = time.perf_counter() - t0
    else:
        # best effort: the path to the known configuration closest to the goals
        best = min(seen.values(), key=lambda m: int(dist[np.arange(n), m.cfg].sum()))
        plan = _plan(best)
        stats["reason"] = ("every configuration was explored: no plan exists"
                           if status == "infeasible" else
                           "time limit before LaCAM found a plan; returning a partial plan")
    if max_steps is not None and len(plan) - 1 > max_steps:
        plan = plan[: max_steps + 1]
        if status == "solved":
            status = "timeout"
            stats["reason"] = f"the plan needs more than max_steps = {max_steps} steps"
    paths = to_positions(plan, w)
    on_goal = np.all(paths == instance.goals[None], axis=2)
    costs = pogema_costs(on_goal)
    stats["pogema_makespan"] = int(costs.max())
    return Solution(status=status, paths=paths, soc=int(literature_costs(on_goal).sum()),
                    pogema_soc=int(costs.sum()), makespan=len(paths) - 1,
                    lower_bound=lower_bound, runtime=time.perf_counter() - t0,
                    time_to_first_solution=first_time, stats=stats)


__all__ = ["solve_with_policy", "PolicyPreferences"]
