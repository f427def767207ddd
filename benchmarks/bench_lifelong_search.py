"""Lifelong planners on GENERATED maps (never the benchmark's): throughput and time per step.

What the `search` planner's settings were chosen on. Each row: one map spec and agent count,
a few instances (`make_instance(spec, n, seed)` with seeds 100.., goals from POGEMA's generator
with the same seed), every planner for the same episodes in the lifelong simulator; mean
throughput (goals per step) and mean wall milliseconds per step of the planner alone.

    python benchmarks/bench_lifelong_search.py [--steps 128] [--seeds 2]
        [--points maze:21x21@64,random:20x20@64,warehouse@160,warehouse@192,random:64x64@256]
        [--planners pibt,search:10/64/8,search:8/48/8,search:5/32/8]

`search:W/I/K` is window W, I LNS rounds per step, neighbourhoods of K agents. Prints the CPU
model, its AVX-512 / AMX flags and the load average, since the timings depend on them.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from machine import header, load_average


def make(planner: str, grid):
    from mapf_gpt_core.expert.lifelong_search import LifelongPIBT, SearchConfig, WindowedSearch

    if planner == "pibt":
        return LifelongPIBT(grid, seed=0)
    name, _, cfg = planner.partition(":")
    if name != "search":
        raise SystemExit(f"unknown planner {planner!r}")
    w, it, k = (int(x) for x in (cfg or "8/48/8").split("/"))
    return WindowedSearch(grid, SearchConfig(window=w, iterations=it, neighbourhood=k))


def episode(planner: str, spec: str, n: int, seed: int, steps: int) -> tuple[float, float]:
    from mapf_gpt_core.instances import make_instance
    from mapf_gpt_core.lifelong import GoalGenerator, LifelongSimulator, lifelong_instance

    inst = lifelong_instance(make_instance(spec, n, seed=seed), GoalGenerator(seed))
    p = make(planner, inst.grid)
    sim = LifelongSimulator(inst, steps, keep_history=False)
    spent = 0.0
    while not sim.done:
        t0 = time.perf_counter()
        a = p.step(sim.positions, sim.goals)
        spent += time.perf_counter() - t0
        sim.step(a)
    return sim.metrics()["avg_throughput"], 1000.0 * spent / steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=128)
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--points", default="maze:21x21@64,random:20x20@64,warehouse@160,warehouse@192,"
                                        "random:64x64@256")
    ap.add_argument("--planners", default="pibt,search:10/64/8,search:8/48/8,search:5/32/8")
    args = ap.parse_args()
    print(header())
    print(f"{args.seeds} instances a row (seeds 100..), {args.steps} steps")
    print("| map | agents | planner | throughput | ms/step |")
    print("| --- | ---: | --- | ---: | ---: |")
    for point in args.points.split(","):
        spec, _, n = point.rpartition("@")
        for planner in args.planners.split(","):
            episode(planner, spec, int(n), 99, 4)  # compile outside the timing
            res = [episode(planner, spec, int(n), 100 + s, args.steps) for s in range(args.seeds)]
            print(f"| {spec} | {n} | {planner} | {np.mean([r[0] for r in res]):.3f} | "
                  f"{np.mean([r[1] for r in res]):.1f} |", flush=True)
    print(f"done; load average after: {load_average()}")


if __name__ == "__main__":
    main()
