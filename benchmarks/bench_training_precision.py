"""Training step speed by precision on CPU: float32, the old bf16 autocast, and the default.

One training step as `mapf-gpt train` runs it (forward under the precision's autocast,
cross-entropy on float32 logits, backward, gradient clipping, AdamW) on a fixed random batch,
for each preset and batch size, in four modes:

    float32   `--dtype float32`: no autocast
    autocast  bf16 autocast with PyTorch's own attention everywhere (the old `--dtype bfloat16`,
              whose bf16 flash-attention backward is slower than float32's)
    kernel    bf16 autocast with mapf_gpt_core.attention's float32 flash-kernel backward (the
              default until the compiled backward; what the default falls back to without a
              C++ compiler)
    default   `--dtype auto` on a CPU with native bf16: bf16 autocast with mapf_gpt_core.attention's
              compiled bf16 backward of the packed projection (compiled in the warm-up step)

The modes run interleaved (float32, autocast, default, float32, ...) so that a load that
changes during the run hits all of them alike; the table gives medians over the repetitions
of wall-clock samples/s, CPU seconds per step (user + system of this process, less sensitive
to other jobs) and the default's speed-up over float32 on both. The load average is printed
before and after.

    .venv/bin/python benchmarks/bench_training_precision.py [--presets tiny,small,2M] [--batches 128,256] [--reps 5]
"""
from __future__ import annotations

import argparse
import contextlib
import os
import statistics
import sys
import time

import torch
import torch.nn.functional as F

from machine import header, load_average

from mapf_gpt_core import attention as attention_module
from mapf_gpt_core import model as model_module
from mapf_gpt_core.allocator import keep_freed_memory
from mapf_gpt_core.model import GPT, preset
from mapf_gpt_core.policy import native_bf16

MODES = ("float32", "autocast", "kernel", "default")


def _plain_sdpa(q, k, v, dropout_p=0.0):
    return F.scaled_dot_product_attention(q, k, v, attn_mask=None, dropout_p=dropout_p, is_causal=False)


def _plain_packed_sdpa(qkv, n_head, dropout_p=0.0):
    return attention_module.merge_heads(_plain_sdpa(*attention_module._split_qkv(qkv, n_head), dropout_p))


@contextlib.contextmanager
def _attention_of(mode: str):
    """The old model called SDPA directly: 'autocast' puts that call back for its steps;
    'kernel' turns the compiled backward off for its steps."""
    if mode == "kernel":
        compiled = attention_module._compiled_packed_backward
        attention_module._compiled_packed_backward = False
        try:
            yield
        finally:
            attention_module._compiled_packed_backward = compiled
        return
    if mode != "autocast":
        yield
        return
    own = model_module.attention, model_module.packed_attention
    model_module.attention, model_module.packed_attention = _plain_sdpa, _plain_packed_sdpa
    try:
        yield
    finally:
        model_module.attention, model_module.packed_attention = own


class Trainer:
    """One model + optimizer per mode, stepped on the same batch (as training.train does)."""

    def __init__(self, preset_name: str, mode: str, batch: torch.Tensor, target: torch.Tensor):
        torch.manual_seed(0)
        self.mode = mode
        self.model = GPT(preset(preset_name)).train()
        self.optimizer = torch.optim.AdamW(self.model.parameters(), lr=1e-4, betas=(0.9, 0.95), weight_decay=0.1)
        self.autocast = torch.autocast("cpu", dtype=torch.bfloat16, enabled=mode != "float32")
        self.batch, self.target = batch, target
        self.wall: list[float] = []
        self.cpu: list[float] = []

    def step(self, record: bool = True) -> None:
        t0, c0 = time.perf_counter(), _cpu_seconds()
        with _attention_of(self.mode):
            with self.autocast:
                logits = self.model(self.batch)
            F.cross_entropy(logits.float(), self.target).backward()
        torch.nn.utils.clip_grad_norm_(self.model.parameters(), 1.0)
        self.optimizer.step()
        self.optimizer.zero_grad(set_to_none=True)
        if record:
            self.wall.append(time.perf_counter() - t0)
            self.cpu.append(_cpu_seconds() - c0)


def _cpu_seconds() -> float:
    t = os.times()
    return t.user + t.system


def measure(preset_name: str, batch_size: int, reps: int) -> dict[str, Trainer]:
    g = torch.Generator().manual_seed(1)
    x = torch.randint(0, 67, (batch_size, 256), generator=g)
    y = torch.randint(0, 5, (batch_size,), generator=g)
    trainers = {m: Trainer(preset_name, m, x, y) for m in MODES}
    for t in trainers.values():
        t.step(record=False)  # warm-up: first-call allocations and kernel selection
    for _ in range(reps):
        for t in trainers.values():
            t.step()
    return trainers


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--presets", default="tiny,small,2M", help="model presets")
    ap.add_argument("--batches", default="128,256", help="batch sizes")
    ap.add_argument("--reps", type=int, default=5, help="timed steps per mode (interleaved)")
    ap.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    a = ap.parse_args()
    if a.threads:
        torch.set_num_threads(a.threads)
    keep_freed_memory()  # as training.train does
    print(header())
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, native bf16: "
          f"{native_bf16(torch.device('cpu'))}", flush=True)
    print(f"medians of {a.reps} interleaved steps per mode")
    print()
    print("| preset | batch | float32 samples/s | autocast samples/s | kernel samples/s | default samples/s "
          "| default / float32 | float32 CPU s/step | kernel CPU s/step | default CPU s/step | default / float32 (CPU) |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for name in a.presets.split(","):
        for batch in (int(b) for b in a.batches.split(",")):
            trainers = measure(name, batch, a.reps)
            rate = {m: batch / statistics.median(t.wall) for m, t in trainers.items()}
            cpu = {m: statistics.median(t.cpu) for m, t in trainers.items()}
            print(f"| {name} | {batch} | {rate['float32']:,.1f} | {rate['autocast']:,.1f} | {rate['kernel']:,.1f} "
                  f"| {rate['default']:,.1f} | **{rate['default'] / rate['float32']:.2f}x** | {cpu['float32']:.2f} "
                  f"| {cpu['kernel']:.2f} | {cpu['default']:.2f} | {cpu['float32'] / cpu['default']:.2f}x |",
                  flush=True)
    print()
    print(f"load average after: {load_average()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
