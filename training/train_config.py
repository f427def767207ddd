"""TrainConfig: every option of `mapf-gpt train`, defined once (in the spirit of nanoGPT's
GPTConfig). Its fields make the command's argparse options (`add_options`); `mapf-gpt ddg`
builds one directly for each fine-tuning run. A checkpoint's `config` entry records the
scalar fields of the run that wrote it.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from mapf_gpt_core.config import add_options, from_args, option
from mapf_gpt_core.errors import OptionError

# --help groups, in their order
_DATA = "data"
_MODEL = "model"
_OPTIM = "optimisation"
_RUN = "run, logging and checkpoints"
DTYPES = ("auto", "float32", "bfloat16")


@dataclass
class TrainConfig:
    # data
    data: str | None = option(
        None, "training data: dataset folder (manifest.json), folder of .arrow files, or an .arrow file", group=_DATA)
    val_data: str | None = option(
        None, "validation data (same forms as --data); default: the 'val' split of --data when it has "
        "one", group=_DATA)
    mix_data: str | None = option(
        None, "a second training set (comma-separated datasets, e.g. DDG data) that fills "
        "--mix-fraction of every batch", group=_DATA)
    mix_fraction: float = option(
        0.25, "share of each batch drawn from --mix-data (0.25 = MAPF-GPT-DDG's 1:3 mix of new and "
        "original data)", group=_DATA)
    mix_sources: int = option(
        8, "shards shuffled together at a time (bounds loader memory, mixes shards)", group=_DATA)
    # model
    preset: str = option(
        "2M", "model size from mapf_gpt_core.model.PRESETS (e.g. 2M); ignored when resuming", group=_MODEL)
    n_layer: int | None = option(
        None, "override the preset's number of transformer layers", group=_MODEL)
    n_head: int | None = option(
        None, "override the preset's number of attention heads", group=_MODEL)
    n_embd: int | None = option(
        None, "override the preset's embedding width", group=_MODEL)
    dropout: float | None = option(
        None, "override the preset's dropout", group=_MODEL)
    init_from: str | None = option(
        None, "start from these weights (fine-tuning): fresh optimizer and step 0", group=_MODEL)
    # optimisation
    batch_size: int = option(
        256, "micro-batch size per process", group=_OPTIM)
    grad_accum: int = option(
        1, "micro-batches per optimizer step (per process)", group=_OPTIM)
    max_steps: int = option(
        10000, "optimizer steps in total (the cosine schedule ends here)", group=_OPTIM)
    max_minutes: float | None = option(
        None, "stop cleanly (with a checkpoint) after this many minutes of this process", group=_OPTIM)
    steps_this_run: int | None = option(
        None, "stop cleanly (with a checkpoint) after this many steps of this process; --resume auto "
        "continues", group=_OPTIM)
    lr: float = option(
        0.0006, "peak learning rate", group=_OPTIM)
    min_lr: float = option(
        6e-05, "learning rate at the end of the cosine decay", group=_OPTIM)
    warmup_steps: int = option(
        200, "linear warmup steps from 0 to --lr", group=_OPTIM)
    weight_decay: float = option(
        0.1, "AdamW weight decay, applied to weight matrices and embeddings (parameters with 2+ dims),"
        " not to biases or norms", group=_OPTIM)
    beta1: float = option(
        0.9, "AdamW beta1", group=_OPTIM)
    beta2: float = option(
        0.95, "AdamW beta2", group=_OPTIM)
    grad_clip: float = option(
        1.0, "clip the global gradient norm to this (0 disables)", group=_OPTIM)
    dtype: str = option(
        "auto", "compute dtype of the forward and backward (weights, optimizer state, LayerNorm and the residual "
        "stream stay float32): bfloat16 = bf16 autocast; auto = bfloat16 where bf16 matmuls are native (a CUDA "
        "device that supports it, or a CPU with AMX or AVX512-BF16, where a 2M-preset step costs less CPU time "
        "than float32 at the same loss curve: benchmarks/results/training_precision.md), else float32; "
        "float32 = no autocast", group=_OPTIM, choices=["auto", "float32", "bfloat16"])
    compile: bool = option(
        False, "torch.compile the model (worth it on GPUs)", group=_OPTIM)
    seed: int = option(
        0, "seed for the initial weights and the data order", group=_OPTIM)
    # run, logging and checkpoints
    out: str = option(
        "runs/bc", "run folder: ckpt.pt (latest, resumable), best.pt (best val loss), log.jsonl", group=_RUN)
    resume: str | None = option(
        None, "checkpoint to continue from (model, optimizer, step, data position); 'auto' = "
        "OUT/ckpt.pt if it exists", group=_RUN)
    log_interval: int = option(
        10, "steps between log lines", group=_RUN)
    eval_interval: int = option(
        200, "steps between validation-loss evaluations (0: only at the end)", group=_RUN)
    eval_batches: int = option(
        20, "validation micro-batches per evaluation (always the same ones)", group=_RUN)
    checkpoint_interval: int = option(
        200, "steps between checkpoints (also written at every evaluation and at the end)", group=_RUN)
    checkpoint_minutes: float = option(
        10.0, "also checkpoint when this many minutes passed since the last one", group=_RUN)
    rollout_interval: int = option(
        0, "steps between rollout evaluations (CSR/ISR/SoC on a small held-out set); 0 disables", group=_RUN)
    rollout_instances: int = option(
        8, "instances per map kind in the rollout evaluation during training", group=_RUN)
    device: str | None = option(
        None, "torch device (default: cuda:LOCAL_RANK when available, else cpu)", group=_RUN)
    threads: int | None = option(
        None, "torch intra-op CPU threads (default: torch's choice)", group=_RUN)
    backend: str | None = option(
        None, "torch.distributed backend under torchrun (default: nccl on CUDA, gloo on CPU)", group=_RUN)
    export: list[str] | None = option(
        None, "instead of training: write CKPT's model alone (no optimizer) to WEIGHTS, a small file "
        "for shipping", group=_RUN, nargs=2, metavar=("CKPT", "WEIGHTS"))

    def __post_init__(self):
        at_least = {"mix_sources": 1, "batch_size": 1, "grad_accum": 1, "max_steps": 0, "warmup_steps": 0,
                    "log_interval": 1, "eval_interval": 0, "eval_batches": 1, "checkpoint_interval": 1,
                    "rollout_interval": 0, "rollout_instances": 1, "n_layer": 1, "n_head": 1, "n_embd": 1,
                    "steps_this_run": 1, "threads": 1}
        for name, low in at_least.items():
            value = getattr(self, name)
            if value is not None and value < low:
                raise OptionError(f"--{name.replace('_', '-')} must be at least {low}, got {value}")
        if self.dtype not in DTYPES:
            raise OptionError(f"--dtype must be one of {', '.join(DTYPES)}, got {self.dtype!r}")
        if self.export is not None and len(self.export) != 2:
            raise OptionError(f"--export takes CKPT and WEIGHTS, got {self.export!r}")

    @classmethod
    def add_arguments(cls, parser) -> None:
        add_options(parser, cls)

    @classmethod
    def from_args(cls, args) -> "TrainConfig":
        """From a parsed Namespace (extra attributes, such as the dispatcher's, are ignored)."""
        return from_args(cls, args)

    def scalars(self) -> dict:
        """The plain-valued fields, as a checkpoint's `config` entry stores them."""
        return {k: v for k, v in dataclasses.asdict(self).items()
                if isinstance(v, (int, float, str, bool, type(None)))}

    def replace(self, **changes) -> "TrainConfig":
        return dataclasses.replace(self, **changes)
