"""Lifelong robots in the loop: goals reached per second against the probability that a move is late.

    .venv/bin/python benchmarks/bench_robots_lifelong.py [--instances 8] [--delay-probs 0,0.1,0.3]
        [--out benchmarks/results/robots_lifelong]

bench_robots.py's set-up (the shipped policy, greedy, with the CS-PIBT shield, fake robots on a
simulated clock, the same maps and seeds, the same two executions: `dependency graph` and
`lockstep`), played lifelong: goals from POGEMA's generator seeded by the instance's seed, a
robot scores when it reports arriving on its goal (mapf_gpt_core.robot_world), and every
episode runs --max-steps decisions. Per row, over the same instances: goals reached per
simulated second (from step 0 until the last robot reported), goals per decision step
(POGEMA's throughput), and the simulated seconds the episode took. Times are the robots'
simulated seconds (decisions take none), so they do not depend on this machine; the machine
and load are printed anyway. Writes results.csv, summary.md and goals_per_s.png into --out.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from bench_robots import MAP, MODES, SEED_OFFSET, add_robot_arguments, commit, write_rows
from machine import description, header, load_average

from mapf_gpt_core.commands.options import DEFAULT_WEIGHTS
from mapf_gpt_core.constants import EVALUATE_SEEDS
from mapf_gpt_core.fake_robots import FakeRobotOptions, FakeRobots
from mapf_gpt_core.instances import make_instance
from mapf_gpt_core.lifelong import GoalGenerator, lifelong_instance
from mapf_gpt_core.policy import Policy
from mapf_gpt_core.robot_rollout import robot_rollout
from mapf_gpt_core.robot_world import ExecutionOptions


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_robot_arguments(p)
    p.add_argument("--max-steps", type=int, default=96, help="decisions per episode")
    p.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "robots_lifelong"))
    args = p.parse_args(argv)
    probs = [float(x) for x in args.delay_probs.split(",")]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(header(), flush=True)
    started = time.time()
    rows = []
    seeds = [EVALUATE_SEEDS.start + SEED_OFFSET + i for i in range(args.instances)]
    total, done = len(probs) * len(MODES) * len(seeds), 0
    policy = Policy(DEFAULT_WEIGHTS, device="cpu", greedy=True)
    for prob in probs:
        for mode, wait in MODES.items():
            for i, seed in enumerate(seeds):
                instance = lifelong_instance(make_instance(MAP, args.agents, seed), GoalGenerator(seed))
                behaviour = FakeRobotOptions(delay_prob=prob, delay_min=args.delay_min,
                                             delay_max=args.delay_max, move_time=args.move_time)
                robots = FakeRobots(instance.starts, behaviour, seed=i)
                options = ExecutionOptions(report_wait=wait or args.report_wait,
                                           robot_timeout=60.0, drain_timeout=120.0)
                world = robot_rollout(instance, policy, robots, max_steps=args.max_steps,
                                      shield="cs-pibt", options=options, dt=0.05)
                m = world.metrics(world.clock)
                goals = int(m["goals_reached"])
                rows.append({"delay_prob": prob, "execution": mode, "seed": seed, "goals": goals,
                             "seconds": round(m["wall_s"], 3),
                             "goals_per_s": round(goals / m["wall_s"], 4),
                             "goals_per_step": round(m["avg_throughput"], 4),
                             "late_arrivals": m["late_arrivals"], "delayed_moves": robots.delayed})
                done += 1
                print(f"[{done}/{total}] p={prob} {mode} seed {seed}: {goals} goals in "
                      f"{m['wall_s']:.1f} s ({goals / m['wall_s']:.3f} /s, "
                      f"{m['avg_throughput']:.3f} /step)", flush=True)
    write_rows(out / "results.csv", rows)
    table = summarize(rows, probs)
    (out / "summary.md").write_text(
        f"# Lifelong robots in the loop: goals reached against delay probability\n\n"
        f"`benchmarks/bench_robots_lifelong.py --instances {args.instances} --agents {args.agents} "
        f"--delay-probs {args.delay_probs} --max-steps {args.max_steps}` "
        f"({time.strftime('%Y-%m-%d')}, commit {commit()}): {MAP}, {args.agents} robots, goals "
        f"from POGEMA's generator, the shipped weights (greedy) with the CS-PIBT shield; a move "
        f"takes {args.move_time:g} s, a late one starts {args.delay_min:g}-{args.delay_max:g} s "
        f"later; report wait {args.report_wait:g} s; {args.max_steps} decisions an episode. "
        f"Simulated robot seconds (decisions take none). Machine: {description()}; load average "
        f"{load_average()} (measured in {time.time() - started:.0f} s of wall time).\n\n"
        + table + "\n" + NOTES)
    print(table)
    plot(rows, probs, out / "goals_per_s.png")
    return 0


NOTES = """
Reading it: both executions take the same number of decisions. Lockstep waits for every robot
each step, so its decisions (and goals per step) are the undisturbed episode's at every
probability, and each step lasts as long as its slowest robot: even without delays a robot that
follows another into the cell it is leaving needs two move times, above the wait, and every late
move stretches the whole fleet's step. The dependency graph decides again once the on-time
robots have arrived; the late ones are decided for later (fewer goals per decision, since they
skip decisions) while the rest keep moving. Goals per second is what a warehouse sees.
"""


def summarize(rows, probs) -> str:
    lines = ["| delay prob | execution | goals / s (mean) | goals / step (mean) | "
             "seconds an episode (mean) | late arrivals (mean) |", "|---|---|---|---|---|---|"]
    for prob in probs:
        for mode in MODES:
            sel = [r for r in rows if r["delay_prob"] == prob and r["execution"] == mode]
            lines.append(f"| {prob:g} | {mode} | {np.mean([r['goals_per_s'] for r in sel]):.3f} | "
                         f"{np.mean([r['goals_per_step'] for r in sel]):.3f} | "
                         f"{np.mean([r['seconds'] for r in sel]):.1f} | "
                         f"{np.mean([r['late_arrivals'] for r in sel]):.1f} |")
    return "\n".join(lines)


def plot(rows, probs, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.6))
    for mode, marker in zip(MODES, "os"):
        ax.plot(probs, [np.mean([r["goals_per_s"] for r in rows if r["delay_prob"] == prob
                                 and r["execution"] == mode]) for prob in probs],
                marker=marker, label=mode)
    ax.set(xlabel="probability that a move is late", ylabel="goals reached per second",
           title="lifelong robots, CS-PIBT shield")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    sys.exit(main())
