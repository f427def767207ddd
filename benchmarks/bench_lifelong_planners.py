"""Lifelong throughput of the planners on a selection draw of generated instances (never the
benchmark scenarios): goals reached per step, POGEMA's on_target="restart", next goals from
POGEMA's seeded generator (seeded by the instance seed), and each planner's time per step.

Instances: seeds 910000 + k, random maps 24x24 (density 0.2) and POGEMA-style mazes 24x24
alternating, 32 agents, 128 steps. Planners: the shipped weights (sampled, as they run) with
shield none and cs-pibt, and PIBT alone.

    .venv/bin/python benchmarks/bench_lifelong_planners.py [--instances 16] [--out FILE.md]
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from machine import header, load_average

REPO = Path(__file__).resolve().parents[1]
SEED_BASE = 910000


def instances(count: int, agents: int, side: int):
    from mapf_gpt_core.instances import make_instance
    from mapf_gpt_core.lifelong import GoalGenerator, lifelong_instance

    out = []
    for k in range(count):
        seed = SEED_BASE + k
        spec = f"random:{side}x{side}:0.2" if k % 2 == 0 else f"maze:{side}x{side}"
        out.append((spec, lifelong_instance(make_instance(spec, agents, seed), GoalGenerator(seed))))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--instances", type=int, default=16)
    p.add_argument("--agents", type=int, default=32)
    p.add_argument("--side", type=int, default=24)
    p.add_argument("--steps", type=int, default=128)
    p.add_argument("--weights", default=str(REPO / "weights" / "default.pt"))
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    from mapf_gpt_core.planners import run_planner
    from mapf_gpt_core.policy import Policy

    before = header()
    draw = instances(args.instances, args.agents, args.side)
    policy = Policy(args.weights, device="cpu")
    rows = []
    for name, planner, shield in (("pibt", "pibt", None), ("policy", "policy", "none"),
                                  ("policy+cs-pibt", "policy", "cs-pibt")):
        thr, per_step = {"random": [], "maze": []}, []
        for k, (spec, inst) in enumerate(draw):
            policy.reset()
            t0 = time.perf_counter()
            res = run_planner(planner, inst, args.steps, policy=policy, shield=shield,
                              seed=SEED_BASE + k, keep_trajectory=False)
            per_step.append((time.perf_counter() - t0) / args.steps)
            thr[spec.split(":")[0]].append(res.metrics["avg_throughput"])
        rows.append((name, np.mean(thr["random"]), np.mean(thr["maze"]),
                     np.mean(thr["random"] + thr["maze"]), 1e3 * np.mean(per_step)))
        print(rows[-1], flush=True)
    lines = [f"{before}; load average after: {load_average()}; weights "
             f"{Path(args.weights).name} ({policy.checkpoint_id}); {args.instances} instances "
             f"(seeds {SEED_BASE}..{SEED_BASE + args.instances - 1}), {args.agents} agents, "
             f"{args.side}x{args.side}, {args.steps} steps", "",
             "| planner | throughput random | throughput maze | throughput all | ms per step |",
             "|---|---|---|---|---|"]
    lines += [f"| {n} | {a:.3f} | {b:.3f} | {c:.3f} | {d:.1f} |" for n, a, b, c, d in rows]
    text = "\n".join(lines)
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
