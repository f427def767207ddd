"""Collision shields (mapf_gpt_core.shield): the ranking's selection, the overhead, the
success table on the POGEMA benchmark maps, and LaCAM with the policy (lacam-policy).

    .venv/bin/python benchmarks/bench_shield.py select  [--instances 64] [--rows ...]
    .venv/bin/python benchmarks/bench_shield.py scaling [--max-exponent 17]
    .venv/bin/python benchmarks/bench_shield.py table   [--instances 64] [--rows mazes:32,...]
    .venv/bin/python benchmarks/bench_shield.py lacam   [--instances 64] [--time-limit 10]

`select` chooses the blend weight on our own draw: maze:21x21 (the POGEMA-toolbox generator)
with seeds from SELECTION_SEEDS, which no other job of the project draws from and which are
never the benchmark maps. `table` then reports on benchmarks/maps/pogema (POGEMA's own seeded
instances, MAPF-GPT's protocol: 128 steps, soft collisions, on_target "nothing"): the policy
alone, with the naive shield, with CS-PIBT, PIBT alone and LaCAM*, all on the same instances;
SoC is POGEMA's, averaged over the instances of a row. `scaling` times one shield step from
2^10 to 2^17 agents against the policy's decision time at 1,024 agents measured in the same
run. `lacam` compares LaCAM over CS-PIBT with the policy's preferences (first solution) with
LaCAM* (whose configuration generator is the distance-based PIBT).

Every mode prints a markdown table (and `--json FILE` keeps the raw rows); rows of `select`
and `table` are appended to `--log` as they finish, and a rerun with the same log skips them.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from machine import header

from mapf_gpt_core.constants import (DDG_SEEDS, EVALUATE_SEEDS, GENERATE_TRAIN_SEEDS,
                                     GENERATE_VAL_SEEDS)
from mapf_gpt_core.shield import DEFAULT_ORDER, DEFAULT_WEIGHT, ShieldConfig

# our own draw for choosing the ranking: past every range the project's jobs use
SELECTION_SEEDS = range(2**62, 2**62 + 1_000_000)
for _taken in (GENERATE_TRAIN_SEEDS, GENERATE_VAL_SEEDS, EVALUATE_SEEDS, DDG_SEEDS):
    assert SELECTION_SEEDS.start >= _taken.stop or SELECTION_SEEDS.stop <= _taken.start
WEIGHTS = Path(__file__).resolve().parents[1] / "weights" / "default.pt"


def load_log(path: Path | None) -> dict:
    done = {}
    if path is not None and path.exists():
        for line in path.read_text().splitlines():
            if line.strip():
                row = json.loads(line)
                done[row["key"]] = row
    return done


def append_log(path: Path | None, row: dict) -> None:
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("a") as f:
            f.write(json.dumps(row) + "\n")


def mean_metrics(metrics: list[dict]) -> dict:
    return {k: float(np.mean([m[k] for m in metrics])) for k in ("CSR", "ISR", "SoC")}


# ------------------------------------------------------------------------------ instances

def selection_instances(count: int, agents: int = 32, spec: str = "maze:21x21",
                        skip: int = 0) -> list:
    """Instances skip .. skip + count - 1 of the selection draw."""
    from mapf_gpt_core.instances import generate_instance
    from mapf_gpt_core.maps import load_map

    out, k = [], 0
    while len(out) < skip + count:
        seed = SELECTION_SEEDS.start + k
        k += 1
        md = load_map(spec, seed=seed)
        try:
            out.append(generate_instance(md, agents, seed=seed, name=f"{spec}#{seed}"))
        except ValueError:
            continue
    return out[skip:]


def benchmark_instances(suite: str, agents: int, count: int) -> list:
    """The first `count` instances of a POGEMA benchmark suite (seed-major, POGEMA's own
    placement: training.benchmark_suites, the same instances `mapf-gpt benchmark` runs)."""
    from training.benchmark_suites import build_instance, instance_keys

    return [build_instance(k) for k in instance_keys(suite, agents, limit=count)]


# ------------------------------------------------------------------------------ episodes

def make_policy(weights: Path, seed: int = 0):
    from mapf_gpt_core.policy import Policy

    return Policy(str(weights), device="cpu", greedy=False, seed=seed)


def policy_rows(instances, policy, max_steps: int, shield) -> tuple[list[dict], float]:
    """Each instance's metrics with the policy: all episodes side by side (rollout_many, as
    `mapf-gpt evaluate` runs them), the sampler seeded once per row."""
    from mapf_gpt_core.rollout import rollout_many

    t0 = time.perf_counter()
    results = rollout_many(instances, policy, max_steps=max_steps, keep_trajectory=False,
                           shield=shield)
    return [r.metrics for r in results], time.perf_counter() - t0


def expert_rows(instances, algorithm: str, max_steps: int, time_limit: float):
    from mapf_gpt_core.expert import paths_to_actions, solve
    from mapf_gpt_core.simulator import Simulator

    t0 = time.perf_counter()
    out = []
    for inst in instances:
        sol = solve(inst.grid, inst.starts, inst.goals, time_limit=time_limit, seed=0,
                    algorithm=algorithm, max_steps=max_steps)
        sim = Simulator(inst.grid, inst.starts, inst.goals, max_episode_steps=max_steps,
                        keep_history=False)
        for a in paths_to_actions(np.asarray(sol.paths)):
            if sim.done:
                break
            sim.step(a)
        while not sim.done:
            sim.step(np.zeros(inst.num_agents, np.int64))
        out.append(sim.metrics())
    return out, time.perf_counter() - t0


# ------------------------------------------------------------------------------ select

def selection_candidates(weights: list[float], sampled_weights: list[float]
                         ) -> list[tuple[str, ShieldConfig | None]]:
    rows = [("policy alone", None), ("naive", ShieldConfig("naive")),
            ("cs-pibt distance", ShieldConfig("cs-pibt", "distance"))]
    rows += [(f"cs-pibt blend {w:g} greedy", ShieldConfig("cs-pibt", "blend", w, "greedy"))
             for w in weights]
    rows += [(f"cs-pibt blend {w:g} sampled", ShieldConfig("cs-pibt", "blend", w, "sampled"))
             for w in sampled_weights]
    rows += [("cs-pibt policy greedy", ShieldConfig("cs-pibt", "policy", 1.0, "greedy")),
             ("cs-pibt policy sampled", ShieldConfig("cs-pibt", "policy", 1.0, "sampled"))]
    return rows


def run_select(args) -> list[dict]:
    instances = selection_instances(args.instances, skip=args.skip)
    policy = make_policy(args.weights)
    weights = [float(x) for x in args.weights_grid.split(",")]
    sampled = [float(x) for x in args.sampled_weights.split(",")]
    log = Path(args.log) if args.log else None
    done = load_log(log)
    rows = []
    print(f"{header()}; Python {platform.python_version()}; weights {args.weights} "
          f"(id {policy.checkpoint_id}); maze:21x21, 32 agents, instances "
          f"{args.skip}..{args.skip + args.instances - 1} of the selection draw (seeds "
          f"{SELECTION_SEEDS.start}+), {args.max_steps} steps")
    print("| ranking | CSR | ISR | SoC | seconds |\n| --- | --- | --- | --- | --- |", flush=True)
    for name, config in selection_candidates(weights, sampled):
        if args.only and name not in args.only.split(";"):
            continue
        key = (f"select|{name}|{args.instances}|{args.skip}|{args.max_steps}|"
               f"{policy.checkpoint_id}")
        if key in done:
            row = done[key]
        else:
            metrics, seconds = policy_rows(instances, policy, args.max_steps, config)
            row = {"key": key, "name": name, **mean_metrics(metrics), "seconds": seconds,
                   "per_instance_CSR": [m["CSR"] for m in metrics]}
            append_log(log, row)
        rows.append(row)
        print(f"| {name} | {row['CSR']:.3f} | {row['ISR']:.3f} | {row['SoC']:.1f} | "
              f"{row['seconds']:.0f} |", flush=True)
    return rows


# ------------------------------------------------------------------------------ scaling

def scaling_instance(agents: int, seed: int = 0):
    """A random map (obstacle density 0.2) with one agent per 8 cells."""
    from mapf_gpt_core.instances import generate_instance
    from mapf_gpt_core.maps import load_map

    side = int(np.ceil(np.sqrt(agents * 8 / 0.8)))
    return generate_instance(load_map(f"random:{side}x{side}:0.2", seed=seed), agents, seed=seed)


def time_shield(config, instance, steps: int, repeats: int) -> tuple[float, float]:
    """(seconds of one shield step, best of `repeats` averages over `steps` steps; seconds of
    the shield's construction). Each step: this step's tokens (not timed: the policy needs
    them anyway; made only for window distances, the one mode that reads them), random
    distributions, the shield's joint move, executed."""
    from mapf_gpt_core.costtogo import PATCH_SLACK, WINDOW_SIDE
    from mapf_gpt_core.shield import make_shield
    from mapf_gpt_core.simulator import Simulator
    from mapf_gpt_core.tokenizer import Tokenizer

    n = instance.num_agents
    patch_bytes = (WINDOW_SIDE + 2 * PATCH_SLACK) ** 2 * 4
    rng = np.random.default_rng(0)
    best, setup = np.inf, np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        shield = make_shield(config, instance)
        setup = min(setup, time.perf_counter() - t0)
        sim = Simulator(instance.grid, instance.starts, instance.goals, steps + 1,
                        keep_history=False)
        needs_tokens = config.shield_distances == "window"
        # a patch pool for every agent: past 2^15 agents the default pool would recompute
        # patches every step (tokens never depend on the pool; it only speeds up this set-up)
        tok = Tokenizer(instance.grid, memory_budget_bytes=max(512 * 2**20, n * patch_bytes))
        tok.reset(instance.starts, instance.goals)
        last = np.full(n, -1, dtype=np.int64)
        spent = 0.0
        for _ in range(steps):
            tokens = tok.update(sim.positions, sim.goals, last) if needs_tokens else None
            p = rng.dirichlet(np.full(5, 0.3), size=n)
            chosen = p.argmax(axis=1)
            t0 = time.perf_counter()
            actions = shield.step(sim.positions, chosen, p, tokens=tokens)
            spent += time.perf_counter() - t0
            sim.step(actions)
            last = chosen
        best = min(best, spent / steps)
    return best, setup


def policy_decision_seconds(weights: Path, agents: int, repeats: int) -> float:
    """Best wall time of one `decide` call for `agents` observations of a real episode."""
    from mapf_gpt_core.tokenizer import Tokenizer

    inst = scaling_instance(agents)
    tok = Tokenizer(inst.grid)
    tok.reset(inst.starts, inst.goals)
    tokens = tok.update(inst.starts, inst.goals, np.full(agents, -1))
    policy = make_policy(weights)
    policy.decide(tokens)  # first call: allocations, autocast set-up
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        policy.decide(tokens)
        best = min(best, time.perf_counter() - t0)
    return best


def run_scaling(args) -> list[dict]:
    from mapf_gpt_core.shield import TABLE_BUDGET_BYTES

    exponents = range(args.min_exponent, args.max_exponent + 1)
    configs = [("naive", ShieldConfig("naive")),
               ("cs-pibt window", ShieldConfig("cs-pibt", shield_distances="window")),
               ("cs-pibt table", ShieldConfig("cs-pibt", shield_distances="table"))]
    warm = scaling_instance(64)
    for _, config in configs:  # compile / load every kernel first
        time_shield(config, warm, 2, 1)
    decision = policy_decision_seconds(args.weights, 1024, args.repeats)
    log = Path(args.log) if args.log else None
    done = load_log(log)
    wanted = args.shields.split(",") if args.shields else [name for name, _ in configs]
    print(f"{header()}; Python {platform.python_version()}; policy {args.weights} "
          f"decide() on 1,024 agents: {decision * 1e3:.1f} ms (best of {args.repeats}); "
          f"shield step = best of {args.repeats} runs of {args.steps} steps; random maps, "
          f"density 0.2, one agent per 8 cells")
    print("| agents | map | shield | step (ms) | per agent (us) | vs policy at 1,024 | "
          "set-up (ms) |\n| ---: | --- | --- | ---: | ---: | ---: | ---: |", flush=True)
    rows = []
    for e in exponents:
        n = 2 ** e
        inst = scaling_instance(n)
        h, w = inst.grid.shape
        for name, config in configs:
            if name not in wanted:
                continue
            if name.endswith("table") and 4 * n * h * w > TABLE_BUDGET_BYTES:
                print(f"| {n:,} | {h}x{w} | {name} | n/a: the table would take "
                      f"{4 * n * h * w / 2**30:.1f} GiB | | | |", flush=True)
                continue
            key = f"scaling|{n}|{name}|{args.steps}|{args.repeats}"
            if key in done:
                row = done[key]
            else:
                step, setup = time_shield(config, inst, args.steps, args.repeats)
                row = {"key": key, "agents": n, "map": f"{h}x{w}", "shield": name,
                       "step_s": step, "setup_s": setup, "policy_1024_s": decision,
                       "finished": time.strftime("%Y-%m-%d %H:%M:%S"),
                       "load_average": os.getloadavg()[0]}
                append_log(log, row)
            rows.append(row)
            step, setup, decision_then = row["step_s"], row["setup_s"], row["policy_1024_s"]
            print(f"| {n:,} | {h}x{w} | {name} | {step * 1e3:.2f} | {step / n * 1e6:.2f} | "
                  f"{step / decision_then:.1%} | {setup * 1e3:.1f} |", flush=True)
    return rows


# ------------------------------------------------------------------------------ table

DEFAULT_ROWS = "mazes:32,random:16,random:64,warehouse:64,warehouse:128"


def table_algorithms(weight: float, order: str) -> list[tuple[str, str, ShieldConfig | None]]:
    """(name, kind, shield) of the table's columns; kind policy or an expert algorithm."""
    cs = ShieldConfig("cs-pibt", "blend", weight, order)
    return [("policy alone", "policy", None), ("policy + naive", "policy", ShieldConfig("naive")),
            (f"policy + {cs.describe()}", "policy", cs), ("PIBT alone", "pibt", None),
            ("LaCAM*", "lacam*", None)]


def wilson(successes: float, n: int, z: float = 1.96) -> tuple[float, float]:
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return centre - half, centre + half


def run_table(args) -> list[dict]:
    log = Path(args.log) if args.log else None
    done = load_log(log)
    policy = make_policy(args.weights)
    algorithms = table_algorithms(args.weight, args.order)
    print(f"{header()}; Python {platform.python_version()}; weights {args.weights} "
          f"(id {policy.checkpoint_id}), sampled actions (seeded once per row); POGEMA "
          f"benchmark maps, first {args.instances} instances of each suite, 128 steps; "
          f"LaCAM* {args.time_limit:g} s")
    print("| suite | agents | algorithm | CSR (95 % CI) | ISR | SoC | SoC / LaCAM* (both "
          "solved) | seconds |\n| --- | ---: | --- | --- | ---: | ---: | --- | ---: |",
          flush=True)
    rows = []
    for item in args.rows.split(","):
        suite, agents = item.split(":")
        agents = int(agents)
        instances = benchmark_instances(suite, agents, args.instances)
        per_algorithm = {}
        for name, kind, shield in algorithms:
            key = (f"table|{suite}|{agents}|{name}|{len(instances)}|{policy.checkpoint_id}|"
                   f"{args.time_limit}")
            if key in done:
                row = done[key]
            elif args.only_unshielded_baselines and shield is not None:
                continue
            else:
                if kind == "policy":
                    metrics, seconds = policy_rows(instances, policy, 128, shield)
                else:
                    metrics, seconds = expert_rows(instances, kind, 128, args.time_limit)
                row = {"key": key, "suite": suite, "agents": agents, "algorithm": name,
                       "instances": len(instances), **mean_metrics(metrics), "seconds": seconds,
                       "per_instance": [{k: float(m[k]) for k in ("CSR", "ISR", "SoC")}
                                        for m in metrics]}
                append_log(log, row)
            per_algorithm[name] = row
            rows.append(row)
        lacam = per_algorithm["LaCAM*"]["per_instance"]
        for name, _, _ in algorithms:
            if name not in per_algorithm:
                continue
            row = per_algorithm[name]
            mine = row["per_instance"]
            both = [i for i in range(len(mine)) if mine[i]["CSR"] == 1 and lacam[i]["CSR"] == 1]
            ratio = (f"{np.mean([mine[i]['SoC'] for i in both]) / np.mean([lacam[i]['SoC'] for i in both]):.3f}"
                     f" ({len(both)})" if both else "n/a")
            lo, hi = wilson(row["CSR"] * row["instances"], row["instances"])
            print(f"| {suite} | {agents} | {name} | {row['CSR']:.3f} ({lo:.2f}-{hi:.2f}) | "
                  f"{row['ISR']:.3f} | {row['SoC']:.1f} | {ratio} | {row['seconds']:.0f} |",
                  flush=True)
    return rows


# ------------------------------------------------------------------------------ lacam-policy

def run_lacam(args) -> list[dict]:
    from mapf_gpt_core.expert import solve
    from mapf_gpt_core.lacam_policy import solve_with_policy

    log = Path(args.log) if args.log else None
    done = load_log(log)
    policy = make_policy(args.weights)
    ranking = ShieldConfig("cs-pibt", "blend", args.weight, args.order)
    solve_with_policy(benchmark_instances("mazes", 8, 1)[0], policy, time_limit=30)  # compile
    print(f"{header()}; Python {platform.python_version()}; weights {args.weights} "
          f"(id {policy.checkpoint_id}); first {args.instances} instances of each suite; "
          f"time limit {args.time_limit:g} s; lacam-policy ranks by {ranking.describe()}")
    print("| suite | agents | planner | solved | first solution mean / max (s) | SoC / LB "
          "(all solved) | SoC / LaCAM* SoC |\n| --- | ---: | --- | ---: | --- | ---: | ---: |",
          flush=True)
    planners = [("lacam-policy", None), ("LaCAM (first solution, distance PIBT)", "lacam"),
                ("LaCAM*", "lacam*")]
    rows = []
    for item in args.rows.split(","):
        suite, agents = item.split(":")
        instances = benchmark_instances(suite, int(agents), args.instances)
        results = {}
        for name, algorithm in planners:
            key = f"lacam|{suite}|{agents}|{name}|{len(instances)}|{args.time_limit}|{ranking}"
            if key in done:
                results[name] = done[key]
                continue
            out = []
            for k, inst in enumerate(instances):
                if algorithm is None:
                    policy.reset()
                    sol = solve_with_policy(inst, policy, time_limit=args.time_limit, seed=k,
                                            ranking=ranking)
                else:
                    sol = solve(inst.grid, inst.starts, inst.goals, time_limit=args.time_limit,
                                seed=k, algorithm=algorithm)
                out.append({"status": sol.status, "soc": sol.soc, "lb": sol.lower_bound,
                            "first": sol.time_to_first_solution})
            results[name] = {"key": key, "suite": suite, "agents": int(agents), "planner": name,
                             "per_instance": out}
            append_log(log, results[name])
        solved_all = [i for i in range(len(instances))
                      if all(results[n]["per_instance"][i]["status"] == "solved"
                             for n, _ in planners)]
        star = results["LaCAM*"]["per_instance"]
        for name, _ in planners:
            res = results[name]["per_instance"]
            firsts = [r["first"] for r in res if r["first"] is not None]
            solved = sum(r["status"] == "solved" for r in res)
            soc = sum(res[i]["soc"] for i in solved_all)
            lb = sum(res[i]["lb"] for i in solved_all)
            vs = soc / max(1, sum(star[i]["soc"] for i in solved_all))
            print(f"| {suite} | {agents} | {name} | {solved}/{len(res)} | "
                  f"{np.mean(firsts):.3f} / {np.max(firsts):.3f} | "
                  f"{soc / max(lb, 1):.3f} ({len(solved_all)}) | {vs:.3f} |", flush=True)
            rows.append(results[name])
    return rows


# ------------------------------------------------------------------------------ main

def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="mode", required=True)
    s = sub.add_parser("select", help="choose the blend weight on our own maze draw")
    s.add_argument("--instances", type=int, default=64)
    s.add_argument("--max-steps", type=int, default=128)
    s.add_argument("--weights-grid", default="0.25,0.5,0.75,1.0,1.25,1.5,2.0")
    s.add_argument("--sampled-weights", default="0.5,1.0,1.5")
    s.add_argument("--skip", type=int, default=0, help="start this many instances into the draw")
    s.add_argument("--only", default=None, help="';'-separated row names to run")
    c = sub.add_parser("scaling", help="shield step time from 2^10 to 2^17 agents")
    c.add_argument("--min-exponent", type=int, default=10)
    c.add_argument("--max-exponent", type=int, default=17)
    c.add_argument("--steps", type=int, default=8)
    c.add_argument("--repeats", type=int, default=3)
    c.add_argument("--shields", default=None,
                   help="comma-separated: naive, cs-pibt window, cs-pibt table (default: all)")
    t = sub.add_parser("table", help="success table on the POGEMA benchmark maps")
    t.add_argument("--rows", default=DEFAULT_ROWS, help="suite:agents,...")
    t.add_argument("--instances", type=int, default=64)
    t.add_argument("--weight", type=float, default=DEFAULT_WEIGHT, help="blend weight")
    t.add_argument("--order", default=DEFAULT_ORDER, help="greedy or sampled")
    t.add_argument("--time-limit", type=float, default=2.0, help="LaCAM* seconds")
    t.add_argument("--only-unshielded-baselines", action="store_true",
                   help="run only the columns without a shield (the others can follow later)")
    m = sub.add_parser("lacam", help="lacam-policy against LaCAM and LaCAM*")
    m.add_argument("--rows", default="mazes:32", help="suite:agents,...")
    m.add_argument("--instances", type=int, default=64)
    m.add_argument("--weight", type=float, default=DEFAULT_WEIGHT, help="blend weight")
    m.add_argument("--order", default=DEFAULT_ORDER, help="greedy or sampled")
    m.add_argument("--time-limit", type=float, default=10.0)
    for q in (s, c, t, m):
        q.add_argument("--weights", type=Path, default=WEIGHTS)
        q.add_argument("--log", default=None, help="JSON lines of finished rows (resumable)")
        q.add_argument("--json", default=None)
    args = p.parse_args(argv)
    rows = {"select": run_select, "scaling": run_scaling, "table": run_table,
            "lacam": run_lacam}[args.mode](args)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
