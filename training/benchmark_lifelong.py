"""`mapf-gpt benchmark --lifelong`: the POGEMA benchmark's published lifelong MAPF scenarios.

The scenarios are the POGEMA benchmark's own (benchmarks/maps/pogema/lmapf/NN-suite-lmapf.yaml):
per suite a list of scenarios, each one map, 64 or more starts (`agents_xy`) and one goal
sequence per start (`targets_xy`). An instance with n agents takes the first n starts and
sequences of a scenario; the episode follows POGEMA 1.4's lifelong rules (`on_target:
restart`, soft collisions; mapf_gpt_core.lifelong) for the suite's `max_episode_steps` (256;
128 for mazes, as the published files say), and its score is `avg_throughput`, goals reached
per step.

| suite | scenarios | agents | steps |
| --- | --- | --- | --- |
| random | 128 maps | 8, 16, 24, 32, 48, 64 | 256 |
| mazes | 128 maps | 8, 16, 24, 32, 48, 64 | 128 |
| warehouse | wfi_warehouse, seeds 0..127 | 32, 64, 96, 128, 160, 192 | 256 |
| cities | 128 cities tiles | 64, 128, 192, 256 | 256 |
| puzzles | 16 maps x seeds 0..9 | 2, 3, 4 | 256 |

Scenarios are ordered seed-major (every map with seed 0 in the file's map order, then seed
1, ...), so "the first N" of a suite covers as many maps as it can, as in the one-shot protocol.

Algorithms: `policy` (the weights, sampled actions re-seeded per episode), `policy+naive` /
`policy+cs-pibt` (through a collision shield), `pibt` (lifelong PIBT) and `search` (windowed
PIBT + LNS; mapf_gpt_core.expert.lifelong_search documents the method, --search-* its
settings). One CSV row per episode in DIR/results.csv: the one-shot columns (suite, map,
agents, seed, algorithm, weights, CSR, ISR, SoC, makespan, runtime: wall seconds of the
episode, planning or policy included) and `throughput`. Rows are appended and flushed as
episodes finish; a rerun with the same DIR skips the rows it has. The plots and the summary
(training/benchmark_lifelong_views.py) compare with the published per-episode results
(benchmarks/published/lmapf/) on the same instances.
"""
from __future__ import annotations

import functools
import json
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mapf_gpt_core.errors import MapfGptError
from mapf_gpt_core.shield import ShieldConfig

ROOT = Path(__file__).resolve().parent.parent
SCENARIOS_DIR = ROOT / "benchmarks" / "maps" / "pogema" / "lmapf"
PUBLISHED_DIR = ROOT / "benchmarks" / "published" / "lmapf"

ALGORITHMS = ("policy", "policy+naive", "policy+cs-pibt", "pibt", "search")
DEFAULT_ALGORITHMS = "policy+cs-pibt,pibt,search"
COLUMNS = ("suite", "map", "agents", "seed", "algorithm", "weights", "CSR", "ISR", "SoC",
           "makespan", "runtime", "throughput")


@dataclass(frozen=True)
class LifelongSuite:
    name: str
    file: str           # scenarios file in SCENARIOS_DIR
    published: str      # folder of PUBLISHED_DIR
    maps_suite: str     # training.benchmark_suites suite whose map file holds the maps


LIFELONG_SUITES: dict[str, LifelongSuite] = {s.name: s for s in (
    LifelongSuite("random", "01-random-lmapf.yaml", "01-random", "random"),
    LifelongSuite("mazes", "02-mazes-lmapf.yaml", "02-mazes", "mazes"),
    LifelongSuite("warehouse", "03-warehouse-lmapf.yaml", "03-warehouse", "warehouse"),
    LifelongSuite("cities", "04-movingai-lmapf.yaml", "04-movingai", "cities"),
    LifelongSuite("puzzles", "05-puzzles-lmapf.yaml", "05-puzzles", "puzzles"),
)}


DEFAULT_OUT = "out/benchmark-lifelong"


class LifelongBenchmarkError(MapfGptError, ValueError):
    """A lifelong benchmark request that cannot run (suite, agents, algorithm, files)."""


@dataclass(frozen=True)
class Scenario:
    map: str
    seed: int
    starts: np.ndarray      # (M, 2) (row, col)
    targets: tuple          # M goal sequences, each (L, 2)


@dataclass(frozen=True)
class SuiteData:
    agents: tuple[int, ...]
    max_steps: int
    scenarios: tuple[Scenario, ...]   # seed-major order


def get_lifelong_suite(name: str) -> LifelongSuite:
    try:
        return LIFELONG_SUITES[name]
    except KeyError:
        raise LifelongBenchmarkError(f"unknown suite {name!r}; choose from "
                                     f"{', '.join(LIFELONG_SUITES)}") from None


def _grid_values(value) -> list:
    if isinstance(value, dict) and "grid_search" in value:
        return list(value["grid_search"])
    return [value]


CACHE_ENV = "MAPF_GPT_LMAPF_CACHE"  # folder for parsed scenario files (the run's --out sets it)


def _cache_path(cache_dir, path: Path, digest: str) -> Path | None:
    return None if not cache_dir else Path(cache_dir) / f".{path.stem}-{digest[:16]}.npz"


def _save_cache(target: Path, data: SuiteData) -> None:
    """The parsed scenarios as flat arrays (the YAML takes tens of seconds to parse)."""
    sc = data.scenarios
    lens = np.array([len(t) for s in sc for t in s.targets], dtype=np.int64)
    tmp = target.with_name(target.name + ".tmp.npz")
    np.savez(tmp, agents=np.array(data.agents), max_steps=np.array(data.max_steps),
             maps=np.array([s.map for s in sc]), seeds=np.array([s.seed for s in sc]),
             counts=np.array([len(s.starts) for s in sc]),
             starts=np.concatenate([s.starts for s in sc]), lens=lens,
             targets=np.concatenate([t for s in sc for t in s.targets]))
    tmp.replace(target)


def _load_cache(target: Path) -> SuiteData:
    z = np.load(target)
    counts, lens, starts, targets = z["counts"], z["lens"], z["starts"], z["targets"]
    a_off = np.concatenate([[0], np.cumsum(counts)])
    t_off = np.concatenate([[0], np.cumsum(lens)])
    scenarios = []
    for k, (m, seed) in enumerate(zip(z["maps"], z["seeds"])):
        ids = range(a_off[k], a_off[k + 1])
        scenarios.append(Scenario(str(m), int(seed), starts[a_off[k]:a_off[k + 1]],
                                  tuple(targets[t_off[i]:t_off[i + 1]] for i in ids)))
    return SuiteData(tuple(int(a) for a in z["agents"]), int(z["max_steps"]), tuple(scenarios))


def load_suite(name: str, scenarios_dir: str | None = None) -> SuiteData:
    """A suite's agent counts, episode length and scenarios from its published YAML file
    (parsed once per process; with $MAPF_GPT_LMAPF_CACHE set, once per file content: the
    parsed arrays are kept there, keyed by the file's SHA-256)."""
    return _load_suite(name, scenarios_dir, os.environ.get(CACHE_ENV) or None)


@functools.lru_cache(maxsize=None)
def _load_suite(name: str, scenarios_dir: str | None, cache_dir: str | None) -> SuiteData:
    import hashlib

    import yaml

    suite = get_lifelong_suite(name)
    path = Path(scenarios_dir or SCENARIOS_DIR) / suite.file
    try:
        raw_bytes = path.read_bytes()
    except OSError as e:
        raise LifelongBenchmarkError(f"cannot read the {name} scenarios {path}: {e.strerror}") from None
    cached = _cache_path(cache_dir, path, hashlib.sha256(raw_bytes).hexdigest())
    if cached is not None and cached.exists():
        try:
            return _load_cache(cached)
        except (OSError, ValueError, KeyError):
            pass  # unreadable: parse again and rewrite it
    data = _parse_suite(path, raw_bytes.decode())
    if cached is not None:
        try:
            cached.parent.mkdir(parents=True, exist_ok=True)
            _save_cache(cached, data)
        except OSError:
            pass  # a cache that cannot be written only costs time
    return data


def _parse_suite(path: Path, text: str) -> SuiteData:
    import yaml

    loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
    data = yaml.load(text, Loader=loader)
    try:
        env = data["environment"]
        agents = tuple(int(a) for a in _grid_values(env["num_agents"]))
        steps = int(env["max_episode_steps"])
        if env.get("on_target") != "restart":
            raise LifelongBenchmarkError(f"{path}: on_target is {env.get('on_target')!r}, not restart")
        map_order = [str(m) for m in _grid_values(env["map_name"])]
        raw = data["scenarios"]
        scenarios = []
        for key, sc in raw.items():
            starts = np.asarray(sc["agents_xy"], dtype=np.int64).reshape(-1, 2)
            targets = tuple(np.asarray(t, dtype=np.int64).reshape(-1, 2) for t in sc["targets_xy"])
            if len(targets) != len(starts):
                raise LifelongBenchmarkError(f"{path}: {key} has {len(starts)} starts but "
                                             f"{len(targets)} goal sequences")
            scenarios.append(Scenario(str(sc["map_name"]), int(sc["seed"]), starts, targets))
    except (KeyError, TypeError) as e:
        raise LifelongBenchmarkError(f"{path}: not a POGEMA lifelong scenario file ({e!r})") from None
    rank = {m: i for i, m in enumerate(map_order)}
    scenarios.sort(key=lambda s: (s.seed, rank.get(s.map, len(rank)), s.map))
    return SuiteData(agents, steps, tuple(scenarios))


def build_instance(suite_name: str, scenario: Scenario, agents: int):
    """The LifelongInstance of a scenario's first `agents` starts and goal sequences."""
    from mapf_gpt_core.lifelong import GoalSequences, LifelongInstance
    from training.benchmark_suites import load_maps

    suite = get_lifelong_suite(suite_name)
    maps = load_maps(suite.maps_suite)
    if scenario.map not in maps:
        raise LifelongBenchmarkError(f"suite {suite_name}: map {scenario.map} is not in the map set")
    if agents > len(scenario.starts):
        raise LifelongBenchmarkError(f"suite {suite_name}: scenario of {scenario.map} seed "
                                     f"{scenario.seed} has {len(scenario.starts)} agents, asked for {agents}")
    return LifelongInstance(maps[scenario.map].grid, scenario.starts[:agents], None,
                            GoalSequences(scenario.targets[:agents]),
                            name=f"{scenario.map}#{scenario.seed}")


# ---------------------------------------------------------------------------------------------
# Episodes

@dataclass(frozen=True)
class LifelongSettings:
    """What every worker needs; `recorded()` is what a resumed DIR must agree on."""
    weights: str | None
    weights_id: str
    greedy: bool
    policy_seed: int
    threads: int
    search_window: int = 8
    search_iterations: int = 48
    search_neighbourhood: int = 8
    policy_batch: int = 1
    shield_patience: int = 0
    planner_patience: int = 0

    def recorded(self) -> dict:
        extra = {"policy_batch": self.policy_batch} if self.policy_batch > 1 else {}
        if self.shield_patience:
            extra["shield_patience"] = self.shield_patience
        if self.planner_patience:
            extra["planner_patience"] = self.planner_patience
        return {"lifelong": True, "greedy": self.greedy, "policy_seed": self.policy_seed,
                "search_window": self.search_window, "search_iterations": self.search_iterations,
                "search_neighbourhood": self.search_neighbourhood, **extra}

    def search_config(self):
        from mapf_gpt_core.expert.lifelong_search import SearchConfig
        return SearchConfig(self.search_window, self.search_iterations, self.search_neighbourhood,
                            patience=self.planner_patience)


@dataclass(frozen=True)
class LifelongTask:
    suite: str
    index: int        # scenario index in the suite's seed-major order
    map: str
    agents: int
    seed: int
    algorithm: str
    max_steps: int

    def key(self, weights_id: str) -> tuple:
        w = weights_id if self.algorithm.startswith("policy") else ""
        return (self.suite, self.map, str(self.agents), str(self.seed), self.algorithm, w)


def planner_episode(instance, planner, max_steps: int) -> dict:
    """Drive a LifelongSimulator with a planner's `step(positions, goals) -> actions`."""
    from mapf_gpt_core.lifelong import LifelongSimulator

    sim = LifelongSimulator(instance, max_steps, keep_history=False)
    while not sim.done:
        sim.step(planner.step(sim.positions, sim.goals))
    return sim.metrics()


def make_planner(algorithm: str, grid, settings: LifelongSettings):
    from mapf_gpt_core.expert.lifelong_search import LifelongPIBT, WindowedSearch

    if algorithm == "pibt":
        return LifelongPIBT(grid, seed=0, patience=settings.planner_patience)
    if algorithm == "search":
        return WindowedSearch(grid, settings.search_config())
    raise LifelongBenchmarkError(f"{algorithm!r} is not a planner")


class LifelongRunner:
    """Runs tasks in one process; the policy loaded once, each kernel compiled before timing."""

    def __init__(self, settings: LifelongSettings):
        self.settings = settings
        self._policy = None
        self._warm: set[str] = set()

    def policy(self):
        if self._policy is None:
            from training.benchmark import load_policy

            self._policy = load_policy(self.settings)
        return self._policy

    def _episodes(self, algorithm: str, instances: list, max_steps: int) -> list[dict]:
        if algorithm.startswith("policy"):
            from mapf_gpt_core.rollout import rollout, rollout_many

            shield = algorithm.partition("+")[2] or None
            if shield == "cs-pibt":
                shield = ShieldConfig(shield, shield_patience=self.settings.shield_patience)
            if len(instances) == 1:
                return [rollout(instances[0], self.policy(), max_steps=max_steps, keep_trajectory=False,
                                shield=shield).metrics]
            return [r.metrics for r in rollout_many(instances, self.policy(), max_steps,
                                                    keep_trajectory=False, shield=shield)]
        return [planner_episode(inst, make_planner(algorithm, inst.grid, self.settings), max_steps)
                for inst in instances]

    def run(self, tasks: list[LifelongTask]) -> list[dict]:
        """The rows of tasks of one algorithm played side by side (a policy's episodes share
        its batched forward passes; each row's runtime is the group's wall time / its size)."""
        first = tasks[0]
        instances = [build_instance(t.suite, load_suite(t.suite).scenarios[t.index], t.agents)
                     for t in tasks]
        if first.algorithm not in self._warm:
            self._episodes(first.algorithm, instances[:1], min(first.max_steps, 4))
            self._warm.add(first.algorithm)
        t0 = time.perf_counter()
        metrics = self._episodes(first.algorithm, instances, first.max_steps)
        runtime = (time.perf_counter() - t0) / len(tasks)
        weights = self.settings.weights_id if first.algorithm.startswith("policy") else ""
        return [{"suite": t.suite, "map": t.map, "agents": t.agents, "seed": t.seed,
                 "algorithm": t.algorithm, "weights": weights, "CSR": float(m["CSR"]),
                 "ISR": round(float(m["ISR"]), 6), "SoC": int(m["SoC"]),
                 "makespan": int(m["makespan"]), "runtime": round(runtime, 4),
                 "throughput": round(float(m["avg_throughput"]), 6)}
                for t, m in zip(tasks, metrics)]


def group_tasks(tasks: list[LifelongTask], policy_batch: int) -> list[list[LifelongTask]]:
    """Policy tasks of one suite, agent count and algorithm in groups of up to `policy_batch`
    (played side by side), in the order of their first task; every other task alone."""
    groups: list[list[LifelongTask]] = []
    open_group: dict[tuple, list[LifelongTask]] = {}
    for t in tasks:
        key = (t.suite, t.agents, t.algorithm)
        group = open_group.get(key)
        if t.algorithm.startswith("policy") and group is not None and len(group) < policy_batch:
            group.append(t)
            continue
        groups.append([t])
        if t.algorithm.startswith("policy"):
            open_group[key] = groups[-1]
    return groups


_WORKER: LifelongRunner | None = None


def _init_worker(settings: LifelongSettings) -> None:
    global _WORKER
    _WORKER = LifelongRunner(settings)


def _run_in_worker(group: list[LifelongTask]) -> list[dict]:
    return _WORKER.run(group)


def plan_tasks(suites: list[str], agents: list[int] | None, instances: int | None,
               algorithms: list[str]) -> list[LifelongTask]:
    """Every (scenario, agents, algorithm) of the request; an agent count above what a
    scenario holds is an error before anything runs."""
    tasks = []
    for name in suites:
        data = load_suite(name)
        counts = agents or list(data.agents)
        chosen = list(enumerate(data.scenarios))[:instances]
        for n in counts:
            for idx, sc in chosen:
                if n > len(sc.starts):
                    raise LifelongBenchmarkError(f"suite {name}: the scenario of {sc.map} seed "
                                                 f"{sc.seed} holds {len(sc.starts)} agents, asked for {n}")
            tasks += [LifelongTask(name, idx, sc.map, n, sc.seed, a, data.max_steps)
                      for idx, sc in chosen for a in algorithms]
    return tasks


def parse_algorithms(text: str) -> list[str]:
    names = [x.strip() for x in text.split(",") if x.strip()]
    if not names:
        raise LifelongBenchmarkError("--algorithms is empty")
    for n in names:
        if n not in ALGORITHMS:
            raise LifelongBenchmarkError(f"unknown lifelong algorithm {n!r}; choose from "
                                         f"{', '.join(ALGORITHMS)}")
    if len(set(names)) != len(names):
        raise LifelongBenchmarkError(f"--algorithms names an algorithm twice: {text!r}")
    return names


def run_tasks(tasks, settings: LifelongSettings, writer, workers: int, progress: bool = True) -> int:
    from tqdm import tqdm

    done = 0
    groups = group_tasks(tasks, settings.policy_batch)
    with tqdm(total=len(tasks), unit="episode", disable=not progress, file=sys.stderr,
              dynamic_ncols=True, smoothing=0.05,
              mininterval=0.5 if sys.stderr.isatty() else 30.0) as bar:
        if workers <= 1:
            runner = LifelongRunner(settings)
            rows_of = map(runner.run, groups)
        else:
            import multiprocessing

            pool = multiprocessing.get_context("spawn").Pool(workers, initializer=_init_worker,
                                                             initargs=(settings,))
            rows_of = pool.imap_unordered(_run_in_worker, groups, chunksize=1)
        try:
            for rows in rows_of:
                for row in rows:
                    writer.write(row)
                done += len(rows)
                bar.update(len(rows))
        finally:
            if workers > 1:
                pool.terminate()
    return done


def main(args) -> int:
    """`mapf-gpt benchmark --lifelong` (the options of training.benchmark.add_arguments)."""
    from training.benchmark import ResultsWriter, check_settings, finished_keys, parse_agents, weights_and_id

    suites = [s.strip() for s in args.suite.split(",") if s.strip()]
    if not suites:
        raise LifelongBenchmarkError("--suite is empty")
    for s in suites:
        get_lifelong_suite(s)
    agents = parse_agents(args.agents)
    algorithms = parse_algorithms(args.algorithms or DEFAULT_ALGORITHMS)
    if args.instances is not None and args.instances < 1:
        raise LifelongBenchmarkError("--instances must be >= 1")
    if args.workers < 1 or args.threads < 1 or args.policy_batch < 1:
        raise LifelongBenchmarkError("--workers, --threads and --policy-batch must be >= 1")
    weights, weights_id = weights_and_id(args.weights, any(a.startswith("policy") for a in algorithms))
    settings = LifelongSettings(weights, weights_id, bool(args.greedy), int(args.policy_seed),
                                int(args.threads), int(args.search_window),
                                int(args.search_iterations), int(args.search_neighbourhood),
                                int(args.policy_batch), int(args.shield_patience),
                                int(args.planner_patience))
    settings.search_config()  # SearchError on bad settings
    ShieldConfig("cs-pibt", shield_patience=settings.shield_patience)  # OptionError on a bad one
    out = Path(args.out or DEFAULT_OUT)
    out.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault(CACHE_ENV, str(out.resolve()))  # inherited by the workers
    tasks = plan_tasks(suites, agents, args.instances, algorithms)
    check_settings(out, settings)
    results = out / "results.csv"
    finished = finished_keys(results, COLUMNS)
    todo = [t for t in tasks if t.key(settings.weights_id) not in finished]
    print(f"lifelong: {len(tasks)} episodes requested, {len(tasks) - len(todo)} already in "
          f"{results}, running {len(todo)} with {args.workers} worker(s)"
          + (f"; weights {settings.weights} (id {settings.weights_id})" if settings.weights else ""),
          flush=True)
    writer = ResultsWriter(results, COLUMNS)
    t0 = time.perf_counter()
    try:
        run_tasks(todo, settings, writer, args.workers, progress=not args.quiet)
    finally:
        writer.close()
    print(f"finished in {time.perf_counter() - t0:.1f} s", flush=True)
    return 0  # training.benchmark_command then draws the views (benchmark_lifelong_views)


def published_rows(suite_name: str, published_dir: str | None = None) -> list[dict]:
    """The published per-episode results of a suite: dicts of algorithm, map, seed, agents,
    throughput (fields a file leaves out are the suite's fixed environment values)."""
    suite = get_lifelong_suite(suite_name)
    folder = Path(published_dir or PUBLISHED_DIR) / suite.published
    data = load_suite(suite_name)
    fixed_maps = {s.map for s in data.scenarios}
    default_map = next(iter(fixed_maps)) if len(fixed_maps) == 1 else None
    out = []
    for path in sorted(folder.glob("*.json")):
        for r in json.loads(path.read_text()):
            env = r["env_grid_search"]
            out.append({"algorithm": str(r["algorithm"]), "map": str(env.get("map_name", default_map)),
                        "seed": int(env.get("seed", 0)), "agents": int(env["num_agents"]),
                        "throughput": float(r["metrics"]["avg_throughput"])})
    return out
