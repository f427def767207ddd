"""`mapf-gpt train`: behavioural cloning of the expert's action from 256 observation tokens.

Cross-entropy on the 5 action logits of the last position, AdamW, linear warmup then cosine decay,
gradient accumulation and clipping, bf16 autocast where the device supports it, periodic
validation loss (and optionally rollout CSR), atomic checkpoints in MAPF-GPT's layout, exact
resume (model, optimizer, step, data position), and DDP with the same script:

    torchrun --nproc_per_node 8 -m training.train --data DIR --out RUN ...   (NCCL on GPUs, gloo on CPU)
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import time
from pathlib import Path

DESCRIPTION = __doc__.split("\n\n")[0] + (
    " Data: a dataset folder from `mapf-gpt generate` (uses its train/val splits), a folder of "
    "MAPF-GPT .arrow files, or one .arrow file; all are memory-mapped, so they may exceed RAM. "
    "Re-running the same command with --resume auto continues an interrupted run exactly. "
    "DDP: launch this module with torchrun (`torchrun --nproc_per_node N -m training.train ...`).")

CHECKPOINT_NAME = "ckpt.pt"
BEST_NAME = "best.pt"


def add_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("data")
    g.add_argument("--data", required=False, help="training data: dataset folder (manifest.json), folder of .arrow files, or an .arrow file")
    g.add_argument("--val-data", default=None, help="validation data (same forms as --data); default: the 'val' split of --data when it has one")
    g.add_argument("--mix-data", default=None, help="a second training set (comma-separated datasets, e.g. DDG data) that fills --mix-fraction of every batch")
    g.add_argument("--mix-fraction", type=float, default=0.25, help="share of each batch drawn from --mix-data (0.25 = MAPF-GPT-DDG's 1:3 mix of new and original data)")
    g.add_argument("--mix-sources", type=int, default=8, help="shards shuffled together at a time (bounds loader memory, mixes shards)")
    g = p.add_argument_group("model")
    g.add_argument("--preset", default="2M", help="model size from mapf_gpt_core.model.PRESETS (e.g. 2M); ignored when resuming")
    g.add_argument("--n-layer", type=int, default=None, help="override the preset's number of transformer layers")
    g.add_argument("--n-head", type=int, default=None, help="override the preset's number of attention heads")
    g.add_argument("--n-embd", type=int, default=None, help="override the preset's embedding width")
    g.add_argument("--dropout", type=float, default=None, help="override the preset's dropout")
    g.add_argument("--init-from", default=None, help="start from these weights (fine-tuning): fresh optimizer and step 0")
    g = p.add_argument_group("optimisation")
    g.add_argument("--batch-size", type=int, default=256, help="micro-batch size per process")
    g.add_argument("--grad-accum", type=int, default=1, help="micro-batches per optimizer step (per process)")
    g.add_argument("--max-steps", type=int, default=10000, help="optimizer steps in total (the cosine schedule ends here)")
    g.add_argument("--max-minutes", type=float, default=None, help="stop cleanly (with a checkpoint) after this many minutes of this process")
    g.add_argument("--steps-this-run", type=int, default=None, help="stop cleanly (with a checkpoint) after this many steps of this process; --resume auto continues")
    g.add_argument("--lr", type=float, default=6e-4, help="peak learning rate")
    g.add_argument("--min-lr", type=float, default=6e-5, help="learning rate at the end of the cosine decay")
    g.add_argument("--warmup-steps", type=int, default=200, help="linear warmup steps from 0 to --lr")
    g.add_argument("--weight-decay", type=float, default=0.1, help="AdamW weight decay, applied to weight matrices and embeddings (parameters with 2+ dims), not to biases or norms")
    g.add_argument("--beta1", type=float, default=0.9, help="AdamW beta1")
    g.add_argument("--beta2", type=float, default=0.95, help="AdamW beta2")
    g.add_argument("--grad-clip", type=float, default=1.0, help="clip the global gradient norm to this (0 disables)")
    g.add_argument("--dtype", choices=["auto", "float32", "bfloat16"], default="auto",
                   help="autocast dtype; auto = bfloat16 on a CUDA device that supports it, else float32")
    g.add_argument("--compile", action="store_true", help="torch.compile the model (worth it on GPUs)")
    g.add_argument("--seed", type=int, default=0, help="seed for the initial weights and the data order")
    g = p.add_argument_group("run, logging and checkpoints")
    g.add_argument("--out", default="runs/bc", help="run folder: ckpt.pt (latest, resumable), best.pt (best val loss), log.jsonl")
    g.add_argument("--resume", default=None, help="checkpoint to continue from (model, optimizer, step, data position); 'auto' = OUT/ckpt.pt if it exists")
    g.add_argument("--log-interval", type=int, default=10, help="steps between log lines")
    g.add_argument("--eval-interval", type=int, default=200, help="steps between validation-loss evaluations (0: only at the end)")
    g.add_argument("--eval-batches", type=int, default=20, help="validation micro-batches per evaluation (always the same ones)")
    g.add_argument("--checkpoint-interval", type=int, default=200, help="steps between checkpoints (also written at every evaluation and at the end)")
    g.add_argument("--checkpoint-minutes", type=float, default=10.0, help="also checkpoint when this many minutes passed since the last one")
    g.add_argument("--rollout-interval", type=int, default=0, help="steps between rollout evaluations (CSR/ISR/SoC on a small held-out set); 0 disables")
    g.add_argument("--rollout-instances", type=int, default=8, help="instances per map kind in the rollout evaluation during training")
    g.add_argument("--device", default=None, help="torch device (default: cuda:LOCAL_RANK when available, else cpu)")
    g.add_argument("--threads", type=int, default=None, help="torch intra-op CPU threads (default: torch's choice)")
    g.add_argument("--backend", default=None, help="torch.distributed backend under torchrun (default: nccl on CUDA, gloo on CPU)")
    g.add_argument("--export", nargs=2, metavar=("CKPT", "WEIGHTS"), default=None,
                   help="instead of training: write CKPT's model alone (no optimizer) to WEIGHTS, a small file for shipping")


# ----------------------------------------------------------------------------- helpers

def lr_at(step: int, args) -> float:
    """Linear warmup to args.lr, then cosine decay to args.min_lr at args.max_steps."""
    if args.warmup_steps > 0 and step < args.warmup_steps:
        return args.lr * (step + 1) / args.warmup_steps
    if step >= args.max_steps:
        return args.min_lr
    span = max(1, args.max_steps - args.warmup_steps)
    ratio = (step - args.warmup_steps) / span
    return args.min_lr + 0.5 * (1.0 + math.cos(math.pi * ratio)) * (args.lr - args.min_lr)


def export_weights(src: Path, dst: Path) -> None:
    """Keep only the model (and descriptive metadata) of a training checkpoint."""
    from mapf_gpt_core.checkpoint import read_checkpoint, save_checkpoint

    ckpt = read_checkpoint(src)
    keep = {k: ckpt.metadata[k] for k in ("iter_num", "best_val_loss", "config", "train_stats")
            if k in ckpt.metadata}
    save_checkpoint(dst, ckpt.model, **keep)


def build_model(args):
    import dataclasses

    from mapf_gpt_core.model import GPT, PRESETS

    if args.preset not in PRESETS:
        raise ValueError(f"unknown preset {args.preset!r}; choose one of {sorted(PRESETS)}")
    overrides = {k: v for k, v in (("n_layer", args.n_layer), ("n_head", args.n_head),
                                   ("n_embd", args.n_embd), ("dropout", args.dropout)) if v is not None}
    config = dataclasses.replace(PRESETS[args.preset], **overrides)
    return GPT(config)


def make_optimizer(model, args, fused: bool):
    import torch

    decay = [p for p in model.parameters() if p.requires_grad and p.dim() >= 2]
    no_decay = [p for p in model.parameters() if p.requires_grad and p.dim() < 2]
    groups = [{"params": decay, "weight_decay": args.weight_decay}, {"params": no_decay, "weight_decay": 0.0}]
    kwargs = {"fused": True} if fused else {}
    return torch.optim.AdamW(groups, lr=args.lr, betas=(args.beta1, args.beta2), **kwargs)


class _Logger:
    def __init__(self, out: Path | None):
        self.file = open(out / "log.jsonl", "a") if out is not None else None

    def __call__(self, record: dict, text: str | None = None) -> None:
        if text:
            print(text, flush=True)
        if self.file:
            self.file.write(json.dumps(record) + "\n")
            self.file.flush()


# ----------------------------------------------------------------------------- the loop

def train(args) -> dict:
    """Run (or resume) training; return a summary dict. Usable from Python as well as the CLI."""
    import numpy as np
    import torch
    import torch.distributed as dist
    import torch.nn.functional as F
    from mapf_gpt_core.checkpoint import CheckpointError, load_checkpoint, read_checkpoint, save_checkpoint

    from training.loader import BatchLoader, open_sources
    from training.shards import DatasetError

    # --- distributed setup (torchrun sets RANK / WORLD_SIZE / LOCAL_RANK)
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    ddp = world_size > 1
    if args.device:
        device = torch.device(args.device)
    elif torch.cuda.is_available():
        device = torch.device(f"cuda:{local_rank}")
    else:
        device = torch.device("cpu")
    if device.type == "cuda":
        torch.cuda.set_device(device)
    if ddp:
        backend = args.backend or ("nccl" if device.type == "cuda" else "gloo")
        dist.init_process_group(backend=backend)
    master = rank == 0
    if args.threads:
        torch.set_num_threads(args.threads)

    out = Path(args.out)
    if master:
        out.mkdir(parents=True, exist_ok=True)
    log = _Logger(out if master else None)

    try:
        # --- data
        if not args.data:
            raise DatasetError("--data is required (a dataset folder, a folder of .arrow files or an .arrow file)")
        train_sources = open_sources(args.data, "train")
        val_spec = args.val_data
        if val_spec is None and (Path(args.data) / "manifest.json").exists():
            from training.shards import read_manifest
            if read_manifest(args.data)["splits"].get("val", {}).get("shards"):
                val_spec = args.data
        val_sources = open_sources(val_spec, "val") if val_spec else None
        if args.mix_data:
            from training.loader import mixed_loader, open_many
            loader = mixed_loader(train_sources, open_many(args.mix_data, "train"), args.batch_size,
                                  args.mix_fraction, seed=args.seed, rank=rank,
                                  world_size=world_size, mix_sources=args.mix_sources)
        else:
            loader = BatchLoader(train_sources, args.batch_size, seed=args.seed, rank=rank,
                                 world_size=world_size, mix_sources=args.mix_sources)

        # --- model, optimizer, state
        resume = args.resume
        if resume == "auto":
            resume = str(out / CHECKPOINT_NAME) if (out / CHECKPOINT_NAME).exists() else None
        torch.manual_seed(args.seed)
        raw = None
        if resume:
            ckpt = read_checkpoint(resume)
            model, raw = ckpt.model, ckpt.metadata
        elif args.init_from:
            model = load_checkpoint(args.init_from)
        else:
            model = build_model(args)
        model.to(device)
        model.train()
        optimizer = make_optimizer(model, args, fused=device.type == "cuda")
        step, best_val = 0, float("inf")
        samples_seen = 0
        elapsed_before = 0.0
        if raw is not None:
            if "optimizer" not in raw:
                raise CheckpointError(f"{resume} holds weights only (no optimizer state): use --init-from to fine-tune from it")
            optimizer.load_state_dict(raw["optimizer"])
            step = int(raw.get("iter_num", 0))
            best_val = float(raw.get("best_val_loss", float("inf")))
            stats = raw.get("train_stats", {})
            samples_seen = int(stats.get("samples_seen", 0))
            elapsed_before = float(stats.get("train_seconds", 0.0))
            ls = raw.get("loader_state")
            if ls:
                if int(ls.get("num_samples", -1)) != loader.num_samples or int(ls.get("seed", -1)) != args.seed:
                    log({"event": "warning"}, f"warning: the data or seed differ from the checkpoint's "
                        f"({ls.get('num_samples')} samples, seed {ls.get('seed')}); the data order restarts")
                else:
                    loader.load_state_dict(ls)
        n_params = sum(p.numel() for p in model.parameters())

        dtype = {"float32": torch.float32, "bfloat16": torch.bfloat16}.get(args.dtype)
        if args.dtype == "auto":
            dtype = torch.bfloat16 if device.type == "cuda" and torch.cuda.is_bf16_supported() else torch.float32
        autocast = torch.autocast(device_type=device.type, dtype=dtype, enabled=dtype != torch.float32)

        raw_model = model
        fwd_model = torch.compile(model) if args.compile else model
        if ddp:
            from torch.nn.parallel import DistributedDataParallel as DDP
            fwd_model = DDP(fwd_model, device_ids=[local_rank] if device.type == "cuda" else None)

        if master:
            log({"event": "start", "step": step, "params": n_params, "world_size": world_size,
                 "train_samples": loader.num_samples, "device": str(device), "dtype": str(dtype),
                 "resumed_from": resume, "args": {k: v for k, v in vars(args).items() if k != "func"}},
                f"train: {n_params:,} parameters, {loader.num_samples:,} training samples, world size "
                f"{world_size}, device {device}, dtype {dtype}, starting at step {step}"
                + (f" (resumed from {resume})" if resume else ""))

        def to_device(batch):
            tokens, actions = batch
            x = torch.from_numpy(tokens).to(device, non_blocking=True).long()
            y = torch.from_numpy(actions).to(device, non_blocking=True).long()
            return x, y

        @torch.no_grad()
        def validation() -> dict:
            raw_model.eval()
            total, correct, n = 0.0, 0, 0
            vloader = BatchLoader(val_sources, args.batch_size, seed=12345, drop_last=False)
            for i, batch in enumerate(vloader):
                if i >= args.eval_batches or (i >= vloader.batches_per_epoch()):
                    break
                x, y = to_device(batch)
                with autocast:
                    logits = raw_model(x)
                total += F.cross_entropy(logits.float(), y, reduction="sum").item()
                correct += int((logits.argmax(-1) == y).sum())
                n += len(y)
            raw_model.train()
            return {"val_loss": total / max(n, 1), "val_acc": correct / max(n, 1), "val_samples": n}

        def save(path_name: str, extra: dict | None = None) -> None:
            meta = {"optimizer": optimizer.state_dict(), "iter_num": step, "best_val_loss": best_val,
                    "loader_state": loader.state_dict(),
                    "train_stats": {"samples_seen": samples_seen, "train_seconds": elapsed_before + (time.time() - t_start)},
                    "config": {k: v for k, v in vars(args).items() if isinstance(v, (int, float, str, bool, type(None)))}}
            meta.update(extra or {})
            save_checkpoint(out / path_name, raw_model, **meta)

        stop = {"flag": False}

        def _on_signal(signum, frame):
            stop["flag"] = True

        old_handler = signal.signal(signal.SIGTERM, _on_signal) if master or ddp else None

        first_step = step
        data_iter = iter(loader)
        t_start = time.time()
        t_log, samples_log = time.time(), 0
        t_ckpt = time.time()
        last_val = None
        last_rollout = None
        loss_value = float("nan")
        while step < args.max_steps:
            lr = lr_at(step, args)
            for group in optimizer.param_groups:
                group["lr"] = lr
            loss_sum = torch.zeros((), device=device)
            for micro in range(args.grad_accum):
                x, y = to_device(next(data_iter))
                sync = (not ddp) or micro == args.grad_accum - 1
                ctx = fwd_model.no_sync() if ddp and not sync else _null()
                with ctx:
                    with autocast:
                        logits = fwd_model(x)
                    loss = F.cross_entropy(logits.float(), y) / args.grad_accum
                    loss.backward()
                loss_sum += loss.detach()
            if args.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(raw_model.parameters(), args.grad_clip)
            optimizer.step()
            optimizer.zero_grad(set_to_none=True)
            step += 1
            n_batch = args.batch_size * args.grad_accum * world_size
            samples_seen += n_batch
            samples_log += n_batch

            # stopping conditions are agreed by all ranks so that DDP never hangs
            want_stop = (stop["flag"] or (args.max_minutes is not None and time.time() - t_start > 60 * args.max_minutes)
                         or (args.steps_this_run is not None and step - first_step >= args.steps_this_run))
            if ddp:
                flag = torch.tensor([1.0 if want_stop else 0.0], device=device)
                dist.all_reduce(flag, op=dist.ReduceOp.MAX)
                want_stop = bool(flag.item())

            if master and (step % args.log_interval == 0 or step == args.max_steps):
                loss_value = loss_sum.item()
                now = time.time()
                sps = samples_log / max(now - t_log, 1e-9)
                log({"event": "train", "step": step, "loss": loss_value, "lr": lr, "samples_per_s": sps,
                     "samples_seen": samples_seen, "time": now},
                    f"step {step}/{args.max_steps}  loss {loss_value:.4f}  lr {lr:.2e}  {sps:,.0f} samples/s")
                t_log, samples_log = now, 0

            at_end = step >= args.max_steps or want_stop
            do_eval = val_sources is not None and ((args.eval_interval and step % args.eval_interval == 0) or at_end)
            do_rollout = args.rollout_interval and (step % args.rollout_interval == 0 or at_end)
            if master:
                if do_eval:
                    last_val = validation()
                    improved = last_val["val_loss"] < best_val
                    best_val = min(best_val, last_val["val_loss"])
                    log({"event": "val", "step": step, **last_val},
                        f"step {step}: val loss {last_val['val_loss']:.4f}  val acc {last_val['val_acc']:.3f}"
                        + ("  (best)" if improved else ""))
                    if improved:
                        save(BEST_NAME, {"val": last_val})
                if do_rollout:
                    from training.evaluate import evaluate_model_quick
                    raw_model.eval()
                    last_rollout = evaluate_model_quick(raw_model, device, args.rollout_instances)
                    raw_model.train()
                    log({"event": "rollout", "step": step, **last_rollout},
                        f"step {step}: rollout " + "  ".join(f"{k} {v:.3f}" for k, v in last_rollout.items()))
                if at_end or do_eval or step % args.checkpoint_interval == 0 or \
                        time.time() - t_ckpt > 60 * args.checkpoint_minutes:
                    save(CHECKPOINT_NAME)
                    t_ckpt = time.time()
            if want_stop:
                break

        train_seconds = time.time() - t_start
        summary = {"step": step, "params": n_params, "samples_seen": samples_seen,
                   "train_seconds_this_run": train_seconds, "loss": loss_value,
                   "best_val_loss": best_val, "last_val": last_val, "last_rollout": last_rollout,
                   "world_size": world_size, "checkpoint": str(out / CHECKPOINT_NAME)}
        if master:
            # make sure the final state is on disk even when the last step was not a checkpoint step
            if not (out / CHECKPOINT_NAME).exists():
                save(CHECKPOINT_NAME)
            rate = (step - first_step) * args.batch_size * args.grad_accum * world_size / max(train_seconds, 1e-9)
            summary["samples_per_s"] = rate
            log({"event": "end", **summary},
                f"done: step {step}, best val loss {best_val:.4f}, {rate:,.0f} samples/s over this run")
        if old_handler is not None:
            signal.signal(signal.SIGTERM, old_handler)
        return summary
    finally:
        if ddp and dist.is_initialized():
            dist.destroy_process_group()


class _null:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def main(args: argparse.Namespace) -> int:
    from mapf_gpt_core.checkpoint import CheckpointError

    from training.shards import DatasetError

    try:
        if args.export:
            export_weights(Path(args.export[0]), Path(args.export[1]))
            print(f"wrote weights of {args.export[0]} to {args.export[1]}")
            return 0
        train(args)
    except (DatasetError, CheckpointError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    _parser = argparse.ArgumentParser(prog="python -m training.train", description=DESCRIPTION,
                                      formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_arguments(_parser)
    sys.exit(main(_parser.parse_args()))
