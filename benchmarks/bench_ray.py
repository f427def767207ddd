"""DDG iteration wall time on Ray: synchronous collection vs --async-collect.

Runs the same small `mapf-gpt ddg` loop (the shipped weights, a small BC dataset made first,
--iterations N) with `--backend ray` twice per repetition, synchronous and with
--async-collect, in ABBA order (sync, async, async, sync, ...) so that a load drifting over the
run favours neither, after an untimed one-iteration run that warms the Ray workers up.
Iteration 0 is the same in both (nothing to overlap yet); from iteration 1 on the asynchronous
loop has collected the iteration's data while the previous one fine-tuned. The table gives,
per mode, the median over repetitions of the mean wall time of iterations 1..N-1 and of the
whole run, and the load average before and after.

    .venv/bin/python benchmarks/bench_ray.py [--reps 2] [--iterations 3] [--instances 16] [--steps 150]
"""
from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

from machine import header, load_average

from training import ddg
from training import collection
from training import generate as gen
from training.ray_backend import RaySession

REPO = Path(__file__).resolve().parents[1]
INSTANCE_OPTIONS = ["--agents", "16,24", "--sizes", "17,19,21", "--max-steps", "96"]


def bc_data(root: Path, workers: int) -> None:
    p = argparse.ArgumentParser()
    gen.add_arguments(p)
    settings = gen.settings_from_args(p.parse_args(INSTANCE_OPTIONS + ["--instances-per-shard", "8"]))
    collection.generate(root, settings, shards=2, val_shards=1, workers=workers, progress=False)


def run_once(a, data: Path, out: Path, asynchronous: bool) -> tuple[list[float], float]:
    p = argparse.ArgumentParser()
    ddg.add_arguments(p)
    argv = ["--weights", str(REPO / "weights" / "default.pt"), "--data", str(data), "--out", str(out),
            "--mode", a.mode, "--iterations", str(a.iterations), "--instances", str(a.instances),
            "--instances-per-shard", str(a.instances_per_shard), "--workers", str(a.workers),
            "--steps", str(a.steps), "--batch-size", "64", "--warmup-steps", "10", "--eval-instances", "0",
            "--no-progress", "--backend", "ray", *INSTANCE_OPTIONS]
    if a.threads:
        argv += ["--threads", str(a.threads)]
    if asynchronous:
        argv.append("--async-collect")
    t0 = time.perf_counter()
    state = ddg.run(p.parse_args(argv))
    total = time.perf_counter() - t0
    return [r["seconds"] for r in state["iterations"]], total


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reps", type=int, default=2, help="runs per mode (alternating)")
    ap.add_argument("--iterations", type=int, default=3, help="DDG iterations per run (at least 2)")
    ap.add_argument("--instances", type=int, default=16, help="instances collected per iteration")
    ap.add_argument("--instances-per-shard", type=int, default=4, help="instances per shard (one Ray task)")
    ap.add_argument("--steps", type=int, default=150, help="fine-tuning steps per iteration")
    ap.add_argument("--mode", default="ddg", choices=ddg.MODES, help="ddg mode")
    ap.add_argument("--workers", type=int, default=2, help="CPUs of the local Ray")
    ap.add_argument("--threads", type=int, default=None, help="torch threads of fine-tuning")
    a = ap.parse_args()
    if a.iterations < 2:
        ap.error("--iterations must be at least 2 (iteration 0 has nothing to overlap)")
    print(header())
    print(f"local Ray of {a.workers} CPUs; {a.iterations} iterations of {a.instances} "
          f"instances ({a.instances_per_shard} a shard), {a.steps} fine-tuning steps", flush=True)
    results: dict[str, list] = {"synchronous": [], "asynchronous": []}
    with tempfile.TemporaryDirectory() as tmp, RaySession(a.workers):
        data = Path(tmp) / "bc"
        bc_data(data, a.workers)
        # untimed: the Ray workers load torch and compile the solver once; later runs reuse them
        warm = argparse.Namespace(**{**vars(a), "iterations": 1, "steps": 1})
        run_once(warm, data, Path(tmp) / "warm-up", asynchronous=False)
        for rep in range(a.reps):
            # ABBA: the order flips every repetition, so a load that drifts over the run does
            # not favour the mode that always runs second
            for name in (list(results) if rep % 2 == 0 else list(results)[::-1]):
                load = os.getloadavg()[0]
                out = Path(tmp) / f"{name}_{rep}"
                seconds, total = run_once(a, data, out, name == "asynchronous")
                results[name].append((seconds, total))
                print(f"  {name} run {rep} (load {load:.1f}): iterations " + ", ".join(f"{s:.0f}" for s in seconds)
                      + f" s; whole run {total:.0f} s", flush=True)
                shutil.rmtree(out)
    print()
    print("| collection | iteration 0 (s) | iterations 1.. mean (s) | whole run (s) |")
    print("| --- | ---: | ---: | ---: |")
    for name, runs in results.items():
        first = statistics.median(s[0] for s, _ in runs)
        later = statistics.median(statistics.mean(s[1:]) for s, _ in runs)
        total = statistics.median(t for _, t in runs)
        print(f"| {name} | {first:.0f} | {later:.0f} | {total:.0f} |")
    print()
    print(f"load average after: {load_average()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
