"""Delta data from lifelong episodes (`mapf-gpt ddg --lifelong`).

The collection episodes are lifelong (POGEMA's on_target="restart", mapf_gpt_core.lifelong):
each instance's first goals as generated, next goals from POGEMA's seeded generator seeded by
the instance seed. A lifelong state at step t is the one-shot instance (positions_t, goals_t):
every agent's current goal. Goals that two agents share at t (the generator draws them
independently) make a state that no one-shot expert takes; such states are skipped.

- dagger: every --stride-th state is labelled with the accurate expert's first action
  towards the current goals.
- ddg: for each window [t, t + s] (s = --stride) the policy's loss is the rise of the
  projected sum of costs towards goals_t: J_0 = the fast expert's sum of costs from state t;
  J_s = for each agent that reached goal_t inside the window its arrival time, for every other
  agent s plus its arrival time in the fast expert's plan from state t + s (where the arrived
  agents' goals are their cells: they are done, but still in the way). At the window that
  rises most (>= --min-delta), the accurate expert solves from state t and its next
  --horizon steps become training pairs, with the episode's action history.
"""
from __future__ import annotations

import numpy as np

from mapf_gpt_core.expert import literature_costs, paths_to_actions, solve
from mapf_gpt_core.instances import Instance
from mapf_gpt_core.lifelong import GoalGenerator, lifelong_instance
from training.expert_data import expert_options, expert_pairs, replay_tokenizer


def lifelong_of(instance, seed: int):
    """The lifelong collection instance of a one-shot instance and its seed."""
    return lifelong_instance(instance, GoalGenerator(int(seed)))


def goals_per_step(instance, goal_changes, steps: int) -> np.ndarray:
    """(steps + 1, N, 2): every agent's current goal at each state, from the first goals and
    the episode's [[step, agent, row, col], ...] goal changes."""
    goals = np.repeat(np.asarray(instance.goals, np.int64)[None], steps + 1, axis=0)
    for t, agent, r, c in goal_changes:
        goals[t:, agent] = (r, c)
    return goals


def _distinct(goals: np.ndarray) -> bool:
    return len(np.unique(goals[:, 0] * (goals[:, 1].max() + 1) + goals[:, 1])) == len(goals)


def _plan_arrivals(grid, starts, goals, fast: dict, seed: int):
    """(N,) arrival times in the fast expert's plan, or None when it finds none."""
    sol = solve(grid, starts, goals, time_limit=fast["time_limit"], seed=seed,
                algorithm=fast["algorithm"])
    if sol.status != "solved":
        return None
    return literature_costs((np.asarray(sol.paths) == goals[None]).all(-1))


def window_rises(instance, trajectory, goals, stride: int, fast: dict, seed: int):
    """(ts, rises): the rise of the projected sum of costs of each window [t, t + stride] (NaN
    where a state is skipped or the fast expert found no plan)."""
    last = len(trajectory) - 1
    ts = np.arange(0, last - stride + 1, stride)
    rises = np.full(len(ts), np.nan)
    for k, t in enumerate(ts):
        g = goals[t]
        if not _distinct(g):
            continue
        j0 = _plan_arrivals(instance.grid, trajectory[t], g, fast, seed + int(t))
        if j0 is None:
            continue
        seg = trajectory[t:t + stride + 1]
        on = (seg == g[None]).all(-1)                       # (stride + 1, N) w.r.t. goals_t
        arrived = on[1:].any(0)
        arrival = np.argmax(on[1:], axis=0) + 1
        end = trajectory[t + stride]
        g_end = np.where(arrived[:, None], end, g)
        if not _distinct(g_end):
            continue
        rest = _plan_arrivals(instance.grid, end, g_end, fast, seed + int(t) + stride)
        if rest is None:
            continue
        js = np.where(arrived, arrival, stride + rest).sum()
        rises[k] = js - j0.sum()
    return ts, rises


def ddg_pairs(instance, trajectory, actions, goals, settings: dict, seed: int):
    """DDG pairs of one lifelong episode: (tokens, actions, info) or (None, None, info)."""
    d = settings["ddg"]
    ts, rises = window_rises(instance, trajectory, goals, d["stride"], d["fast"], seed)
    info = {"rise": float("nan"), "t": -1, "expert_s": 0.0,
            "windows": int(len(ts)), "windows_skipped": int(np.isnan(rises).sum())}
    if not len(ts) or np.isnan(rises).all():
        return None, None, info
    k = int(np.nanargmax(rises))
    t, rise = int(ts[k]), float(rises[k])
    info.update(rise=rise, t=t)
    if not rise >= d["min_delta"]:
        return None, None, info
    state = Instance(instance.grid, trajectory[t], goals[t], name=instance.name)
    sol = solve(instance.grid, trajectory[t], goals[t], seed=seed, **expert_options(settings))
    info["expert_s"] = float(sol.runtime)
    if sol.status != "solved":
        return None, None, info
    tokens, acts = expert_pairs(state, np.asarray(sol.paths), d["horizon"],
                                prefix=(trajectory[:t + 1], actions[:t]))
    return tokens, acts, info


def dagger_pairs(instance, trajectory, actions, goals, settings: dict, seed: int):
    """DAgger pairs of one lifelong episode: the policy's observation at every --stride-th
    state (with the episode's goals and history), labelled with the accurate expert's first
    action towards the current goals."""
    d = settings["ddg"]
    tok = None
    toks, acts = [], []
    info = {"states": 0, "states_skipped": 0, "expert_s": 0.0}
    for t in range(0, len(actions), d["stride"]):
        if not _distinct(goals[t]):
            info["states_skipped"] += 1
            continue
        sol = solve(instance.grid, trajectory[t], goals[t], seed=seed + t, **expert_options(settings))
        info["expert_s"] += float(sol.runtime)
        if sol.status != "solved" or len(sol.paths) < 2:
            continue
        tok, last = replay_tokenizer(instance, (trajectory[:t + 1], actions[:t]), tok)
        toks.append(tok.update(trajectory[t], goals[t], last))
        acts.append(np.asarray(paths_to_actions(np.asarray(sol.paths)[:2])[0], np.uint8))
        info["states"] += 1
    if not toks:
        return None, None, info
    return np.concatenate(toks), np.concatenate(acts), info
