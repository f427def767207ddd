"""`mapf-gpt ddg`: active fine-tuning with Delta Data Generation (MAPF-GPT-DDG), and the DAgger and plain-data baselines.

One iteration: the current weights play fresh generated instances (batched in-process
rollouts); new expert data is collected from those episodes; the weights are fine-tuned on the
new data mixed 1:3 with the original dataset (a quarter of every batch); the result is
evaluated on the held-out set and becomes the next iteration's policy.

How the new data is chosen (--mode):
  ddg     every --stride steps of an episode a fast expert (LaCAM, first solution) solves the
          rest from the policy's state; the projected sum of costs J_t (the policy's cost so
          far plus the fast plan's) rises where the policy loses against the expert. At the
          window where it rises most, the accurate expert (LaCAM*) solves from the state before
          it and its next --horizon steps become training pairs. Episodes where the policy
          never loses (rise < --min-delta) add nothing.
  dagger  every --stride steps the accurate expert labels the policy's state: every agent's
          observation with the expert's first action there (DAgger: relabel visited states).
  plain   more expert data from fresh instances, solved from the start (the same number of
          instances): the baseline that shows what the policy's own states add.

The observations of ddg and dagger pairs carry the policy's action history (the tokenizer
replays the episode), so the model learns to leave the states its own mistakes lead to.
Every iteration's data is a dataset (manifest + shards) under OUT/iter_K/data, collected in
shards that resume after an interruption; fine-tuning resumes from OUT/iter_K/run/ckpt.pt.
"""
from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import signal
import sys
import time
from pathlib import Path

import numpy as np

from mapf_gpt_core.commands.outputs import check_outputs
from mapf_gpt_core.config import from_args
from mapf_gpt_core.constants import (DDG_ITERATION_SEEDS, DDG_MAX_INSTANCES, DDG_MAX_RUN_SEED, DDG_RUN_SEED_STRIDE,
                                     DDG_SEEDS)
from mapf_gpt_core.errors import MapfGptError, OptionError
from mapf_gpt_core.expert import PlanError, literature_costs, paths_to_actions, solve
from mapf_gpt_core.fileio import atomic_write_json
from mapf_gpt_core.rollout import rollout_many
from mapf_gpt_core.shield import ShieldConfig
from training.collection import Stopped, generate
from training.data_settings import settings_from_args
from training.ddg_config import MODES, DDGConfig
from training.evaluate import evaluate_model_quick
from training.expert_data import build_shard as expert_build_shard
from training.expert_data import (expert_options, expert_pairs, finish_pairs, instance_for_seed,
                                  replay_tokenizer, shard_job)
from training.ray_backend import CollectionAhead, CollectionBackend, RaySession, RayShardPool
from training.shards import NUM_ACTIONS
from training.train import export_weights, train
from training.train_config import TrainConfig

DESCRIPTION = " ".join(__doc__.split("\n\n")[0].split()) + " " + " ".join(__doc__.split("\n\n")[1].split())

# instance seeds of iteration k start at DDG_SEED_BASE + k * ITERATION_SEEDS: disjoint from the
# BC data and the held-out evaluation set (mapf_gpt_core.constants)
DDG_SEED_BASE = DDG_SEEDS.start
ITERATION_SEEDS = DDG_ITERATION_SEEDS
STATE = "state.json"


class RunStateError(MapfGptError, ValueError):
    """A DDG run folder that cannot go on as asked (other mode, corrupt state, nothing to learn)."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    DDGConfig.add_arguments(p)


# ----------------------------------------------------------------------------- settings

def collect_settings(args, weights: Path, iteration: int) -> dict:
    """Everything that decides one iteration's data (resume refuses other settings)."""
    from mapf_gpt_core.policy import Policy

    if args.mode not in MODES:
        raise OptionError(f"--mode must be one of {', '.join(MODES)}, got {args.mode!r}")
    if args.stride < 1 or args.horizon < 1 or args.instances < 1 or args.instances_per_shard < 1:
        raise OptionError("--stride, --horizon, --instances and --instances-per-shard must be >= 1")
    if not args.fast_time_limit > 0:
        raise OptionError(f"--fast-time-limit must be positive, got {args.fast_time_limit}")
    settings = settings_from_args(args)
    seeds = iteration_seeds(iteration, args.seed, args.instances, args.instances_per_shard)
    base = seeds.start
    settings["seeds"] = {"dataset_seed": args.seed, "iteration": iteration, "train_base": base,
                         "val_base": base + ITERATION_SEEDS // 2, "instances_per_shard": args.instances_per_shard}
    settings["ddg"] = {"mode": args.mode, "weights": str(weights),
                       "weights_id": Policy(str(weights), device="cpu").checkpoint_id,
                       "greedy": bool(args.greedy), "stride": args.stride, "horizon": args.horizon,
                       "min_delta": args.min_delta, "fast": {"algorithm": args.fast_algorithm,
                                                             "time_limit": args.fast_time_limit}}
    if getattr(args, "lifelong", False):  # absent otherwise: older runs still resume
        settings["ddg"]["lifelong"] = True
    shield = from_args(ShieldConfig, args)  # or OptionError
    if shield != ShieldConfig():  # absent otherwise, so runs from before shields still resume
        # the name alone where the rest is the default ranking, as runs before its options wrote
        named = shield == ShieldConfig(shield=shield.shield)
        settings["ddg"]["shield"] = shield.shield if named else dataclasses.asdict(shield)
    return settings


def iteration_seeds(iteration: int, run_seed: int, instances: int, per_shard: int) -> range:
    """The instance seeds of one iteration's train shards. OptionError where a run seed or the
    instance count would reach another run's or iteration's seeds."""
    if not 0 <= run_seed <= DDG_MAX_RUN_SEED:
        raise OptionError(f"--seed must be in 0..{DDG_MAX_RUN_SEED}, got {run_seed}")
    if iteration < 0:
        raise OptionError(f"iteration must be >= 0, got {iteration}")
    base = DDG_SEED_BASE + iteration * ITERATION_SEEDS + run_seed * DDG_RUN_SEED_STRIDE
    size = -(-instances // per_shard) * per_shard
    if size > DDG_MAX_INSTANCES:
        raise OptionError(f"--instances {instances} (in shards of {per_shard}) needs {size} seeds, "
                          f"more than the {DDG_MAX_INSTANCES} of one run's iteration")
    return range(base, base + size)


# ----------------------------------------------------------------------------- one episode

def projected_costs(instance, trajectory: np.ndarray, stride: int, fast: dict, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """J_t at t = 0, stride, 2*stride, ..., T: the sum of costs (last arrival times) of the
    episode if the policy played its first t steps and the fast expert the rest. NaN where the
    fast expert found no plan."""
    goals = instance.goals
    on_goal = (trajectory == goals[None]).all(-1)  # (T+1, N)
    last = len(trajectory) - 1
    ts = np.unique(np.r_[np.arange(0, last, stride), last])
    costs = np.full(len(ts), np.nan)
    for k, t in enumerate(ts):
        prefix = on_goal[:t + 1]
        if prefix[-1].all():
            costs[k] = literature_costs(prefix).sum()
            continue
        sol = solve(instance.grid, trajectory[t], goals, time_limit=fast["time_limit"],
                    seed=seed + int(t), algorithm=fast["algorithm"])
        if sol.status == "solved":
            plan_on_goal = (np.asarray(sol.paths) == goals[None]).all(-1)
            costs[k] = literature_costs(np.concatenate([prefix, plan_on_goal[1:]])).sum()
    return ts, costs


def worst_window(ts: np.ndarray, costs: np.ndarray) -> tuple[int, float]:
    """(t, rise): the checkpoint before the largest rise of J between consecutive checkpoints."""
    rise = np.diff(costs)
    if not len(rise) or np.isnan(rise).all():
        return -1, float("nan")
    k = int(np.nanargmax(rise))
    return int(ts[k]), float(rise[k])


def ddg_episode(instance, trajectory, actions, settings: dict, seed: int):
    """DDG pairs of one episode: (tokens, actions, info) or (None, None, info)."""
    d = settings["ddg"]
    ts, costs = projected_costs(instance, trajectory, d["stride"], d["fast"], seed)
    t, rise = worst_window(ts, costs)
    info = {"J0": float(costs[0]), "rise": rise, "t": t, "expert_s": 0.0}
    if t < 0 or not rise >= d["min_delta"]:
        return None, None, info
    sol = solve(instance.grid, trajectory[t], instance.goals, seed=seed, **expert_options(settings))
    info["expert_s"] = float(sol.runtime)
    if sol.status != "solved":
        return None, None, info
    tokens, acts = expert_pairs(instance, np.asarray(sol.paths), d["horizon"],
                                prefix=(trajectory[:t + 1], actions[:t]))
    return tokens, acts, info


def dagger_episode(instance, trajectory, actions, settings: dict, seed: int):
    """DAgger pairs of one episode: every agent's observation at every --stride-th state the
    policy visited (agents not all on goal), labelled with the accurate expert's first action."""
    d = settings["ddg"]
    goals = instance.goals
    tok = None
    toks, acts = [], []
    info = {"states": 0, "expert_s": 0.0}
    for t in range(0, len(actions), d["stride"]):
        if (trajectory[t] == goals).all():
            continue
        sol = solve(instance.grid, trajectory[t], goals, seed=seed + t, **expert_options(settings))
        info["expert_s"] += float(sol.runtime)
        if sol.status != "solved" or len(sol.paths) < 2:
            continue
        tok, last = replay_tokenizer(instance, (trajectory[:t + 1], actions[:t]), tok)
        toks.append(tok.update(trajectory[t], goals, last))
        acts.append(np.asarray(paths_to_actions(np.asarray(sol.paths)[:2])[0], np.uint8))
        info["states"] += 1
    if not toks:
        return None, None, info
    return np.concatenate(toks), np.concatenate(acts), info


# ----------------------------------------------------------------------------- one shard

_POLICY: dict = {}


def _policy(settings: dict):
    """The collecting policy, loaded once per worker process (one CPU thread: workers are processes)."""
    import torch

    from mapf_gpt_core.policy import Policy

    d = settings["ddg"]
    key = (d["weights"], d["weights_id"], d["greedy"])
    if key not in _POLICY:
        torch.set_num_threads(1)
        _POLICY.clear()
        pol = Policy(d["weights"], device="cpu", greedy=d["greedy"])
        if pol.checkpoint_id != d["weights_id"]:
            raise RunStateError(f"{d['weights']} changed since this iteration started "
                             f"(id {pol.checkpoint_id}, recorded {d['weights_id']})")
        _POLICY[key] = pol
    return _POLICY[key]


def _shield(recorded):
    """The collection shield of a manifest's settings: absent, a name, or ShieldConfig's fields."""
    return ShieldConfig(**recorded) if isinstance(recorded, dict) else recorded


def build_shard(settings: dict, split: str, index: int) -> tuple[np.ndarray, np.ndarray, dict]:
    """All pairs of one shard (deterministic for a greedy policy), plus its statistics."""
    d = settings["ddg"]
    if d["mode"] == "plain":
        return expert_build_shard(settings, split, index)
    per = settings["seeds"]["instances_per_shard"]
    seed_start = settings["seeds"]["train_base" if split == "train" else "val_base"] + index * per
    t0 = time.time()
    instances, seeds = [], []
    skipped = 0
    for seed in range(seed_start, seed_start + per):
        try:
            instances.append(instance_for_seed(settings, seed)[0])
            seeds.append(seed)
        except ValueError:
            skipped += 1
    lifelong = bool(d.get("lifelong"))
    if lifelong:
        from training import ddg_lifelong
        instances = [ddg_lifelong.lifelong_of(inst, seed) for inst, seed in zip(instances, seeds)]
    policy = _policy(settings)
    policy.reset(seed_start)
    results = rollout_many(instances, policy, settings["episode"]["max_steps"], keep_trajectory=True,
                           reset_policy=False, shield=_shield(d.get("shield")))  # keep the per-shard sampling seed
    episode_fn = ddg_episode if d["mode"] == "ddg" else dagger_episode
    toks, acts, infos = [], [], []
    for inst, seed, res in zip(instances, seeds, results):
        try:
            chosen = res.actions if res.policy_actions is None else res.policy_actions  # the history
            if lifelong:
                goals = ddg_lifelong.goals_per_step(inst, res.goal_changes, len(chosen))
                fn = ddg_lifelong.ddg_pairs if d["mode"] == "ddg" else ddg_lifelong.dagger_pairs
                t, a, info = fn(inst, res.trajectory, chosen, goals, settings, seed)
            else:
                t, a, info = episode_fn(inst, res.trajectory, chosen, settings, seed)
        except PlanError as e:  # an expert plan the simulator rejects: a bug; keep going, but say so
            print(f"warning: seed {seed}: {e}", file=sys.stderr, flush=True)
            t, a, info = None, None, {"error": str(e)}
        info.update(policy_CSR=float(res.metrics["CSR"]), policy_SoC=float(res.metrics["SoC"]))
        if lifelong:
            info["policy_throughput"] = float(res.metrics["avg_throughput"])
        infos.append(info)
        if t is not None:
            toks.append(t)
            acts.append(a)
    tokens, actions, before, removed, dropped = finish_pairs(toks, acts, settings, [seed_start, 0xDD6])
    rises = [i["rise"] for i in infos if np.isfinite(i.get("rise", np.nan))]
    stats = {"num_instances": per, "num_skipped": skipped, "num_episodes": len(instances),
             "num_solved": len(toks),  # episodes that gave pairs (the manifest's "solved" count)
             "policy_CSR": float(np.mean([i["policy_CSR"] for i in infos])) if infos else None,
             "policy_SoC": float(np.mean([i["policy_SoC"] for i in infos])) if infos else None,
             "mean_rise": float(np.mean(rises)) if rises else None,
             **({"policy_throughput": float(np.mean([i["policy_throughput"] for i in infos]))}
                if lifelong and infos else {}),
             "expert_seconds": float(sum(i.get("expert_s", 0.0) for i in infos)),
             "seed_start": seed_start, "seed_stop": seed_start + per, "samples_before_dedupe": before,
             "duplicates_removed": removed, "parked_waits_dropped": dropped,
             "action_counts": np.bincount(actions, minlength=NUM_ACTIONS).tolist(), "seconds": time.time() - t0}
    return tokens, actions, stats


def _work(job):
    """Worker entry: build and write one DDG / DAgger / plain shard."""
    return shard_job(job, build_shard)


def collect(root: Path, settings: dict, instances: int, workers: int = 1, progress: bool = True,
            pool=None) -> dict:
    """Collect (or resume collecting) one iteration's data; return its manifest. `pool`: run the
    shards there (training.ray_backend.RayShardPool(build_shard)) instead of `workers` processes."""
    shards = -(-instances // settings["seeds"]["instances_per_shard"])
    return generate(Path(root), settings, shards, 0, workers, progress, work=_work, pool=pool)


def collection_weights(start: Path, done: list[dict], iteration: int, lag: int) -> Path:
    """The weights that collect `iteration`'s data: those `lag` iterations before the latest
    (0: the synchronous loop; 1: --async-collect, which collects while the previous iteration
    fine-tunes); `start` before the first iteration's weights exist."""
    source = iteration - lag  # the iteration whose starting weights collect
    return Path(done[source - 1]["weights"]) if source >= 1 else Path(start)


# ----------------------------------------------------------------------------- the loop

def _train_config(args, iteration: int, data_dirs: list[Path], init: Path, run: Path):
    """One iteration's fine-tuning: the original data mixed with the new, from `init`, resumable."""
    return TrainConfig(
        data=args.data, mix_data=",".join(map(str, data_dirs)), mix_fraction=args.mix_fraction,
        init_from=str(init), out=str(run), max_steps=args.steps, batch_size=args.batch_size,
        lr=args.lr, min_lr=args.min_lr, warmup_steps=args.warmup_steps, seed=args.seed + iteration,
        eval_interval=max(args.steps // 4, 1), log_interval=50, resume="auto",
        threads=args.threads or None)


def _load_state(out: Path) -> dict:
    path = out / STATE
    if path.exists():
        try:
            return json.loads(path.read_text())
        except ValueError as e:
            raise RunStateError(f"{path} is corrupt ({e}); remove it to restart the loop") from None
    return {"iterations": []}


def run(args) -> dict:
    """The DDG loop (resumable: finished iterations are kept, an unfinished one continues), its
    collection in worker processes or on Ray (training.ray_backend), ahead with --async-collect."""
    backend = CollectionBackend.from_args(args)
    if getattr(args, "async_collect", False) and not backend.uses_ray:
        raise OptionError("--async-collect collects on Ray: add --backend ray (or --ray-address)")
    with RaySession(args.workers, backend.ray_address) if backend.uses_ray else contextlib.nullcontext():
        with CollectionAhead() as ahead:
            return _run(args, backend, ahead)


def _run(args, backend, ahead) -> dict:
    import torch

    from mapf_gpt_core.checkpoint import CheckpointError, load_checkpoint

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if not args.collect_only and not args.data:
        raise OptionError("--data (the original training data to mix in) is required unless --collect-only")
    if not Path(args.weights).exists():
        raise CheckpointError(f"weights {args.weights} do not exist")
    state = _load_state(out)
    if state.get("mode", args.mode) != args.mode:
        raise RunStateError(f"{out} is a --mode {state['mode']} run; use a new --out for --mode {args.mode}")
    state["mode"] = args.mode
    async_collect = bool(getattr(args, "async_collect", False))
    if state.get("async_collect", async_collect) != async_collect and state["iterations"]:
        raise RunStateError(f"{out} was collected {'with' if state['async_collect'] else 'without'} --async-collect "
                            "(which decides the weights that collect each iteration); use the same, or a new --out")
    state["async_collect"] = async_collect
    lag = 1 if async_collect else 0

    def pool():
        return RayShardPool(build_shard, stop=ahead.stop) if backend.uses_ray else None

    if args.threads:
        torch.set_num_threads(args.threads)
    done = state["iterations"]
    lifelong = bool(getattr(args, "lifelong", False))
    weights = Path(done[-1]["weights"]) if done else Path(args.weights)
    if not done and args.eval_instances and "start" not in state:
        base = evaluate_model_quick(load_checkpoint(str(weights)), "cpu", args.eval_instances,
                                    lifelong=lifelong)
        state["start"] = {"weights": str(weights), **base}
        print(f"ddg: start {weights}: " + "  ".join(f"{k} {v:.3f}" for k, v in base.items()), flush=True)
        atomic_write_json(out / STATE, state)
    iterations = 1 if args.collect_only else args.iterations
    for it in range(len(done), iterations):
        t0 = time.time()
        folder = out / f"iter_{it:02d}"
        collector = collection_weights(Path(args.weights), done, it, lag)
        settings = collect_settings(args, collector, it)
        if ahead.running(it):  # started while the previous iteration fine-tuned
            manifest = ahead.result(it)
        else:
            manifest = collect(folder / "data", settings, args.instances, args.workers, not args.no_progress, pool())
        counts = manifest["counts"]["train"]
        shards = manifest["splits"]["train"]["shards"]
        seen_key, label = (("policy_throughput", "throughput") if lifelong  # lifelong episodes never finish
                           else ("policy_CSR", "CSR"))
        seen = float(np.mean([s[seen_key] for s in shards if s.get(seen_key) is not None] or [np.nan]))
        note = "" if np.isnan(seen) else f" (policy {label} while collecting {seen:.3f})"
        print(f"ddg: iteration {it}: {counts['samples']:,} new pairs from {args.instances} instances{note}", flush=True)
        record = {"iteration": it, "data": str(folder / "data"), "samples": counts["samples"],
                  f"collect_{seen_key}": None if np.isnan(seen) else seen,
                  "collected_with": str(collector)}
        if args.collect_only:  # not a finished iteration: a later run fine-tunes on this data
            state["collected"] = record
            break
        data_dirs = [Path(r["data"]) for r in done if r.get("samples")] if args.all_iterations else []
        data_dirs.append(folder / "data")
        if counts["samples"] == 0:
            raise RunStateError(f"iteration {it} collected no pairs (the policy never lost by --min-delta "
                             f"{args.min_delta}); nothing to fine-tune on")
        if async_collect and it + 1 < iterations:  # the next iteration's data, while this one fine-tunes
            ahead.start(it + 1, collect, out / f"iter_{it + 1:02d}" / "data",
                        collect_settings(args, collection_weights(Path(args.weights), done, it + 1, lag), it + 1),
                        args.instances, progress=False, pool=pool())
        summary = train(_train_config(args, it, data_dirs, weights, folder / "run"))
        if summary["step"] < args.steps:  # stopped by a signal: the iteration is not done
            raise RunStateError(f"fine-tuning of iteration {it} stopped at step {summary['step']} of "
                             f"{args.steps}; run the same command again to resume it")
        new_weights = folder / "weights.pt"
        export_weights(folder / "run" / "ckpt.pt", new_weights)
        record.update(weights=str(new_weights), train_steps=summary["step"],
                      best_val_loss=summary["best_val_loss"], seconds=time.time() - t0)
        if args.eval_instances:
            record.update(evaluate_model_quick(load_checkpoint(str(new_weights)), "cpu", args.eval_instances,
                                               lifelong=lifelong))
        done.append(record)
        atomic_write_json(out / STATE, state)
        weights = new_weights
        export_weights(new_weights, out / "weights.pt")
        print(f"ddg: iteration {it} done in {record['seconds']:.0f} s: " +
              "  ".join(f"{k} {record[k]:.3f}" for k in record if k.startswith(("CSR", "ISR", "throughput"))),
              flush=True)
    atomic_write_json(out / STATE, state)
    scored = [r for r in done if "CSR_maze32" in r]
    if scored:
        best = max(scored, key=lambda r: selection_key(r, lifelong))
        export_weights(Path(best["weights"]), out / "best.pt")
        state["best"] = best["iteration"]
        atomic_write_json(out / STATE, state)
    return state


def selection_key(record: dict, lifelong: bool) -> tuple:
    """How best.pt is chosen among the iterations: CSR on the selection draw (ties: ISR); a
    lifelong run ranks by the same draw's lifelong throughput first."""
    one_shot = (record["CSR_maze32"] + record["CSR_random16"], record["ISR_maze32"] + record["ISR_random16"])
    if lifelong and "throughput_maze32" in record:
        return (record["throughput_maze32"] + record["throughput_random16"],) + one_shot
    return one_shot


def main(args: argparse.Namespace) -> int:
    check_outputs(folders={"--out": args.out})
    try:
        run(args)
    except Stopped:
        print(f"ddg: stopped by SIGTERM while collecting; the same command resumes {args.out}", file=sys.stderr)
        return 128 + signal.SIGTERM
    return 0


if __name__ == "__main__":
    from mapf_gpt_core.cli import run_main

    _parser = argparse.ArgumentParser(prog="python -m training.ddg", description=DESCRIPTION,
                                      formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_arguments(_parser)
    sys.exit(run_main(main, _parser.parse_args()))
