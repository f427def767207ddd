"""Simulator step cost: µs per agent-step and peak memory.

Cases: 1k, 16k, 262k and 1M agents on an empty 2048x2048 map (goals within distance 64) and
16k agents on a 512x512 random map (density 0.2), each with uniform random actions and with
goal-directed actions (the shortest-path baseline's), keep_history=False. Only
`Simulator.step` is timed; actions are computed outside the timer. Each case runs in its own
process so that its peak RSS is its own.

    .venv/bin/python benchmarks/bench_simulator.py [--steps 20] [--cases all|quick]

Budget (the README's budget table): <= 0.25 µs per agent-step at 1M agents on 2048x2048.
"""
from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
import tracemalloc

from machine import header

CASES = {
    "empty2048-1k": ("empty:2048x2048", 1_000),
    "empty2048-16k": ("empty:2048x2048", 16_384),
    "empty2048-262k": ("empty:2048x2048", 262_144),
    "empty2048-1M": ("empty:2048x2048", 1_000_000),
    "random512-16k": ("random:512x512:0.2", 16_384),
}


def run_case(name: str, actions_kind: str, steps: int) -> dict:
    import numpy as np

    from mapf_gpt_core.baseline import ShortestPathPolicy
    from mapf_gpt_core.instances import make_instance
    from mapf_gpt_core.simulator import Simulator

    spec, n = CASES[name]
    inst = make_instance(spec, n, seed=0, max_distance=64)
    rng = np.random.default_rng(1)
    policy = ShortestPathPolicy(inst.grid, inst.goals) if actions_kind == "goal" else None

    def next_actions(sim):
        if policy is None:
            return rng.integers(0, 5, n)
        return policy.act_from_positions(sim.positions)

    # Warm the compiled kernels on a tiny world first (cache=True makes this a load).
    warm = Simulator(np.zeros((4, 4), bool), [[0, 0]], [[3, 3]], keep_history=False)
    warm.step([2])
    tracemalloc.start()
    sim = Simulator(inst.grid, inst.starts, inst.goals, max_episode_steps=steps + 10, keep_history=False)
    times, cpu = [], []
    moved = 0
    for _ in range(steps):
        actions = next_actions(sim)
        t0, c0 = time.perf_counter(), time.process_time()
        sim.step(actions)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        moved += int((sim.executed_actions != 0).sum())
    _, traced_peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    times.sort()
    cpu.sort()
    median = times[len(times) // 2]
    return {
        "case": name, "actions": actions_kind, "agents": n, "steps": steps,
        "us_per_agent_step": median / n * 1e6,
        "mean_us_per_agent_step": sum(times) / len(times) / n * 1e6,
        "cpu_us_per_agent_step": cpu[len(cpu) // 2] / n * 1e6,
        "ms_per_step": median * 1e3,
        "moved_fraction": moved / (n * steps),
        "sim_traced_peak_mb": traced_peak / 2**20,
        "process_peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=20, help="timed steps per case (median reported)")
    parser.add_argument("--cases", default="all", help="'all', 'quick' (no 1M), or comma-separated case names")
    parser.add_argument("--actions", default="random,goal", help="comma-separated: random, goal")
    parser.add_argument("--child", nargs=2, metavar=("CASE", "ACTIONS"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(run_case(args.child[0], args.child[1], args.steps)))
        return 0
    names = list(CASES) if args.cases == "all" else (
        [c for c in CASES if not c.endswith("1M")] if args.cases == "quick" else args.cases.split(","))
    print(f"# simulator benchmark: {args.steps} timed steps per case, keep_history=False")
    print(f"# {header()} (at the start; other jobs share this machine)")
    print("| case | actions | agents | µs / agent-step, wall median | wall mean | CPU median | ms / step | moved | sim peak (tracemalloc) MB | process peak RSS MB |")
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for name in names:
        for kind in args.actions.split(","):
            out = subprocess.run([sys.executable, __file__, "--steps", str(args.steps), "--child", name, kind],
                                 capture_output=True, text=True)
            if out.returncode != 0:
                print(f"| {name} | {kind} | failed: {(out.stderr.strip().splitlines() or ['?'])[-1]} |")
                continue
            r = json.loads(out.stdout.strip().splitlines()[-1])
            print(f"| {r['case']} | {r['actions']} | {r['agents']:,} | {r['us_per_agent_step']:.4f} | "
                  f"{r['mean_us_per_agent_step']:.4f} | {r['cpu_us_per_agent_step']:.4f} | {r['ms_per_step']:.2f} | {r['moved_fraction']:.2f} | "
                  f"{r['sim_traced_peak_mb']:.1f} | {r['process_peak_rss_mb']:.0f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
