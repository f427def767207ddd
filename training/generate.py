"""`mapf-gpt generate`: expert (observation tokens, action) datasets labelled by LaCAM*.

Each instance is a generated maze (probability --maze-ratio, 0.9 by default, as MAPF-GPT's
mostly-maze training set) or random map. LaCAM* plans it; the plan is replayed through the
Simulator (which must execute every move: the plan is collision-free) and the Tokenizer, and
every agent's observation and expert action at every step becomes one pair.

A shard is a fixed, deterministic range of instance seeds, so a shard's content never depends
on the number of workers or on interruptions. Shards are written atomically and recorded in
manifest.json as they complete; re-running the same command skips completed shards (resume),
and raising --shards extends a dataset. The validation split uses a separate seed range.
"""
from __future__ import annotations

import argparse
import contextlib
import ctypes
import json
import math
import os
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np

from mapf_gpt_core.config import ConfigError
from mapf_gpt_core.constants import GENERATE_TRAIN_SEEDS, GENERATE_VAL_SEEDS
from training.data_settings import DataSettings

DESCRIPTION = __doc__.split("\n\n")[0] + " " + " ".join(__doc__.split("\n\n")[2].split())

# Instance seeds of the splits are disjoint ranges, distinct from evaluate's and ddg's
# (mapf_gpt_core.constants).
TRAIN_SEED_BASE = GENERATE_TRAIN_SEEDS.start
VAL_SEED_BASE = GENERATE_VAL_SEEDS.start


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="data/bc", help="dataset folder (created; an existing one is resumed)")
    p.add_argument("--shards", type=int, default=100, help="training shards wanted in total (completed ones are kept)")
    p.add_argument("--val-shards", type=int, default=4, help="validation shards wanted in total")
    p.add_argument("--instances-per-shard", type=int, default=50, help="instances (seeds) per shard")
    add_instance_arguments(p)
    p.add_argument("--seed", type=int, default=0, help="dataset seed: shifts every instance seed (train and val)")
    p.add_argument("--workers", type=int, default=max(1, min(2, os.cpu_count() or 1)),
                   help="worker processes (--backend ray: the CPUs of the local Ray it starts; the cluster's own with --ray-address)")
    from training.ray_backend import CollectionBackend
    CollectionBackend.add_arguments(p)
    p.add_argument("--no-progress", action="store_true", help="no tqdm progress bar")


def add_instance_arguments(p: argparse.ArgumentParser, defaults: dict | None = None) -> None:
    """Options that decide which instances are made and how the expert labels them (shared
    with `mapf-gpt ddg`): the fields of DataSettings."""
    DataSettings.add_arguments(p, defaults)


def settings_from_args(args) -> dict:
    """Everything that decides a shard's content (the manifest refuses to mix different settings)."""
    return DataSettings.from_args(args).manifest_settings(args.seed, args.instances_per_shard)


def split_seeds(settings: dict, split: str, shards: int) -> range:
    """The instance seeds of a split's first `shards` shards."""
    per = settings["seeds"]["instances_per_shard"]
    base = settings["seeds"]["train_base" if split == "train" else "val_base"]
    return range(base, base + shards * per)


def check_seed_ranges(settings: dict, shards: int, val_shards: int) -> None:
    """Refuse a dataset whose instance seeds would leave its split's range (and so could meet
    the other split's, or the held-out set's)."""
    for split, count, allowed in (("train", shards, GENERATE_TRAIN_SEEDS), ("val", val_shards, GENERATE_VAL_SEEDS)):
        seeds = split_seeds(settings, split, count)
        if len(seeds) and not (allowed.start <= seeds.start and seeds.stop <= allowed.stop):
            raise ConfigError(f"--seed {settings['seeds']['dataset_seed']} with {count} {split} shards of "
                              f"{settings['seeds']['instances_per_shard']} instances needs instance seeds "
                              f"{seeds.start}..{seeds.stop - 1}, outside the {split} range "
                              f"{allowed.start}..{allowed.stop - 1}")


# ----------------------------------------------------------------------------- one instance

def instance_for_seed(settings: dict, seed: int):
    """The (deterministic) instance of an instance seed: (Instance, kind, map spec)."""
    from mapf_gpt_core.instances import generate_instance
    from mapf_gpt_core.maps import load_map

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
    from mapf_gpt_core.expert import PlanError, paths_to_actions
    from mapf_gpt_core.simulator import Simulator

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


def replay_tokenizer(instance, prefix=None):
    """A Tokenizer reset for `instance` that has seen the episode `prefix` (positions (t+1, N, 2),
    intended actions (t, N)) up to, not including, its last state; returns it and the actions
    to pass with the next update (the history the next observation records)."""
    from mapf_gpt_core.tokenizer import Tokenizer

    tok = Tokenizer(instance.grid)
    tok.reset(instance.starts, instance.goals)
    last = np.full(instance.num_agents, -1, np.int64)
    if prefix is not None:
        positions, acts = prefix
        if len(positions) != len(acts) + 1:
            raise ValueError(f"prefix: {len(positions)} positions for {len(acts)} actions (want one more)")
        for t in range(len(acts)):
            tok.update(positions[t], instance.goals, last)
            last = np.asarray(acts[t], np.int64)
    return tok, last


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
    from training.pairs import balance_waits, dedupe_pairs

    tokens = np.concatenate(toks) if toks else np.empty((0, 256), np.uint8)
    actions = np.concatenate(acts) if acts else np.empty(0, np.uint8)
    before, removed = len(actions), 0
    if settings["dedupe"] != "none":
        tokens, actions, removed = dedupe_pairs(tokens, actions, settings["dedupe"])
    tokens, actions, dropped = balance_waits(tokens, actions, settings.get("max_wait_fraction", 1.0), seed)
    return tokens, actions, before, removed, dropped


def build_shard(settings: dict, split: str, index: int) -> tuple[np.ndarray, np.ndarray, dict]:
    """All pairs of one shard (deterministic), plus its manifest statistics."""
    from mapf_gpt_core.expert import PlanError, solve

    from training.shards import NUM_ACTIONS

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
    from mapf_gpt_core.expert import solve
    from mapf_gpt_core.instances import Instance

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
    from training.shards import write_shard

    root, settings, split, index = job
    warm_up(settings["solver"]["algorithm"])
    tokens, actions, stats = (build or build_shard)(settings, split, index)
    entry = write_shard(Path(root), split, index, tokens, actions)
    entry.update(stats)
    return split, entry


_work = shard_job


# ----------------------------------------------------------------------------- the driver

def generate(root: Path, settings: dict, shards: int, val_shards: int, workers: int = 1,
             progress: bool = True, work=None, pool=None) -> dict:
    """Create or resume a dataset; return the final manifest. `work(job) -> (split, entry)`
    builds and writes one shard (default: expert data; training.ddg passes its own), run in
    `workers` processes; or `pool(jobs)` yields (split, entry) for the jobs as they finish
    (training.ray_backend.RayShardPool: Ray tasks), and `work` and `workers` are not used."""
    work = work or _work
    from mapf_gpt_core.fileio import atomic_write_json
    from training.shards import MANIFEST, DatasetError, empty_manifest, find_bad_shards, read_manifest, update_counts

    root = Path(root)
    remove_temporaries(root)
    if (root / MANIFEST).exists():
        manifest = read_manifest(root)
        if manifest["settings"] != settings:
            diff = {k: (manifest["settings"].get(k), settings.get(k)) for k in settings
                    if manifest["settings"].get(k) != settings.get(k)}
            raise DatasetError(f"{root} was generated with other settings {json.dumps(diff)}; "
                               "use the same options to resume, or a new --out")
    else:
        root.mkdir(parents=True, exist_ok=True)
        manifest = empty_manifest(settings)
    done = {}
    for split in ("train", "val"):
        entries = manifest["splits"][split]["shards"]
        bad = find_bad_shards(root, entries)  # vanished or corrupt shards are rebuilt
        for entry, reason in bad:
            print(f"warning: {root}: {reason}; rebuilding it", file=sys.stderr, flush=True)
        bad_indices = {entry["index"] for entry, _ in bad}
        done[split] = {s["index"] for s in entries if s["index"] not in bad_indices}
    for split in ("train", "val"):  # drop the manifest entries of shards to rebuild
        manifest["splits"][split]["shards"] = [s for s in manifest["splits"][split]["shards"] if s["index"] in done[split]]
    jobs = [(str(root), settings, split, i) for split, count in (("val", val_shards), ("train", shards))
            for i in range(count) if i not in done[split]]
    atomic_write_json(root / MANIFEST, update_counts(manifest))
    if not jobs:
        return manifest

    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(jobs), unit="shard", desc=f"generate {root.name}", dynamic_ncols=True)
    t0 = time.time()
    new_samples = 0

    def record(split, entry):
        nonlocal new_samples
        manifest["splits"][split]["shards"].append(entry)
        manifest["splits"][split]["shards"].sort(key=lambda s: s["index"])
        atomic_write_json(root / MANIFEST, update_counts(manifest))
        new_samples += entry["num_samples"]
        if bar is not None:
            bar.update(1)
            bar.set_postfix(samples=new_samples, samples_per_s=f"{new_samples / max(time.time() - t0, 1e-9):.0f}")

    from training.workers import capped_workers

    workers = capped_workers(workers, len(jobs)) if pool is None else workers
    try:
        with _stop_on_sigterm():
            if pool is not None:
                for split, entry in pool(jobs):
                    record(split, entry)
            elif workers <= 1:
                for job in jobs:
                    record(*work(job))
            else:
                import multiprocessing as mp
                ctx = mp.get_context("spawn")  # no inherited threads (tqdm, numba) in the workers
                # leaving the block (a signal, an error) terminates the workers at once
                with ctx.Pool(workers, initializer=_die_with, initargs=(os.getpid(),)) as pool:
                    for split, entry in pool.imap_unordered(work, jobs):
                        record(split, entry)
    finally:
        if bar is not None:
            bar.close()
        remove_temporaries(root)  # of shards whose writer was stopped mid-write
    return manifest


class Stopped(Exception):
    """SIGTERM reached `generate`: completed shards are in the manifest, the rest resume."""


@contextlib.contextmanager
def _stop_on_sigterm():
    """SIGTERM raises Stopped in the main thread, so that the worker pool is torn down and
    the caller reports it (the default action would leave the workers running)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def stop(signum, frame):
        raise Stopped("stopped by SIGTERM")

    old = signal.signal(signal.SIGTERM, stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def _die_with(parent: int) -> None:
    """Pool worker start-up: die with the main process even when it is killed (SIGKILL gives
    it no chance to stop us), so that no worker writes a shard the manifest never lists."""
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG
    if os.getppid() != parent:  # the main process died before the line above
        os._exit(1)


def remove_temporaries(root: Path) -> None:
    """Remove the temporary files that a stopped shard writer left (fileio.atomic_write names
    them .NAME.RANDOM.tmp beside NAME)."""
    for split in ("train", "val"):
        for tmp in (Path(root) / split).glob(".shard_*.tmp"):
            tmp.unlink(missing_ok=True)


def main(args: argparse.Namespace) -> int:
    from mapf_gpt_core.commands.outputs import check_outputs
    from mapf_gpt_core.fileio import OutputError

    from training.shards import DatasetError

    if status := check_outputs(folders={"--out": args.out}):
        return status
    try:
        settings = settings_from_args(args)
        if args.shards < 0 or args.val_shards < 0 or args.workers < 1:
            raise ConfigError("--shards/--val-shards must be >= 0 and --workers >= 1")
        check_seed_ranges(settings, args.shards, args.val_shards)
        t0 = time.time()
        from training.ray_backend import CollectionBackend, RaySession, RayShardPool
        backend = CollectionBackend.from_args(args)
        with RaySession(args.workers, backend.ray_address) if backend.uses_ray else contextlib.nullcontext():
            manifest = generate(Path(args.out), settings, args.shards, args.val_shards, args.workers,
                                progress=not args.no_progress, pool=RayShardPool() if backend.uses_ray else None)
    except (DatasetError, ConfigError, OutputError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except Stopped:
        print(f"generate: stopped by SIGTERM; the shards completed so far are in {Path(args.out) / 'manifest.json'}, "
              "the same command resumes", file=sys.stderr)
        return 128 + signal.SIGTERM
    c = manifest["counts"]
    dt = time.time() - t0
    print(f"{args.out}: train {c['train']['samples']:,} samples in {c['train']['shards']} shards "
          f"({c['train']['solved']}/{c['train']['instances']} instances solved), "
          f"val {c['val']['samples']:,} samples; {dt:.1f} s this run")
    return 0


if __name__ == "__main__":
    _parser = argparse.ArgumentParser(prog="python -m training.generate", description=DESCRIPTION,
                                      formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_arguments(_parser)
    sys.exit(main(_parser.parse_args()))
