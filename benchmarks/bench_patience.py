"""How the stall rule (mapf_gpt_core.expert.stall; `--shield-patience K`, `--planner-patience
K`) changes lifelong throughput, on a draw of generated instances (`mapf-gpt evaluate
--lifelong --seed 3`'s, never the benchmark scenarios). `--planner shield`: cs-pibt with
PIBT's own ranking (`--shield-ranking distance`, no model), so the sweep over K is cheap;
`pibt` and `search`: the lifelong benchmark's planners (mapf_gpt_core.expert.lifelong_search).
The policy's rows come from `mapf-gpt evaluate --lifelong --shield cs-pibt --shield-patience K`.

    .venv/bin/python benchmarks/bench_patience.py [--planner shield] [--patience 0,2,4,8,16] [--instances 32]
"""
from __future__ import annotations

import argparse

import numpy as np

from machine import header, load_average

MAPS = (("random:6x6:0.3", 2), ("random:6x6:0.3", 3), ("random:6x6:0.3", 4),
        ("maze:21x21", 32), ("maze:21x21", 64), ("random:20x20:0.2", 32), ("random:20x20:0.2", 64))


def throughput(planner: str, instance, steps: int, patience: int) -> float:
    """One lifelong episode's throughput: `shield` is `mapf-gpt run --planner pibt` (cs-pibt
    ranking by distance, mapf_gpt_core.planners), `pibt` / `search` the benchmark's planners."""
    from mapf_gpt_core.planners import run_planner
    from mapf_gpt_core.shield import ShieldConfig
    from training.benchmark_lifelong import LifelongSettings, make_planner, planner_episode

    if planner == "shield":
        result = run_planner("pibt", instance, steps, shield=ShieldConfig(shield_patience=patience),
                             keep_trajectory=False)
        return float(result.metrics["avg_throughput"])
    settings = LifelongSettings(None, "", False, 0, 1, planner_patience=patience)
    return float(planner_episode(instance, make_planner(planner, instance.grid, settings),
                                 steps)["avg_throughput"])


def main() -> None:
    from training.evaluate import held_out_lifelong

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--planner", choices=("shield", "pibt", "search"), default="shield",
                   help="shield: cs-pibt's distance ranking; pibt, search: the lifelong planners")
    p.add_argument("--patience", default="0,2,4,8,16", help="comma-separated K values")
    p.add_argument("--instances", type=int, default=32, help="instances per map and agent count")
    p.add_argument("--steps", type=int, default=256, help="episode length")
    args = p.parse_args()
    ks = [int(k) for k in args.patience.split(",")]
    print(header())
    what = {"shield": "lifelong PIBT (cs-pibt, distance ranking)", "pibt": "LifelongPIBT",
            "search": "search (windowed PIBT + LNS, default settings)"}[args.planner]
    print(f"{what}, evaluate --seed 3 draw, {args.instances} "
          f"instances a row, {args.steps} steps; mean throughput (goals per step)\n")
    print("| map | agents | " + " | ".join(f"K={k}" for k in ks) + " |")
    print("| --- | ---: | " + " | ".join("---:" for _ in ks) + " |")
    for spec, n in MAPS:
        draw = held_out_lifelong(spec, n, args.instances, seed=3)
        means = [np.mean([throughput(args.planner, inst, args.steps, k) for inst in draw])
                 for k in ks]
        print(f"| {spec} | {n} | " + " | ".join(f"{m:.3f}" for m in means) + " |", flush=True)
    print(f"\nload average after: {load_average()}")


if __name__ == "__main__":
    main()
