"""LaCAM* with a work budget (generate's default) against the same expert on a wall-clock limit.

For the first N instances of `mapf-gpt generate`'s default settings (32 agents, POGEMA mazes and
random maps, 17..21 cells a side), each row solves every instance twice and prints the mean sum
of costs over the sum of shortest distances, the mean and largest solve time, and whether the
two solves gave the same plan on every instance (what makes a dataset reproducible).

    .venv/bin/python benchmarks/bench_expert_budget.py --instances 16 --budgets 10000,20000,40000
"""
from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np

from mapf_gpt_core.expert import solve

from training import expert_data

from training import generate as gen


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--instances", type=int, default=8, help="instances (generate's train seeds 0..N-1)")
    p.add_argument("--budgets", default="10000,20000,40000", help="comma-separated work budgets")
    p.add_argument("--time-limit", type=float, default=2.0, help="the wall-clock row's limit, seconds")
    a = p.parse_args()
    parser = argparse.ArgumentParser()
    gen.add_arguments(parser)
    settings = gen.settings_from_args(parser.parse_args([]))
    instances = [expert_data.instance_for_seed(settings, s)[0] for s in range(a.instances)]
    expert_data.warm_up()
    solve(instances[0].grid, instances[0].starts, instances[0].goals, time_limit=math.inf, budget=10)

    rows = [("time limit", f"{a.time_limit:g} s", {"time_limit": a.time_limit})]
    rows += [("budget", b, {"time_limit": math.inf, "budget": int(b)}) for b in a.budgets.split(",")]
    print(f"{a.instances} instances of generate's defaults, LaCAM* (+ restarts, LNS), each solved twice")
    print("| stop | value | SoC / lower bound | mean s | max s | same plan twice |")
    print("| --- | --- | ---: | ---: | ---: | --- |")
    for kind, value, options in rows:
        ratios, times, same = [], [], True
        for seed, inst in enumerate(instances):
            plans = []
            for _ in range(2):
                t0 = time.perf_counter()
                sol = solve(inst.grid, inst.starts, inst.goals, seed=seed, algorithm="lacam*", **options)
                times.append(time.perf_counter() - t0)
                plans.append(np.asarray(sol.paths))
            ratios.append(sol.soc / max(sol.lower_bound, 1))
            same &= plans[0].shape == plans[1].shape and bool((plans[0] == plans[1]).all())
        print(f"| {kind} | {value} | {np.mean(ratios):.4f} | {np.mean(times):.2f} | {np.max(times):.2f} | "
              f"{'yes' if same else 'no'} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
