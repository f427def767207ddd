"""`mapf-gpt benchmark`: the POGEMA benchmark protocol (MAPF-GPT's evaluation) in-process.

Runs algorithms on the suites of training/benchmark_suites.py (random, mazes, warehouse,
cities tiles, puzzles; POGEMA's seeded instances, its episode lengths) and writes one CSV row
per episode to DIR/results.csv: suite, map, agents, seed, algorithm, weights (the checkpoint
id for a policy, empty otherwise), CSR, ISR, SoC, makespan (POGEMA's metrics, on_target
"nothing") and runtime (wall seconds of the episode; for LaCAM* / PIBT the planning time).
Rows are appended and flushed as episodes finish, so an interrupted run loses nothing, and a
rerun with the same DIR skips the rows it already has. The plots and the Markdown summary
(training/benchmark_views.py) are rewritten from the whole CSV at the end of every run.

Algorithms: `policy` (the weights of --weights, sampled actions re-seeded per episode as
MAPF-GPT's inference does; --greedy for argmax), `lacam*` (LaCAM* + LNS for
--lacam-time-limit seconds), `pibt`, `baseline` (shortest path and wait), and
`policy+naive` / `policy+cs-pibt`: the policy through a collision shield (mapf_gpt_core.shield). An expert's plan is
cut at the episode length and replayed through the simulator, so its CSR / ISR / SoC follow
the same conventions as the policy's.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mapf_gpt_core.config import add_options, option
from mapf_gpt_core.errors import MapfGptError, OptionError
from training.benchmark_suites import SUITES

DESCRIPTION = " ".join(__doc__.split("\n\n")[0].split()) + " " + " ".join(__doc__.split("\n\n")[1].split())

BASE_ALGORITHMS = ("policy", "lacam*", "pibt", "baseline")
# Shields over the policy's actions (`policy+NAME`): mapf_gpt_core.shield's, at their defaults
# (cs-pibt: its blend ranking), run by rollout(..., shield=NAME).
SHIELDS = ("naive", "cs-pibt")
COLUMNS = ("suite", "map", "agents", "seed", "algorithm", "weights", "CSR", "ISR", "SoC",
           "makespan", "runtime")
KEY_COLUMNS = COLUMNS[:6]
RESULTS_FILE = "results.csv"
SETTINGS_FILE = "settings.json"
EXPERT_SEED = 0


class BenchmarkError(MapfGptError, ValueError):
    """A request the benchmark cannot run (bad algorithm, agent list, settings mismatch)."""


@dataclass(frozen=True)
class AlgorithmSpec:
    """`name` as written (the CSV's algorithm column); `kind` one of BASE_ALGORITHMS;
    `shield` the shield's name for `policy+NAME`."""
    name: str
    kind: str
    shield: str | None = None


def parse_algorithm(name: str) -> AlgorithmSpec:
    name = name.strip()
    base, _, shield = name.partition("+")
    if base not in BASE_ALGORITHMS or (shield and base != "policy"):
        raise BenchmarkError(f"unknown algorithm {name!r}; choose from {', '.join(BASE_ALGORITHMS)}"
                             + "".join(f", policy+{s}" for s in SHIELDS))
    if shield and shield not in SHIELDS:
        known = ", ".join(SHIELDS) or "none yet"
        raise BenchmarkError(f"unknown shield {shield!r} in {name!r} (shields: {known})")
    return AlgorithmSpec(name, base, shield or None)


def parse_algorithms(text: str) -> list[AlgorithmSpec]:
    specs = [parse_algorithm(x) for x in text.split(",") if x.strip()]
    if not specs:
        raise BenchmarkError("--algorithms is empty")
    if len({s.name for s in specs}) != len(specs):
        raise BenchmarkError(f"--algorithms names an algorithm twice: {text!r}")
    return specs


def parse_agents(text: str | None) -> list[int] | None:
    if text is None:
        return None
    try:
        values = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise BenchmarkError(f"--agents must be comma-separated integers, got {text!r}") from None
    if not values or min(values) < 1:
        raise BenchmarkError(f"--agents must list positive integers, got {text!r}")
    return sorted(set(values))


@dataclass(frozen=True)
class Settings:
    """What every worker needs besides the task, and what a resumed DIR must agree on."""
    weights: str | None
    weights_id: str
    lacam_time_limit: float
    greedy: bool
    policy_seed: int
    threads: int

    def recorded(self) -> dict:
        """The fields that change results: a resumed run must use the same values."""
        return {"lacam_time_limit": self.lacam_time_limit, "greedy": self.greedy,
                "policy_seed": self.policy_seed}


@dataclass(frozen=True)
class Task:
    suite: str
    map: str
    agents: int
    seed: int
    algorithm: AlgorithmSpec
    max_steps: int

    def key(self, weights_id: str) -> tuple:
        w = weights_id if self.algorithm.kind == "policy" else ""
        return (self.suite, self.map, str(self.agents), str(self.seed), self.algorithm.name, w)


# ---------------------------------------------------------------------------------------------
# One episode per algorithm kind

def replay_plan(instance, paths, max_steps: int) -> dict:
    """POGEMA's metrics of a plan executed as an episode of `max_steps` (agents wait once the
    plan ends)."""
    from mapf_gpt_core.expert import paths_to_actions
    from mapf_gpt_core.simulator import Simulator

    sim = Simulator(instance.grid, instance.starts, instance.goals, max_episode_steps=max_steps,
                    keep_history=False)
    for a in paths_to_actions(np.asarray(paths)):
        if sim.done:
            break
        sim.step(a)
    wait = np.zeros(instance.num_agents, np.int64)
    while not sim.done:
        sim.step(wait)
    return sim.metrics()


def expert_episode(instance, algorithm: str, max_steps: int, time_limit: float) -> tuple[dict, float]:
    from mapf_gpt_core.expert import solve

    sol = solve(instance.grid, instance.starts, instance.goals, time_limit=time_limit,
                seed=EXPERT_SEED, algorithm=algorithm, max_steps=max_steps)
    return replay_plan(instance, sol.paths, max_steps), float(sol.runtime)


def baseline_episode(instance, max_steps: int) -> tuple[dict, float]:
    from mapf_gpt_core.baseline import ShortestPathPolicy
    from mapf_gpt_core.simulator import Simulator

    t0 = time.perf_counter()
    sim = Simulator(instance.grid, instance.starts, instance.goals, max_steps, keep_history=False)
    policy = ShortestPathPolicy(instance.grid, instance.goals)
    while not sim.done:
        sim.step(policy.act_from_positions(sim.positions))
    return sim.metrics(), time.perf_counter() - t0


def policy_episode(instance, policy, max_steps: int, shield: str | None = None) -> tuple[dict, float]:
    from mapf_gpt_core.rollout import rollout

    t0 = time.perf_counter()
    result = rollout(instance, policy, max_steps=max_steps, keep_trajectory=False, shield=shield)
    return result.metrics, time.perf_counter() - t0


def load_policy(settings):
    """The benchmarked policy on the CPU, as `settings` (weights, greedy, policy_seed,
    threads: the one-shot and the lifelong runners' settings alike) say."""
    import torch

    from mapf_gpt_core.policy import Policy

    torch.set_num_threads(settings.threads)
    return Policy(settings.weights, device="cpu", greedy=settings.greedy, seed=settings.policy_seed)


class EpisodeRunner:
    """Runs tasks in one process: the policy is loaded once, each kernel warmed up once (on a
    throwaway copy of the first episode) so no runtime includes compilation."""

    def __init__(self, settings: Settings):
        self.settings = settings
        self._policy = None
        self._warm: set[str] = set()

    def policy(self):
        if self._policy is None:
            self._policy = load_policy(self.settings)
        return self._policy

    def _episode(self, task: Task, instance, max_steps: int, time_limit: float) -> tuple[dict, float]:
        kind = task.algorithm.kind
        if kind == "policy":
            return policy_episode(instance, self.policy(), max_steps, task.algorithm.shield)
        if kind == "baseline":
            return baseline_episode(instance, max_steps)
        return expert_episode(instance, kind, max_steps, time_limit)

    def run(self, task: Task) -> dict:
        from training.benchmark_suites import InstanceKey, build_instance

        instance = build_instance(InstanceKey(task.suite, task.map, task.agents, task.seed))
        if task.algorithm.name not in self._warm:
            # twice: the first call compiles LaCAM's search and may spend its whole time limit
            # there, the second then reaches (and compiles) the restarts and LNS
            for _ in range(2 if task.algorithm.kind in ("lacam*", "pibt") else 1):
                self._episode(task, instance, min(task.max_steps, 8), 0.2)
            self._warm.add(task.algorithm.name)
        metrics, runtime = self._episode(task, instance, task.max_steps,
                                         self.settings.lacam_time_limit)
        weights = self.settings.weights_id if task.algorithm.kind == "policy" else ""
        return {"suite": task.suite, "map": task.map, "agents": task.agents, "seed": task.seed,
                "algorithm": task.algorithm.name, "weights": weights,
                "CSR": float(metrics["CSR"]), "ISR": round(float(metrics["ISR"]), 6),
                "SoC": int(metrics["SoC"]), "makespan": int(metrics["makespan"]),
                "runtime": round(runtime, 4)}


_WORKER: EpisodeRunner | None = None


def _init_worker(settings: Settings) -> None:
    global _WORKER
    _WORKER = EpisodeRunner(settings)


def _run_in_worker(task: Task) -> dict:
    return _WORKER.run(task)


# ---------------------------------------------------------------------------------------------
# Results file: append-only, resumable

def finished_keys(path: Path, columns: tuple = COLUMNS) -> set[tuple]:
    """Key columns of every complete row of a results file. A last line cut by an interrupt
    (no newline) is removed first, so appending continues on a clean line."""
    if not path.exists():
        return set()
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        keep = data.rfind(b"\n") + 1
        with open(path, "r+b") as f:
            f.truncate(keep)
        data = data[:keep]
    lines = data.decode().splitlines()
    if not lines:
        return set()
    reader = csv.DictReader(lines)
    if tuple(reader.fieldnames or ()) != tuple(columns):
        raise BenchmarkError(f"{path} has columns {reader.fieldnames}, expected {list(columns)}")
    return {tuple(row[c] for c in KEY_COLUMNS) for row in reader}


class ResultsWriter:
    """Appends rows to results.csv, header first when the file is new; flushed per row."""

    def __init__(self, path: Path, columns: tuple = COLUMNS):
        new = not path.exists() or path.stat().st_size == 0
        self._file = open(path, "a", newline="")
        self._writer = csv.DictWriter(self._file, fieldnames=columns, lineterminator="\n")
        if new:
            self._writer.writeheader()
            self._file.flush()

    def write(self, row: dict) -> None:
        self._writer.writerow(row)
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def check_settings(out: Path, settings: Settings) -> None:
    """Record the result-changing settings in a new DIR; refuse a resume that differs."""
    path = out / SETTINGS_FILE
    wanted = settings.recorded()
    if path.exists():
        old = json.loads(path.read_text())
        diff = {k: (old.get(k), v) for k, v in wanted.items() if old.get(k) != v}
        if diff:
            text = ", ".join(f"{k} was {a!r}, now {b!r}" for k, (a, b) in diff.items())
            raise BenchmarkError(f"{out} holds a run with other settings ({text}); use another --out")
        return
    path.write_text(json.dumps(wanted, indent=1) + "\n")


# ---------------------------------------------------------------------------------------------
# Planning the run

def plan_tasks(suites: list[str], agents: list[int] | None, instances: int | None,
               algorithms: list[AlgorithmSpec]) -> list[Task]:
    """Every (instance, algorithm) of the request, suite by suite and agent count by agent
    count. An agent count that some map of the request cannot hold is an error here, before
    anything runs."""
    from training.benchmark_suites import get_suite, instance_keys, load_maps, max_agents

    tasks = []
    for name in suites:
        suite = get_suite(name)
        maps = load_maps(name)
        for n in agents or suite.agents:
            keys = instance_keys(name, n, instances)
            for key in keys:
                room = max_agents(maps[key.map])
                if n > room:
                    raise BenchmarkError(f"suite {name}: map {key.map} holds at most {room} agents, "
                                         f"asked for {n}")
            tasks += [Task(name, k.map, n, k.seed, a, suite.max_steps) for k in keys for a in algorithms]
    return tasks


def run_tasks(tasks: list[Task], settings: Settings, writer: ResultsWriter, workers: int,
              progress: bool = True) -> int:
    """Run tasks (in this process for one worker, else in a spawn pool), writing each row as it
    finishes. Returns the number of rows written."""
    from tqdm import tqdm

    from training.workers import capped_workers

    workers = capped_workers(workers, len(tasks))
    done = 0
    # off a terminal (a log file) the bar is redrawn every 30 s, not every episode
    with tqdm(total=len(tasks), unit="episode", disable=not progress, file=sys.stderr,
              dynamic_ncols=True, smoothing=0.05,
              mininterval=0.5 if sys.stderr.isatty() else 30.0) as bar:
        if workers <= 1:
            runner = EpisodeRunner(settings)
            for task in tasks:
                writer.write(runner.run(task))
                done += 1
                bar.update(1)
            return done
        import multiprocessing

        ctx = multiprocessing.get_context("spawn")  # torch and Numba threads do not survive fork
        with ctx.Pool(workers, initializer=_init_worker, initargs=(settings,)) as pool:
            for row in pool.imap_unordered(_run_in_worker, tasks, chunksize=1):
                writer.write(row)
                done += 1
                bar.update(1)
    return done


# ---------------------------------------------------------------------------------------------
# Command line

def add_arguments(p: argparse.ArgumentParser) -> None:
    add_options(p, BenchmarkOptions)


@dataclass
class BenchmarkOptions:
    """`mapf-gpt benchmark`'s options."""

    suite: str = option(",".join(SUITES), f"comma-separated suites ({', '.join(SUITES)})")
    agents: str | None = option(None, "comma-separated agent counts for every chosen suite "
                                "(default: each suite's own)")
    instances: int | None = option(None, "per suite and agent count: the suite's first N instances "
                                   "(default: all)")
    lifelong: bool = option(False, "the published lifelong scenarios (on_target restart, "
                            "throughput); see training/benchmark_lifelong.py")
    algorithms: str | None = option(
        None, "comma-separated: policy, policy+naive, policy+cs-pibt, lacam*, pibt, baseline "
        f"(default {','.join(BASE_ALGORITHMS)}); with --lifelong: policy, policy+naive, "
        "policy+cs-pibt, pibt, search (default policy+cs-pibt,pibt,search)")
    weights: str | None = option(None, "checkpoint for `policy` (default: the shipped "
                                 "weights/default.pt)")
    lacam_time_limit: float = option(2.0, "LaCAM* seconds per instance")
    greedy: bool = option(False, "policy: argmax actions instead of sampling")
    policy_seed: int = option(0, "policy: seed of the action sampler (reset every episode)")
    workers: int = option(1, "parallel worker processes")
    threads: int = option(1, "torch CPU threads per worker")
    policy_batch: int = option(1, "--lifelong policy: episodes of one suite, agent count and "
                               "algorithm played side by side through batched forward passes "
                               "(a sampling policy's draws then depend on the batch)")
    shield_patience: int = option(0, "--lifelong policy+cs-pibt: the shield's stall rule (steps "
                                  "without progress before an agent's priority is redrawn; "
                                  "`mapf-gpt run --help`); 0: PIBT's priorities")
    planner_patience: int = option(0, "--lifelong pibt and search: the same stall rule over their "
                                   "PIBT priorities (mapf_gpt_core.expert.stall); 0: off")
    search_window: int = option(8, "--lifelong search: steps planned ahead every step")
    search_iterations: int = option(48, "--lifelong search: LNS rounds per step")
    search_neighbourhood: int = option(8, "--lifelong search: agents replanned together per LNS "
                                       "round")
    out: str | None = option(None, "output folder: results.csv, plots, summary.md (default "
                             "out/benchmark, with --lifelong out/benchmark-lifelong)")
    no_views: bool = option(False, "skip the plots and the summary")
    quiet: bool = option(False, "no progress bar")


def weights_and_id(path: str | None, needed: bool) -> tuple[str | None, str]:
    """The weights file (the shipped one by default) and its id, when a policy runs."""
    if not needed:
        return None, ""
    from mapf_gpt_core.checkpoint import read_checkpoint
    from mapf_gpt_core.policy import ID_LENGTH

    if path is None:
        from mapf_gpt_core.commands.options import DEFAULT_WEIGHTS
        path = str(DEFAULT_WEIGHTS)
    if not os.path.isfile(path):
        raise BenchmarkError(f"weights file {path} does not exist")
    return path, read_checkpoint(path).sha256[:ID_LENGTH]  # CheckpointError if unusable


def _settings(args, algorithms: list[AlgorithmSpec]) -> Settings:
    weights, weights_id = weights_and_id(args.weights, any(a.kind == "policy" for a in algorithms))
    return Settings(weights, weights_id, float(args.lacam_time_limit), bool(args.greedy),
                    int(args.policy_seed), int(args.threads))


def main(args: argparse.Namespace) -> int:
    from training.benchmark_suites import get_suite

    if getattr(args, "lifelong", False):  # training.benchmark_command sends it to benchmark_lifelong
        raise OptionError("--lifelong: run the lifelong protocol through `mapf-gpt benchmark` "
                          "(training.benchmark_command)")
    suites = [s.strip() for s in args.suite.split(",") if s.strip()]
    if not suites:
        raise BenchmarkError("--suite is empty")
    for s in suites:
        get_suite(s)
    agents = parse_agents(args.agents)
    algorithms = parse_algorithms(args.algorithms or ",".join(BASE_ALGORITHMS))
    if args.instances is not None and args.instances < 1:
        raise BenchmarkError("--instances must be >= 1")
    if args.workers < 1 or args.threads < 1:
        raise BenchmarkError("--workers and --threads must be >= 1")
    if not args.lacam_time_limit > 0:
        raise BenchmarkError("--lacam-time-limit must be positive")
    settings = _settings(args, algorithms)
    tasks = plan_tasks(suites, agents, args.instances, algorithms)
    out = Path(args.out or "out/benchmark")
    out.mkdir(parents=True, exist_ok=True)
    check_settings(out, settings)
    results = out / RESULTS_FILE
    finished = finished_keys(results)
    todo = [t for t in tasks if t.key(settings.weights_id) not in finished]
    print(f"{len(tasks)} episodes requested, {len(tasks) - len(todo)} already in {results}, "
          f"running {len(todo)} with {args.workers} worker(s)"
          + (f"; weights {settings.weights} (id {settings.weights_id})" if settings.weights else ""),
          flush=True)
    writer = ResultsWriter(results)
    t0 = time.perf_counter()
    try:
        run_tasks(todo, settings, writer, args.workers, progress=not args.quiet)
    finally:
        writer.close()
    print(f"finished in {time.perf_counter() - t0:.1f} s", flush=True)
    if not args.no_views:
        from training.benchmark_views import load_results, write_views

        written = write_views(load_results(results), out)
        print("wrote " + ", ".join(str(p) for p in written))
    return 0
