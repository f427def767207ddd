"""Tokenizer throughput and peak memory.

Scenarios (each run in a fresh subprocess so that peak memory is its own):
- empty 2048x2048 map, 1k / 16k / 262k / 1M agents, goals within 64 cells of the start;
- 512x512 random map, density 0.2, 16k agents, goals anywhere, a 128-step episode.

Agents move between steps with POGEMA's soft collision rule (mapf_gpt_core.simulator.soft_step):
each takes a greedy move read from its own observation (80 %) or a random action (20 %). Only
Tokenizer.update is timed. The first step (which computes every cost-to-go patch) is reported
apart; "amortised" includes it.

    .venv/bin/python benchmarks/bench_tokenizer.py            # all scenarios, prints a table
    .venv/bin/python benchmarks/bench_tokenizer.py --quick    # smaller, for a smoke run
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

import numba
import numpy as np

from machine import header, load_average

SCENARIOS = {
    "empty-1k": dict(map="empty", side=2048, agents=1_024, steps=32, goal_radius=64),
    "empty-16k": dict(map="empty", side=2048, agents=16_384, steps=32, goal_radius=64),
    "empty-262k": dict(map="empty", side=2048, agents=262_144, steps=16, goal_radius=64),
    "empty-1M": dict(map="empty", side=2048, agents=1_048_576, steps=8, goal_radius=64),
    "random0.2-16k": dict(map="random", side=512, agents=16_384, steps=128, goal_radius=None),
}
QUICK = {
    "empty-16k": dict(map="empty", side=512, agents=16_384, steps=8, goal_radius=64),
    "random0.2-2k": dict(map="random", side=128, agents=2_048, steps=32, goal_radius=None),
}


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def _instance(spec, rng):
    side = spec["side"]
    if spec["map"] == "empty":
        grid = np.zeros((side, side), dtype=bool)
    else:
        grid = rng.random((side, side)) < 0.2
    free = np.flatnonzero(~grid.ravel())
    starts = rng.choice(free, spec["agents"], replace=False)
    starts = np.stack(np.divmod(starts, side), axis=1).astype(np.int64)
    if spec["goal_radius"] is None:
        goals = np.stack(np.divmod(rng.choice(free, spec["agents"]), side), axis=1)
    else:
        r = spec["goal_radius"]
        goals = np.clip(starts + rng.integers(-r, r + 1, starts.shape), 0, side - 1)
        blocked = grid[goals[:, 0], goals[:, 1]]
        goals[blocked] = starts[blocked]
    return grid, starts, goals.astype(np.int64)


def _choose_actions(tokens, rng):
    """First greedy move from the observer's own bits (up, down, left, right), else random."""
    bits = tokens[:, 130].astype(np.int64) - 50
    greedy = np.where(bits & 8, 1, np.where(bits & 4, 2, np.where(bits & 2, 3,
                                                                   np.where(bits & 1, 4, 0))))
    random = rng.integers(0, 5, len(tokens))
    return np.where(rng.random(len(tokens)) < 0.8, greedy, random)


def calibration_ns() -> str:
    """Wall and CPU ns per element of a trivial compiled loop: how loaded this CPU is now."""
    from numba import njit

    @njit
    def loop(a):
        s = 0
        for i in range(a.shape[0]):
            s += a[i] * 3
        return s

    a = np.arange(10**7)
    loop(a)
    c0, t0 = time.process_time(), time.perf_counter()
    loop(a)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return f"{wall / a.size * 1e9:.2f} wall / {cpu / a.size * 1e9:.2f} CPU"


def run_one(name: str, spec: dict) -> dict:
    from mapf_gpt_core.simulator import soft_step
    from mapf_gpt_core.tokenizer import Tokenizer

    rng = np.random.default_rng(0)
    # load the compiled kernels (serial and parallel variants) outside the timing
    for warm_spec in (dict(map="random", side=96, agents=5000, goal_radius=None),
                      dict(map="random", side=32, agents=50, goal_radius=None)):
        grid, positions, goals = _instance(warm_spec, rng)
        warm = Tokenizer(grid)
        warm.reset(positions, goals)
        warm.update(positions, goals, np.full(len(positions), -1))
    grid, positions, goals = _instance(spec, rng)
    rss_before = _peak_rss_mb()
    tok = Tokenizer(grid)
    tok.reset(positions, goals)
    actions = np.full(len(positions), -1)
    times, cpu = [], []
    for _ in range(spec["steps"]):
        c0 = time.process_time()
        t0 = time.perf_counter()
        tokens = tok.update(positions, goals, actions)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        actions = _choose_actions(tokens, rng)
        positions = soft_step(grid, positions, actions)
        del tokens
    n = len(positions)
    times, cpu = np.array(times), np.array(cpu)
    return {
        "cpu_amortised_us": cpu.mean() / n * 1e6,
        "scenario": name, "map": f"{spec['map']} {spec['side']}x{spec['side']}", "agents": n,
        "steps": spec["steps"],
        "first_us": times[0] / n * 1e6,
        "later_us": times[1:].mean() / n * 1e6 if len(times) > 1 else float("nan"),
        "amortised_us": times.mean() / n * 1e6,
        "patches": tok._costtogo.patches_computed,
        "peak_rss_mb": _peak_rss_mb(), "rss_before_tokenizer_mb": rss_before,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="small scenarios (smoke run)")
    parser.add_argument("--only", nargs="*", help="run only these scenario names")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    parser.add_argument("--markdown", help="also write the table to this markdown file")
    args = parser.parse_args()
    scenarios = QUICK if args.quick else SCENARIOS
    if args.child:
        print(json.dumps(run_one(args.child, scenarios[args.child])))
        return 0
    before = (header(), calibration_ns())
    rows = []
    env = dict(os.environ)
    # On a CPU shared with other jobs, spinning OpenMP workers make every parallel launch
    # wait for a time slice (~10 ms); passive waiting costs microseconds.
    env.setdefault("OMP_WAIT_POLICY", "passive")
    for name in args.only or scenarios:
        cmd = [sys.executable, __file__, "--child", name] + (["--quick"] if args.quick else [])
        out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env).stdout
        rows.append(json.loads(out.strip().splitlines()[-1]))
        print(f"done {name}", file=sys.stderr, flush=True)
    columns = ("| scenario | map | agents | steps | first step µs/agent "
               "| later steps µs/agent-step | amortised µs/agent-step | amortised CPU µs/agent-step (all threads) "
               "| patches computed | peak RSS MB (before tokenizer) |")
    lines = [columns, "|" + " --- |" * 10]
    for r in rows:
        lines.append(f"| {r['scenario']} | {r['map']} | {r['agents']:,} | {r['steps']} | "
                     f"{r['first_us']:.3f} | {r['later_us']:.3f} | {r['amortised_us']:.3f} | "
                     f"{r['cpu_amortised_us']:.3f} | "
                     f"{r['patches']:,} | {r['peak_rss_mb']:.0f} "
                     f"({r['rss_before_tokenizer_mb']:.0f}) |")
    table = "\n".join(lines)
    machine = (f"{before[0]}; load average after: {load_average()}; numba threads: "
               f"{numba.config.NUMBA_NUM_THREADS}, OMP_WAIT_POLICY={env['OMP_WAIT_POLICY']}; "
               f"trivial compiled loop {before[1]} ns/element before, {calibration_ns()} after "
               "(an idle modern core: ~0.3-0.5 both)")
    print(machine)
    print(table)
    if args.markdown:
        with open(args.markdown, "w") as f:
            f.write(machine + "\n\n" + table + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
