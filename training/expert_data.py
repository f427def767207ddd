"""Expert data: the library that makes (observation tokens, action) pairs from expert plans.

`mapf-gpt generate` (training.generate), DDG / DAgger collection (training.ddg) and the Ray
backend (training.ray_backend) share it: the instance of an instance seed, an expert plan
replayed through the Simulator and the Tokenizer into pairs (optionally after the episode that
led to the plan's first state), the accurate expert's options, a shard's pairs joined,
deduplicated and wait-capped, one expert shard, and the worker's warm-up and shard job.
"""
from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

from mapf_gpt_core.expert import PlanError, paths_to_actions, solve
from mapf_gpt_core.instances import Instance, generate_instance
from mapf_gpt_core.maps import load_map
from mapf_gpt_core.simulator import Simulator
from mapf_gpt_core.tokenizer import Tokenizer
from training.pairs import balance_waits, dedupe_pairs
from training.shards import NUM_ACTIONS, write_shard


# ----------------------------------------------------------------------------- one instance

def instance_for_seed(settings: dict, seed: int):
    """The (deterministic) instance of an instance seed: (Instance, kind, map spec)."""
    g = settings["generator"]
    rng = np.random.default_rng([seed, 0x5EED])
    is_maze = rng.random() < g["maze_ratio"]
    side = int(rng.choice(g["sizes"]))
    agents = int(rng.choice(g["agents"]))
    if is_maze and g.get("maze_style", "corridor") == "pogema":  # older manifests: corridor mazes
        spec = f"maze:{side}x{side}"
    elif is_maze:
        spec = f"maze:{side}x{side}:{int(rng.choice(g['maze_corridors']))}:1"
    else:
        spec = f"random:{side}x{side}:{rng.uniform(*g['densities']):.3f}"
    map_seed, inst_seed = (int(x) for x in rng.integers(0, 2**31 - 1, 2))
    md = load_map(spec, seed=map_seed)
    return generate_instance(md, agents, seed=inst_seed, name=f"{spec}#{map_seed}"), ("maze" if is_maze else "random"), spec


def expert_pairs(instance, paths: np.ndarray, max_steps: int, prefix=None) -> tuple[np.ndarray, np.ndarray]:
    """Replay an expert plan (T+1, N, 2) through Simulator + Tokenizer; return every agent's
    (tokens, action) at every step, in step-major order: (T*N, 256) uint8 and (T*N,) uint8.

    prefix = (positions (t+1, N, 2), actions (t, N)): the episode so far (e.g. a policy's
    rollout, for DDG and DAgger), ending where the plan starts. The tokenizer replays it first,
    so the plan's observations carry that episode's action history, as they would at run time.

    Raises PlanError when the simulator does not reproduce the plan (a plan the soft collision
    rules would block, which a valid expert never produces)."""
    actions = np.asarray(paths_to_actions(paths), dtype=np.int64)
    steps = min(len(actions), max_steps)
    n = instance.num_agents
    sim = Simulator(instance.grid, paths[0], instance.goals, max_episode_steps=max(steps, 1), keep_history=False)
    tok, last = replay_tokenizer(instance, prefix)
    tokens = np.empty((steps * n, 256), np.uint8)
    for t in range(steps):
        tokens[t * n:(t + 1) * n] = tok.update(sim.positions, instance.goals, last)
        sim.step(actions[t])
        if not np.array_equal(sim.positions, paths[t + 1]):
            bad = int(np.flatnonzero((sim.positions != paths[t + 1]).any(1))[0])
            raise PlanError(f"{instance.name}: step {t}: the simulator moved agent {bad} to "
                             f"{tuple(sim.positions[bad])}, the plan says {tuple(paths[t + 1][bad])}")
        last = actions[t]
    return tokens, actions[:steps].reshape(-1).astype(np.uint8)


def replay_tokenizer(instance, prefix=None, tok=None):
    """A Tokenizer reset for `instance` as if it had seen the episode `prefix` (positions
    (t+1, N, 2), intended actions (t, N)) up to, not including, its last state; returns it and
    the actions to pass with the next update (the history the next observation records).
    `tok`: a Tokenizer of this grid to reuse instead of a new one.

    Only the action history carries over from one observation to the next, so the tokenizer
    is seeded with it instead of re-tokenizing states the rollout already tokenized."""
    n = instance.num_agents
    acts = np.empty((0, n), np.int64)
    if prefix is not None:
        positions, acts = prefix
        if len(positions) != len(acts) + 1:
            raise ValueError(f"prefix: {len(positions)} positions for {len(acts)} actions (want one more)")
        acts = np.asarray(acts, np.int64).reshape(len(acts), n)
    # what each update so far was given: -1 with the first state, then the actions in turn
    given = np.concatenate([np.full((n, 1), -1, np.int64), acts.T], axis=1)
    tok = tok if tok is not None else Tokenizer(instance.grid)
    tok.reset(instance.starts, instance.goals, history=given[:, :-1])
    return tok, given[:, -1].copy()


def expert_options(settings: dict) -> dict:
    """solve()'s algorithm and limits for the accurate expert of these settings. With a budget
    (the default) no clock applies: the plan depends on the instance, seed and budget alone."""
    solver = settings["solver"]
    if solver.get("budget"):
        return {"algorithm": solver["algorithm"], "time_limit": math.inf, "budget": int(solver["budget"])}
    return {"algorithm": solver["algorithm"], "time_limit": solver["time_limit"]}


# ----------------------------------------------------------------------------- one shard

def finish_pairs(toks: list, acts: list, settings: dict, seed) -> tuple:
    """One shard's pair blocks joined, deduplicated and wait-capped as the settings say:
    (tokens, actions, rows before dedupe, duplicates removed, parked waits dropped)."""
    tokens = np.concatenate(toks) if toks else np.empty((0, 256), np.uint8)
    actions = np.concatenate(acts) if acts else np.empty(0, np.uint8)
    before, removed = len(actions), 0
    if settings["dedupe"] != "none":
        tokens, actions, removed = dedupe_pairs(tokens, actions, settings["dedupe"])
    tokens, actions, dropped = balance_waits(tokens, actions, settings.get("max_wait_fraction", 1.0), seed)
    return tokens, actions, before, removed, dropped


def build_shard(settings: dict, split: str, index: int) -> tuple[np.ndarray, np.ndarray, dict]:
    """All pairs of one shard (deterministic), plus its manifest statistics."""
    per = settings["seeds"]["instances_per_shard"]
    base = settings["seeds"]["train_base" if split == "train" else "val_base"]
    seed_start = base + index * per
    toks, acts = [], []
    stats = {"num_instances": 0, "num_solved": 0, "num_skipped": 0, "maze": 0, "random": 0,
             "expert_seconds": 0.0, "makespans": []}
    t0 = time.time()
    for seed in range(seed_start, seed_start + per):
        stats["num_instances"] += 1
        try:
            inst, kind, _ = instance_for_seed(settings, seed)
        except ValueError:  # e.g. a dense random map without room for every agent
            stats["num_skipped"] += 1
            continue
        sol = solve(inst.grid, inst.starts, inst.goals, seed=seed, **expert_options(settings))
        stats["expert_seconds"] += float(sol.runtime)
        if sol.status != "solved":
            continue
        stats["num_solved"] += 1
        stats[kind] += 1
        stats["makespans"].append(int(sol.makespan))
        try:
            t, a = expert_pairs(inst, np.asarray(sol.paths), settings["episode"]["max_steps"])
        except PlanError as e:  # a plan the simulator rejects: a bug somewhere; keep going, but say so
            stats["replay_errors"] = stats.get("replay_errors", 0) + 1
            stats.setdefault("first_replay_error", str(e))
            print(f"warning: seed {seed}: {e}", file=sys.stderr, flush=True)
            continue
        toks.append(t)
        acts.append(a)
    tokens, actions, before, removed, dropped = finish_pairs(toks, acts, settings, [seed_start, 0xBA1])
    ms = stats.pop("makespans")
    stats.update(seed_start=seed_start, seed_stop=seed_start + per, samples_before_dedupe=before,
                 duplicates_removed=removed, parked_waits_dropped=dropped, action_counts=np.bincount(actions, minlength=NUM_ACTIONS).tolist(),
                 mean_makespan=float(np.mean(ms)) if ms else None, seconds=time.time() - t0)
    return tokens, actions, stats


_WARM = {"done": False}


def warm_up(algorithm: str = "lacam*") -> None:
    """Compile the solver, simulator and tokenizer on a toy instance first: the first call
    compiles (seconds), and that time must not eat the first real instance's time limit."""
    if _WARM["done"]:
        return
    grid = np.zeros((4, 4), bool)
    inst = Instance(grid, np.array([[0, 0], [3, 3]]), np.array([[3, 3], [0, 0]]), name="warm-up")
    # a short limit: compilation happens before the search clock matters, and LaCAM* being
    # anytime would otherwise search the toy instance for the whole limit
    for algo in sorted({algorithm, "pibt"}):
        sol = solve(inst.grid, inst.starts, inst.goals, time_limit=0.05, seed=0, algorithm=algo)
        if sol.status == "solved":
            expert_pairs(inst, np.asarray(sol.paths), 8)
    _WARM["done"] = True


def shard_job(job, build=None):
    """Worker entry: build one shard with `build(settings, split, index)` (default: expert
    data from the start), write it, and return (split, its manifest entry)."""
    root, settings, split, index = job
    warm_up(settings["solver"]["algorithm"])
    tokens, actions, stats = (build or build_shard)(settings, split, index)
    entry = write_shard(Path(root), split, index, tokens, actions)
    entry.update(stats)
    return split, entry
