"""Robots in the loop: throughput and makespan against the probability that a move is late.

    .venv/bin/python benchmarks/bench_robots.py [--instances 8] [--delay-probs 0,0.1,0.3]
        [--out benchmarks/results/robots]

The shipped policy (greedy, CS-PIBT shield) drives fake robots (mapf_gpt_core.fake_robots)
through the robots world (mapf_gpt_core.robot_world) in-process, on a simulated clock
(mapf_gpt_core.robot_rollout): a move takes --move-time seconds, and with probability p it
starts late by a uniform delay in [--delay-min, --delay-max] seconds. Two executions of the same
decisions rule:

- `dependency graph`: the robots world as shipped: each step waits at most --report-wait for the
  robots it sent (1.5 s, above the 1 s a move takes), then decides again without the late ones, whose moves hold back only the
  robots that depend on them;
- `lockstep`: every step waits for every robot it sent (report_wait = 1e9 s), the
  step-synchronous execution a plain MAPF executor does.

Per row, over the same instances: makespan (simulated seconds until the last robot reported on
its goal, for solved instances), throughput (completed moves per simulated second over the
episode), decision steps, success rate (all goals within --max-steps decisions). Times are the
robots' simulated seconds, so they do not depend on this machine's speed (decisions take no
simulated time); the machine and load are printed anyway. Instances: random:16x16:0.15 with
--agents robots, seeds from the evaluation range (mapf_gpt_core.constants.EVALUATE_SEEDS, at
an offset no other job uses); nothing here was tuned on them.
Writes results.csv, summary.md and robots.png into --out.

`--ros` runs the same comparison over real DDS instead (inside the loopback namespace:
`bash scripts/netns.sh .venv/bin/python benchmarks/bench_robots.py --ros`): `mapf-gpt fleet
--world robots --fake-robots` per row, fake robots in their own processes on the wall clock,
one policy process per core; its times include everything a deployment pays (transport,
decisions on this machine under its load). Writes ros_results.csv, ros_summary.md, ros.png.
"""
from __future__ import annotations

import argparse
import csv
import os
import sys
import time
from pathlib import Path

import numpy as np

from machine import description, header, load_average

from mapf_gpt_core.commands.options import DEFAULT_WEIGHTS
from mapf_gpt_core.constants import EVALUATE_SEEDS
from mapf_gpt_core.fake_robots import FakeRobotOptions, FakeRobots
from mapf_gpt_core.instances import make_instance
from mapf_gpt_core.policy import Policy
from mapf_gpt_core.robot_rollout import robot_rollout
from mapf_gpt_core.robot_world import ExecutionOptions

SEED_OFFSET = 7_310_000  # inside EVALUATE_SEEDS, past what `evaluate --seed 0..99` draws
MAP = "random:16x16:0.15"
MODES = {"dependency graph": None, "lockstep": 1e9}


def commit() -> str:
    import subprocess

    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, cwd=Path(__file__).resolve().parent).stdout.strip() or "?"
    except OSError:
        return "?"


def add_robot_arguments(p: argparse.ArgumentParser) -> None:
    """The fleet and its delays (this benchmark's and bench_robots_lifelong.py's)."""
    p.add_argument("--instances", type=int, default=8)
    p.add_argument("--agents", type=int, default=24)
    p.add_argument("--delay-probs", default="0,0.1,0.3")
    p.add_argument("--delay-min", type=float, default=0.5)
    p.add_argument("--delay-max", type=float, default=3.0)
    p.add_argument("--move-time", type=float, default=1.0)
    p.add_argument("--report-wait", type=float, default=1.5,
                   help="seconds a step waits for the robots it sent (above --move-time: "
                        "on-time robots are waited for, late ones are not)")


def write_rows(path: Path, rows: list[dict]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_robot_arguments(p)
    p.add_argument("--max-steps", type=int, default=128)
    p.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "robots"))
    p.add_argument("--ros", action="store_true", help="over real DDS (see the module docstring)")
    p.add_argument("--from-csv", action="store_true",
                   help="redraw summary.md's table and the plot from OUT/results.csv, run nothing")
    args = p.parse_args(argv)
    probs = [float(x) for x in args.delay_probs.split(",")]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.from_csv:
        with open(out / "results.csv") as f:
            rows = [{k: (float(v) if k == "delay_prob" else v if k == "execution" else
                         float(v) if "." in v else int(v)) for k, v in r.items()}
                    for r in csv.DictReader(f)]
        text = (out / "summary.md").read_text()
        head = text.split("| delay prob |", 1)[0]
        (out / "summary.md").write_text(head + summarize(rows, probs) + "\n" + NOTES)
        plot(rows, probs, out / "robots.png")
        print(summarize(rows, probs))
        return 0
    print(header(), flush=True)
    if args.ros:
        return run_ros(args, probs, out)
    started = time.time()
    rows = []
    seeds = [EVALUATE_SEEDS.start + SEED_OFFSET + i for i in range(args.instances)]
    total = len(probs) * len(MODES) * len(seeds)
    done = 0
    for prob in probs:
        for mode, wait in MODES.items():
            for i, seed in enumerate(seeds):
                instance = make_instance(MAP, args.agents, seed)
                behaviour = FakeRobotOptions(delay_prob=prob, delay_min=args.delay_min,
                                             delay_max=args.delay_max, move_time=args.move_time)
                robots = FakeRobots(instance.starts, behaviour, seed=i)
                options = ExecutionOptions(report_wait=wait or args.report_wait,
                                           robot_timeout=60.0, drain_timeout=120.0)
                world = robot_rollout(instance, Policy(DEFAULT_WEIGHTS, device="cpu", greedy=True),
                                      robots, max_steps=args.max_steps, shield="cs-pibt",
                                      options=options, dt=0.05)
                m = world.metrics(world.clock)
                rows.append({"delay_prob": prob, "execution": mode, "seed": seed,
                             "success": int(m["CSR"]), "makespan_s": round(m["makespan_s"], 3),
                             "steps": m["ep_length"], "moves": m["moves_done"],
                             "throughput_moves_per_s": round(m["throughput_moves_per_s"], 4),
                             "late_arrivals": m["late_arrivals"],
                             "delayed_moves": robots.delayed})
                done += 1
                print(f"[{done}/{total}] p={prob} {mode} seed {seed}: success {m['CSR']:.0f}, "
                      f"makespan {m['makespan_s']:.1f} s, {m['ep_length']} steps, "
                      f"{m['throughput_moves_per_s']:.2f} moves/s", flush=True)
    write_rows(out / "results.csv", rows)
    table = summarize(rows, probs)
    summary = (f"# Robots in the loop: throughput and makespan against delay probability\n\n"
               f"`benchmarks/bench_robots.py --instances {args.instances} --agents {args.agents} "
               f"--delay-probs {args.delay_probs}` ({time.strftime('%Y-%m-%d')}, commit "
               f"{commit()}): {MAP}, "
               f"{args.agents} robots, the shipped weights (greedy) with the CS-PIBT shield; a move "
               f"takes {args.move_time:g} s, a late one starts {args.delay_min:g}-{args.delay_max:g} s "
               f"later; report wait {args.report_wait:g} s; at most {args.max_steps} decisions. "
               f"Simulated robot seconds (decisions take none). Machine: {description()}; load "
               f"average {load_average()} (measured in {time.time() - started:.0f} s of wall "
               f"time).\n\n")
    (out / "summary.md").write_text(summary + table + "\n" + NOTES)
    print(table)
    plot(rows, probs, out / "robots.png")
    return 0


NOTES = """
Reading it: `lockstep` waits for every robot each step, so its decisions are the in-process
episode's whatever the delays (the same step counts at every probability, and the same two
instances unsolved within 128 decisions: the policy's own failures), and every late move
stretches the whole fleet's step. The dependency graph decides again once the on-time robots
have arrived; a robot that is late, or that follows another into the cell it is leaving (two
move times, above the 1.5 s wait), is decided for later, so its decisions differ from the
episode's even without delays (which is also why it solved the two instances lockstep did not:
not a property of the rule, a different sequence of decisions). Throughput counts completed
moves per simulated second over each whole episode, unsolved ones included.
"""


def common_solved(rows, prob) -> set:
    """Seeds solved by every execution at this delay probability (makespans compare there)."""
    sets = [{r["seed"] for r in rows if r["delay_prob"] == prob and r["execution"] == mode
             and r["success"]} for mode in MODES]
    return set.intersection(*sets)


def run_ros(args, probs, out: Path) -> int:
    """Each row one `mapf-gpt fleet --world robots --fake-robots` run (wall clock)."""
    import json
    import subprocess
    import tempfile

    repo = Path(__file__).resolve().parents[1]
    started = time.time()
    rows = []
    seeds = [EVALUATE_SEEDS.start + SEED_OFFSET + i for i in range(args.instances)]
    total, done = len(probs) * len(MODES) * len(seeds), 0
    for prob in probs:
        for mode, wait in MODES.items():
            for i, seed in enumerate(seeds):
                with tempfile.TemporaryDirectory() as tmp:
                    output = Path(tmp) / "out.json"
                    argv = [sys.executable, "-m", "mapf_gpt_core.cli", "fleet", "--world", "robots",
                            "--fake-robots", "--agents", str(args.agents), "--map", MAP,
                            "--seed", str(seed), "--shield", "cs-pibt", "--greedy",
                            "--max-steps", str(args.max_steps),
                            "--report-wait", str(wait or args.report_wait),
                            "--robot-timeout", "60", "--drain-timeout", "120",
                            "--move-time", str(args.move_time), "--delay-prob", str(prob),
                            "--delay-min", str(args.delay_min), "--delay-max", str(args.delay_max),
                            "--heartbeat", "0.5", "--output", str(output)]
                    proc = subprocess.run(argv, cwd=repo, capture_output=True, text=True,
                                          timeout=3600)
                    if proc.returncode != 0 or not output.exists():
                        print(proc.stdout[-2000:], proc.stderr[-2000:], file=sys.stderr)
                        return 1
                    record = json.loads(output.read_text())
                m = record["metrics"]
                rows.append({"delay_prob": prob, "execution": mode, "seed": seed,
                             "success": int(m["CSR"]), "makespan_s": round(m["makespan_s"], 3),
                             "steps": m["ep_length"], "moves": m["moves_done"],
                             "throughput_moves_per_s": round(m["throughput_moves_per_s"], 4),
                             "late_arrivals": m["late_arrivals"],
                             "startup_s": round(record.get("startup_seconds") or 0.0, 2)})
                done += 1
                print(f"[{done}/{total}] p={prob} {mode} seed {seed}: success {m['CSR']:.0f}, "
                      f"makespan {m['makespan_s']:.1f} s, {m['ep_length']} steps, "
                      f"{m['throughput_moves_per_s']:.2f} moves/s; load "
                      f"{os.getloadavg()[0]:.1f}", flush=True)
    write_rows(out / "ros_results.csv", rows)
    table = summarize(rows, probs)
    (out / "ros_summary.md").write_text(
        f"# Robots in the loop over DDS: throughput and makespan against delay probability\n\n"
        f"`benchmarks/bench_robots.py --ros --instances {args.instances} --agents {args.agents} "
        f"--delay-probs {args.delay_probs} --move-time {args.move_time:g} --report-wait "
        f"{args.report_wait:g}` ({time.strftime('%Y-%m-%d')}, commit {commit()}): {MAP}, "
        f"{args.agents} fake robots in their own process, the shipped weights (greedy) with the "
        f"CS-PIBT shield, policy processes per core; a move takes {args.move_time:g} s, a late one "
        f"starts {args.delay_min:g}-{args.delay_max:g} s later. Wall-clock seconds from step 0. "
        f"Machine: {description()}; load average {load_average()} (at the end; measured in "
        f"{time.time() - started:.0f} s).\n\n" + table + "\n")
    print(table)
    plot(rows, probs, out / "ros.png")
    return 0


def summarize(rows, probs) -> str:
    lines = ["| delay prob | execution | success | makespan s (mean over the instances both "
             "solved) | decision steps (mean) | throughput moves/s (mean, all) |",
             "|---|---|---|---|---|---|"]
    for prob in probs:
        both = common_solved(rows, prob)
        for mode in MODES:
            sel = [r for r in rows if r["delay_prob"] == prob and r["execution"] == mode]
            ok = [r for r in sel if r["success"]]
            mk = [r["makespan_s"] for r in sel if r["seed"] in both]
            lines.append(f"| {prob:g} | {mode} | {len(ok)}/{len(sel)} | "
                         f"{np.mean(mk) if mk else float('nan'):.1f} ({len(mk)}) | "
                         f"{np.mean([r['steps'] for r in sel]):.1f} | "
                         f"{np.mean([r['throughput_moves_per_s'] for r in sel]):.2f} |")
    return "\n".join(lines)


def plot(rows, probs, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for mode, marker in zip(MODES, "os"):
        mk, tp = [], []
        for prob in probs:
            sel = [r for r in rows if r["delay_prob"] == prob and r["execution"] == mode]
            both = common_solved(rows, prob)
            ok = [r["makespan_s"] for r in sel if r["seed"] in both]
            mk.append(np.mean(ok) if ok else np.nan)
            tp.append(np.mean([r["throughput_moves_per_s"] for r in sel]))
        axes[0].plot(probs, mk, marker=marker, label=mode)
        axes[1].plot(probs, tp, marker=marker, label=mode)
    axes[0].set(xlabel="probability that a move is late", ylabel="makespan (s, instances both solved)")
    axes[1].set(xlabel="probability that a move is late", ylabel="throughput (moves / s)")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    sys.exit(main())
