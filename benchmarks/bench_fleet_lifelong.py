"""Memory of a long lifelong ROS fleet: the simulator's resident memory at steps 100, 1,000
and 10,000 (it notes them itself: result["lifelong"]["resident_mb"]), and the throughput.

The policy nodes run a random tiny model, sampled (so that agents wander and keep reaching
goals). A lifelong fleet keeps no trajectory and no per-step log in RAM; with `--stream` every step
goes to a JSON-lines file as it happens. Flat memory means the 1,000 and 10,000-step figures
agree. Run inside the loopback-only namespace:

    bash scripts/netns.sh .venv/bin/python benchmarks/bench_fleet_lifelong.py [--steps 10000]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from machine import header, load_average

REPO = Path(__file__).resolve().parents[1]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--steps", type=int, default=10000)
    p.add_argument("--agents", type=int, default=8)
    p.add_argument("--map", default="random:16x16:0.2")
    p.add_argument("--stream", action="store_true", help="also stream every step to a file")
    p.add_argument("--out", default=None, help="append the table to this Markdown file")
    args = p.parse_args(argv)
    from mapf_gpt_core.checkpoint import save_checkpoint
    from mapf_gpt_core.model import random_model

    before = header()
    with tempfile.TemporaryDirectory() as tmp:
        weights = save_checkpoint(Path(tmp) / "w.pt", random_model("tiny", seed=1), note="bench")
        out = Path(tmp) / "out.json"
        cmd = [sys.executable, "-m", "mapf_gpt_core.cli", "fleet", "--map", args.map,
               "--agents", str(args.agents), "--max-steps", str(args.steps), "--lifelong",
               "--weights", str(weights), "--shards", "1", "--output", str(out)]
        if args.stream:
            cmd += ["--stream", str(Path(tmp) / "steps.jsonl")]
        t0 = time.time()
        proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True)
        wall = time.time() - t0
        if proc.returncode != 0:
            print(proc.stdout[-3000:], proc.stderr[-3000:])
            return 1
        record = json.loads(out.read_text())
    m, life = record["metrics"], record["lifelong"]
    rss = life["resident_mb"]
    lines = [f"{before}; load average after: {load_average()}",
             "", "| steps | agents | map | stream | RSS @100 | RSS @1,000 | RSS @10,000 | throughput | "
             "mean step ms | wall s |", "|---|---|---|---|---|---|---|---|---|---|",
             f"| {m['ep_length']} | {args.agents} | {args.map} | {'yes' if args.stream else 'no'} | "
             f"{rss.get('100', '-')} MiB | {rss.get('1000', '-')} MiB | {rss.get('10000', '-')} MiB | "
             f"{m['avg_throughput']:.3f} | {m['mean_step_latency_ms']:.2f} | {wall:.0f} |"]
    text = "\n".join(lines)
    print(text)
    if args.out:
        with open(args.out, "a") as f:
            f.write(text + "\n\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
