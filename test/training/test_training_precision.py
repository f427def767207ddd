"""bf16 training (the default on a CPU with native bf16) follows float32's loss curve.

A small fixed dataset whose action is written in the last token, with 20 % of the labels
redrawn at random (so the loss falls over the run to a floor near 0.64 instead of to 0); the
same model, data order and schedule trained in float32 and in bf16 autocast (with the compiled
attention backward) give the same validation loss at every evaluation within TOLERANCE.
Measured with 300 steps (2026-12-16): bf16 and float32 differed by at most 2e-4 at the five
evaluations, for seed 0 and for seed 1, while the float32 runs of the two seeds differed by
0.030, 0.0008, 0.011, 0.007 and 0.0002 (0.010 on average: the tolerance is a fifth of that).
"""
import json
from pathlib import Path

import numpy as np
import torch

from mapf_gpt_core import fileio
from mapf_gpt_core.policy import native_bf16
from training import shards
from training import train as tr
from training.train_config import TrainConfig

TOLERANCE = 0.002
STEPS = 300
EVAL_INTERVAL = 60


def _noisy_dataset(root: Path) -> None:
    rng = np.random.default_rng(0)
    manifest = shards.empty_manifest({"test": "precision"})
    for split, count in (("train", 4096), ("val", 512)):
        tokens = rng.integers(0, shards.VOCAB_SIZE, (count, shards.NUM_TOKENS), dtype=np.uint8)
        actions = rng.integers(0, shards.NUM_ACTIONS, count)
        tokens[:, -1] = actions + 45  # the 'w u d l r' history letters
        noisy = rng.random(count) < 0.2
        actions[noisy] = rng.integers(0, shards.NUM_ACTIONS, int(noisy.sum()))
        entry = shards.write_shard(root, split, 0, tokens, actions.astype(np.uint8))
        manifest["splits"][split]["shards"].append(entry)
    fileio.atomic_write_json(root / shards.MANIFEST, shards.update_counts(manifest))


def _val_curve(data: Path, out: Path, dtype: str, seed: int = 0) -> list[float]:
    # two layers: the first runs full self-attention (the bf16 path with its compiled backward),
    # the second the last-position shortcut (its float32-kernel backward)
    cfg = TrainConfig(data=str(data), out=str(out), preset="tiny", n_embd=32, batch_size=32,
                      max_steps=STEPS, lr=1e-3, min_lr=1e-4, warmup_steps=10, eval_interval=EVAL_INTERVAL,
                      eval_batches=16, log_interval=EVAL_INTERVAL, checkpoint_interval=10**6, dtype=dtype, seed=seed,
                      threads=1)
    tr.train(cfg)
    records = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    return [r["val_loss"] for r in records if r["event"] == "val"]


def test_auto_trains_in_bf16_exactly_where_bf16_is_native():
    cpu = torch.device("cpu")
    assert tr.resolve_dtype("auto", cpu) == (torch.bfloat16 if native_bf16(cpu) else torch.float32)
    assert tr.resolve_dtype("float32", cpu) == torch.float32
    assert tr.resolve_dtype("bfloat16", cpu) == torch.bfloat16


def test_bf16_training_reaches_float32s_loss_at_every_evaluation(tmp_path):
    _noisy_dataset(tmp_path / "data")
    fp32 = _val_curve(tmp_path / "data", tmp_path / "fp32", "float32")
    bf16 = _val_curve(tmp_path / "data", tmp_path / "bf16", "bfloat16")
    assert len(fp32) == len(bf16) == STEPS // EVAL_INTERVAL
    assert fp32[0] < 0.9 * np.log(shards.NUM_ACTIONS)  # it learns: the curve is not flat at ln 5
    assert fp32[-1] < fp32[0]
    for step, (a, b) in enumerate(zip(fp32, bf16), 1):
        assert abs(a - b) <= TOLERANCE, f"step {EVAL_INTERVAL * step}: float32 {a:.4f}, bf16 {b:.4f}"
