"""Benchmark of the expert (LaCAM* + LNS by default): success rate, SoC / lower bound and time
to first solution on seeded instances, at 2 s and 10 s.

    .venv/bin/python benchmarks/bench_expert.py            # 10 seeds per row, 2 s and 10 s
    .venv/bin/python benchmarks/bench_expert.py --quick    # 3 seeds, 2 s only
    .venv/bin/python benchmarks/bench_expert.py --output benchmarks/results/expert.md

The lower bound is the sum of single-agent shortest distances, so SoC / LB >= 1 and the
optimum itself is usually above 1. Every solved plan is checked with validate_plan.
"""
from __future__ import annotations

import argparse
import platform
import sys
import time

import numpy as np

from machine import description

from mapf_gpt_core.expert import solve, validate_plan
from mapf_gpt_core.instances import generate_instance, make_instance
from mapf_gpt_core.maps import maze_grid

ROWS = [
    ("random 20x20 d=0.2", "random:20x20:0.2", 32),
    ("random 20x20 d=0.2", "random:20x20:0.2", 64),
    ("maze 21x21", "maze:21x21", 32),
    ("maze 21x21", "maze:21x21", 64),
    ("warehouse 33x46", "warehouse", 64),
    ("warehouse 33x46", "warehouse", 128),
    ("empty 64x64", "empty:64x64", 256),
    # not part of the targets: the project's maze is a perfect maze (a tree of 1-wide corridors),
    # much harder than POGEMA's mazes, which have loops; these rows show how much that matters
    ("maze 21x21, 20% walls removed", "braided-maze", 32),
    ("maze 21x21, 20% walls removed", "braided-maze", 64),
    # maze:21x21 is now the POGEMA-toolbox maze (rows 2, 3); these keep the old perfect maze
    ("perfect maze 21x21", "perfect-maze:21x21", 32),
    ("perfect maze 21x21", "perfect-maze:21x21", 64),
]
TARGET_ROWS = 7


def braided_maze(seed: int, share: float = 0.2) -> np.ndarray:
    """maze:21x21 with each wall cell that separates two corridor cells (in a straight line)
    removed with probability `share`, which creates loops."""
    g = maze_grid(21, 21, seed=seed)
    free = ~g
    rng = np.random.default_rng(seed)
    between = np.zeros_like(g)
    between[1:-1, 1:-1] = g[1:-1, 1:-1] & (
        (free[:-2, 1:-1] & free[2:, 1:-1] & g[1:-1, :-2] & g[1:-1, 2:])
        | (free[1:-1, :-2] & free[1:-1, 2:] & g[:-2, 1:-1] & g[2:, 1:-1]))
    g = g.copy()
    g[between & (rng.random(g.shape) < share)] = False
    return g


def build_instance(spec: str, n: int, seed: int):
    if spec == "braided-maze":
        return generate_instance(braided_maze(seed), n, seed)
    return make_instance(spec, n, seed)


def run(seeds, limits, algorithm, rows):
    results = []
    for label, spec, n in rows:
        insts = [build_instance(spec, n, seed) for seed in seeds]
        for limit in limits:
            solved, ratios, firsts, runtimes = 0, [], [], []
            for seed, inst in zip(seeds, insts):
                sol = solve(inst.grid, inst.starts, inst.goals, time_limit=limit, seed=seed,
                            algorithm=algorithm)
                runtimes.append(sol.runtime)
                if sol.status == "solved":
                    validate_plan(inst.grid, inst.starts, inst.goals, sol.paths)
                    solved += 1
                    ratios.append(sol.soc / max(sol.lower_bound, 1))
                    firsts.append(sol.time_to_first_solution)
            row = dict(label=label, agents=n, limit=limit, count=len(seeds), solved=solved,
                       ratio=float(np.mean(ratios)) if ratios else float("nan"),
                       ratio_max=float(np.max(ratios)) if ratios else float("nan"),
                       first_mean=float(np.mean(firsts)) if firsts else float("nan"),
                       first_max=float(np.max(firsts)) if firsts else float("nan"),
                       runtime=float(np.mean(runtimes)))
            results.append(row)
            print(format_row(row), flush=True)
    return results


HEADER = ("| map | agents | limit (s) | solved | mean SoC/LB | max SoC/LB | first solution mean (s) "
          "| first solution max (s) | mean runtime (s) |\n"
          "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")


def format_row(r) -> str:
    return (f"| {r['label']} | {r['agents']} | {r['limit']:g} | {r['solved']}/{r['count']} | "
            f"{r['ratio']:.3f} | {r['ratio_max']:.3f} | {r['first_mean']:.4f} | "
            f"{r['first_max']:.4f} | {r['runtime']:.2f} |")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--quick", action="store_true", help="3 seeds and the 2 s limit only")
    p.add_argument("--seeds", type=int, default=None, help="instances per row (default 10, quick 3)")
    p.add_argument("--limits", type=float, nargs="+", default=None,
                   help="time limits in seconds (default 2 10, quick 2)")
    p.add_argument("--algorithm", default="lacam*", choices=["lacam*", "lacam", "pibt"])
    p.add_argument("--rows", type=int, nargs="+", default=None,
                   help="indices of the rows to run (default 0-6, the target rows): " +
                   ", ".join(f"{i}={label} {n}" for i, (label, _, n) in enumerate(ROWS)).replace("%", "%%"))
    p.add_argument("--output", default=None, help="also write the table (markdown) to this file")
    args = p.parse_args(argv)
    seeds = list(range(args.seeds if args.seeds else (3 if args.quick else 10)))
    limits = args.limits if args.limits else ([2.0] if args.quick else [2.0, 10.0])
    rows = [ROWS[i] for i in args.rows] if args.rows else ROWS[:TARGET_ROWS]
    # compile (or load the Numba cache) outside the timings
    # (an instance big enough that lacam* reaches its LNS stage)
    warm = make_instance("random:16x16:0.2", 24, 0)
    for alg in ("pibt", "lacam", "lacam*"):
        sol = solve(warm.grid, warm.starts, warm.goals, time_limit=0.5, algorithm=alg)
    assert "lns_iterations" in sol.stats, sol.stats
    print(f"algorithm {args.algorithm}, seeds {seeds[0]}..{seeds[-1]}, limits {limits}", flush=True)
    print(HEADER, flush=True)
    t0 = time.perf_counter()
    results = run(seeds, limits, args.algorithm, rows)
    wall = time.perf_counter() - t0
    if args.output:
        machine = (f"{description()} (shared with other jobs while measured), "
                   f"Python {platform.python_version()}")
        with open(args.output, "w") as f:
            f.write(f"# Expert benchmark ({args.algorithm})\n\n")
            f.write(f"`{' '.join(['benchmarks/bench_expert.py'] + (argv if argv is not None else sys.argv[1:]))}`"
                    f" on {machine}; {len(seeds)} seeded instances per row (instance seed = "
                    f"map seed = solver seed), {wall:.0f} s in all.\n\n")
            f.write(HEADER + "\n")
            for r in results:
                f.write(format_row(r) + "\n")
        print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
