"""DDG against its baselines: one fine-tuning iteration of each mode from the same weights, the
same number of fresh instances and the same optimizer steps, then the same held-out set.

Each mode is `mapf-gpt ddg --mode MODE --iterations 1` in its own run folder (resumable: a mode
already finished there is only re-scored). Prints a markdown table: new pairs, collection and
fine-tuning time, held-out CSR / ISR on 21x21 POGEMA mazes with 32 agents and 20x20 random
maps with 16 agents (the issue's targets), sampled actions with seed 0.

    .venv/bin/python benchmarks/bench_finetuning.py --weights weights/default.pt --data data/bc_pogema \\
        [--modes ddg,dagger,plain] [--instances 80] [--steps 500] [--eval-instances 16]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from machine import header

from training import ddg


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--weights", default="weights/default.pt")
    p.add_argument("--data", default="data/bc_pogema", help="original data mixed 3:1 into fine-tuning")
    p.add_argument("--out", default="runs/bench_finetuning")
    p.add_argument("--modes", default="ddg,dagger,plain")
    p.add_argument("--instances", type=int, default=80)
    p.add_argument("--steps", type=int, default=500)
    p.add_argument("--eval-instances", type=int, default=16)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--json", default=None)
    a = p.parse_args()

    from training.evaluate import evaluate_model_quick

    def score(weights: str) -> dict:  # the two target rows on the reported held-out set (seed 0)
        return evaluate_model_quick(weights, "cpu", a.eval_instances, seed=0)

    rows = [{"mode": "start", "pairs": 0, "seconds": 0.0, **score(a.weights)}]
    for mode in [m.strip() for m in a.modes.split(",") if m.strip()]:
        parser = argparse.ArgumentParser()
        ddg.add_arguments(parser)
        args = parser.parse_args([
            "--weights", a.weights, "--data", a.data, "--out", str(Path(a.out) / mode), "--mode", mode,
            "--iterations", "1", "--instances", str(a.instances), "--instances-per-shard", "16",
            "--workers", str(a.workers), "--threads", str(a.threads), "--agents", "16,24,32",
            "--maze-ratio", "0.75", "--steps", str(a.steps), "--batch-size", "256", "--lr", "5e-4",
            "--min-lr", "5e-5", "--eval-instances", "0", "--no-progress"])
        t0 = time.time()
        state = ddg.run(args)
        it = state["iterations"][0]
        rows.append({"mode": mode, "pairs": it["samples"], "seconds": it.get("seconds", time.time() - t0),
                     **score(it["weights"])})
        print(json.dumps(rows[-1]), flush=True)

    print(f"\n{header()}; "
          f"{a.instances} instances and {a.steps} steps of batch 256 per mode, held-out "
          f"{a.eval_instances} instances per row, sampled actions\n")
    print("| mode | new pairs | collect + fine-tune s | CSR maze 32 | ISR maze 32 | CSR random 16 | ISR random 16 |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        print(f"| {r['mode']} | {r['pairs']:,} | {r['seconds']:.0f} | {r['CSR_maze32']:.3f} | {r['ISR_maze32']:.3f} "
              f"| {r['CSR_random16']:.3f} | {r['ISR_random16']:.3f} |")
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
