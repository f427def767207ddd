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
"""
from __future__ import annotations

import argparse
import csv
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mapf_gpt_core.commands.options import DEFAULT_WEIGHTS  # noqa: E402
from mapf_gpt_core.constants import EVALUATE_SEEDS  # noqa: E402
from mapf_gpt_core.fake_robots import FakeRobotOptions, FakeRobots  # noqa: E402
from mapf_gpt_core.instances import make_instance  # noqa: E402
from mapf_gpt_core.policy import Policy  # noqa: E402
from mapf_gpt_core.robot_rollout import robot_rollout  # noqa: E402
from mapf_gpt_core.robot_world import ExecutionOptions  # noqa: E402

SEED_OFFSET = 7_310_000  # inside EVALUATE_SEEDS, past what `evaluate --seed 0..99` draws
MAP = "random:16x16:0.15"
MODES = {"dependency graph": None, "lockstep": 1e9}


def machine() -> str:
    model, flags = platform.processor() or "?", set()
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name") and model in ("?", ""):
                model = line.split(":", 1)[1].strip()
            if line.startswith("flags"):
                flags = set(line.split(":", 1)[1].split())
    except OSError:
        pass
    simd = [f for f in ("avx2", "avx512f", "amx_tile") if f in flags]
    return (f"{model}, {os.cpu_count()} CPUs, SIMD {', '.join(simd) or 'none'}; load average "
            + " / ".join(f"{x:.2f}" for x in os.getloadavg()))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--instances", type=int, default=8)
    p.add_argument("--agents", type=int, default=24)
    p.add_argument("--delay-probs", default="0,0.1,0.3")
    p.add_argument("--delay-min", type=float, default=0.5)
    p.add_argument("--delay-max", type=float, default=3.0)
    p.add_argument("--move-time", type=float, default=1.0)
    p.add_argument("--report-wait", type=float, default=1.5,
                   help="seconds a step waits for the robots it sent (above --move-time: "
                        "on-time robots are waited for, late ones are not)")
    p.add_argument("--max-steps", type=int, default=128)
    p.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "robots"))
    args = p.parse_args(argv)
    probs = [float(x) for x in args.delay_probs.split(",")]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"machine: {machine()}", flush=True)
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
    with open(out / "results.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    table = summarize(rows, probs)
    header = (f"# Robots in the loop: throughput and makespan against delay probability\n\n"
              f"`benchmarks/bench_robots.py --instances {args.instances} --agents {args.agents} "
              f"--delay-probs {args.delay_probs}` ({time.strftime('%Y-%m-%d')}): {MAP}, "
              f"{args.agents} robots, the shipped weights (greedy) with the CS-PIBT shield; a move "
              f"takes {args.move_time:g} s, a late one starts {args.delay_min:g}-{args.delay_max:g} s "
              f"later; report wait {args.report_wait:g} s; at most {args.max_steps} decisions. "
              f"Simulated robot seconds (decisions take none). Machine: {machine()} "
              f"(measured in {time.time() - started:.0f} s of wall time).\n\n")
    (out / "summary.md").write_text(header + table + "\n")
    print(table)
    plot(rows, probs, out / "robots.png")
    return 0


def summarize(rows, probs) -> str:
    lines = ["| delay prob | execution | success | makespan s (solved, mean) | steps (mean) | "
             "throughput moves/s (mean) |", "|---|---|---|---|---|---|"]
    for prob in probs:
        for mode in MODES:
            sel = [r for r in rows if r["delay_prob"] == prob and r["execution"] == mode]
            ok = [r for r in sel if r["success"]]
            mk = np.mean([r["makespan_s"] for r in ok]) if ok else float("nan")
            lines.append(f"| {prob:g} | {mode} | {len(ok)}/{len(sel)} | {mk:.1f} | "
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
            ok = [r["makespan_s"] for r in sel if r["success"]]
            mk.append(np.mean(ok) if ok else np.nan)
            tp.append(np.mean([r["throughput_moves_per_s"] for r in sel]))
        axes[0].plot(probs, mk, marker=marker, label=mode)
        axes[1].plot(probs, tp, marker=marker, label=mode)
    axes[0].set(xlabel="probability that a move is late", ylabel="makespan (s, solved)")
    axes[1].set(xlabel="probability that a move is late", ylabel="throughput (moves / s)")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    sys.exit(main())
