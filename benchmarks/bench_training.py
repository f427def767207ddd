"""Training throughput: the full `mapf-gpt train` loop against a bare forward+backward loop.

The bare loop is the floor: one fixed in-memory batch, forward, cross-entropy, backward, AdamW
step, nothing else. The full loop adds everything training really does: batches gathered from
memory-mapped shards, uint8 -> int64 conversion, LR schedule, gradient clipping, logging.
Budget: the full loop within 1.5x of the bare loop's time per sample.

    .venv/bin/python benchmarks/bench_training.py [--presets tiny,2M] [--batch-size 256] [--steps 30]
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from mapf_gpt_core import fileio
from mapf_gpt_core.model import GPT, preset

from training import shards
from training import train as tr
from training.train_config import TrainConfig


def bare(preset_name: str, batch: int, steps: int) -> float:
    torch.manual_seed(0)
    model = GPT(preset(preset_name)).train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    x = torch.randint(0, 67, (batch, 256))
    y = torch.randint(0, 5, (batch,))
    for _ in range(3):  # warm-up
        F.cross_entropy(model(x), y).backward()
        opt.step()
        opt.zero_grad(set_to_none=True)
    times = []
    for _ in range(steps):
        t = time.perf_counter()
        F.cross_entropy(model(x), y).backward()
        opt.step()
        opt.zero_grad(set_to_none=True)
        times.append(time.perf_counter() - t)
    return batch / statistics.median(times)


def full(preset_name: str, batch: int, steps: int, data: Path, out: Path) -> float:
    p = argparse.ArgumentParser()
    tr.add_arguments(p)
    args = p.parse_args(["--data", str(data), "--out", str(out), "--preset", preset_name,
                         "--batch-size", str(batch), "--max-steps", str(steps + 3), "--log-interval", "1",
                         "--eval-interval", "0", "--checkpoint-interval", str(10**9),
                         "--checkpoint-minutes", "1e9", "--warmup-steps", "2"])
    tr.train(TrainConfig.from_args(args))
    log = [json.loads(line) for line in open(out / "log.jsonl")]
    rates = [r["samples_per_s"] for r in log if r["event"] == "train"][3:]  # skip warm-up steps
    return statistics.median(rates)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--presets", default="tiny,small,2M", help="model presets to measure")
    ap.add_argument("--batch-size", type=int, default=128, help="micro-batch size")
    ap.add_argument("--steps", type=int, default=15, help="timed steps per measurement")
    ap.add_argument("--rows", type=int, default=200_000, help="rows of the synthetic memory-mapped dataset")
    ap.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    a = ap.parse_args()
    if a.threads:
        torch.set_num_threads(a.threads)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "data"
        rng = np.random.default_rng(0)
        manifest = shards.empty_manifest({"benchmark": True})
        per = a.rows // 4
        for i in range(4):
            t = rng.integers(0, 67, (per, 256), dtype=np.uint8)
            act = rng.integers(0, 5, per, dtype=np.uint8)
            manifest["splits"]["train"]["shards"].append(shards.write_shard(root, "train", i, t, act))
        fileio.atomic_write_json(root / shards.MANIFEST, shards.update_counts(manifest))
        print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, batch {a.batch_size}, "
              f"{a.rows:,} memory-mapped rows")
        print("| preset | params | bare fwd+bwd+AdamW samples/s | full train loop samples/s | full / bare time |")
        print("| --- | --- | --- | --- | --- |")
        for name in a.presets.split(","):
            params = sum(p.numel() for p in GPT(preset(name)).parameters())
            b = bare(name, a.batch_size, a.steps)
            f = full(name, a.batch_size, a.steps, root, Path(tmp) / f"run_{name}")
            print(f"| {name} | {params:,} | {b:,.0f} | {f:,.0f} | {b / f:.2f}x |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
