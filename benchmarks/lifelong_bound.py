"""An upper bound on lifelong throughput for the published scenarios, beside the published results.

For an instance (a scenario's first n starts and goal sequences) every agent alone, on shortest
paths, never waiting: the goals it reaches within the episode, summed over agents, divided by
the episode length. No planner can exceed it under POGEMA's rules as mapf_gpt_core.lifelong
implements them (other agents only delay). A published mean above it says the published run
did not play these instances under these rules.

    python benchmarks/lifelong_bound.py [--suite warehouse] [--agents 32,64] [--instances 16]
"""
from __future__ import annotations

import argparse

import numpy as np


def bound(grid, starts, sequences, steps: int) -> float:
    from mapf_gpt_core.distances import bfs_distance

    fields: dict = {}
    total = 0
    for start, seq in zip(starts, sequences):
        pos, t, k = tuple(start), 0, 0
        while True:
            g = tuple(seq[k % len(seq)])
            if g not in fields:
                fields[g] = bfs_distance(grid, g)
            t += max(int(fields[g][pos]), 1)  # standing on it still takes a step to score again
            if t > steps:
                break
            total += 1
            pos, k = g, k + 1
    return total / steps


def main() -> None:
    from training.benchmark_lifelong import build_instance, load_suite, published_rows

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--suite", default="warehouse")
    ap.add_argument("--agents", default=None)
    ap.add_argument("--instances", type=int, default=16)
    args = ap.parse_args()
    data = load_suite(args.suite)
    counts = [int(x) for x in args.agents.split(",")] if args.agents else list(data.agents)
    pub = published_rows(args.suite)
    print(f"suite {args.suite}, first {args.instances} instances, {data.max_steps} steps")
    print("| agents | single-agent bound | RHCR | Follower | MATS-LP |")
    print("| ---: | ---: | ---: | ---: | ---: |")
    for n in counts:
        chosen = data.scenarios[:args.instances]
        keys = {(s.map, s.seed) for s in chosen}
        b = [bound(build_instance(args.suite, s, n).grid, s.starts[:n], s.targets[:n], data.max_steps)
             for s in chosen]
        cells = []
        for alg in ("RHCR", "Follower", "MATS-LP"):
            v = [r["throughput"] for r in pub if r["algorithm"] == alg and r["agents"] == n
                 and (r["map"], r["seed"]) in keys]
            cells.append(f"{np.mean(v):.3f} ({len(v)})" if v else "-")
        print(f"| {n} | {np.mean(b):.3f} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
