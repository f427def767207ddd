"""`mapf-gpt train`: behavioural cloning of the expert's action from 256 observation tokens.

Cross-entropy on the 5 action logits of the last position, AdamW, linear warmup then cosine decay,
gradient accumulation and clipping, bf16 autocast where the device supports it, periodic
validation loss (and optionally rollout CSR), atomic checkpoints in MAPF-GPT's layout, exact
resume (model, optimizer, step, data position), and DDP with the same script:

    torchrun --nproc_per_node 8 -m training.train --data DIR --out RUN ...   (NCCL on GPUs, gloo on CPU)
"""
from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import math
import os
import signal
import sys
import time
from pathlib import Path

from mapf_gpt_core.errors import OptionError
from mapf_gpt_core.fileio import OutputError, atomic_write
from training.curves import CURVES_NAME, plot_curves
from training.train_config import TrainConfig

DESCRIPTION = __doc__.split("\n\n")[0] + (
    " Data: a dataset folder from `mapf-gpt generate` (uses its train/val splits), a folder of "
    "MAPF-GPT .arrow files, or one .arrow file; all are memory-mapped, so they may exceed RAM. "
    "Re-running the same command with --resume auto continues an interrupted run exactly. "
    "DDP: launch this module with torchrun (`torchrun --nproc_per_node N -m training.train ...`).")

CHECKPOINT_NAME = "ckpt.pt"
BEST_NAME = "best.pt"


def add_arguments(p: argparse.ArgumentParser) -> None:
    TrainConfig.add_arguments(p)


# ----------------------------------------------------------------------------- helpers

def lr_at(step: int, cfg: TrainConfig) -> float:
    """Linear warmup to cfg.lr, then cosine decay to cfg.min_lr at cfg.max_steps."""
    if cfg.warmup_steps > 0 and step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    if step >= cfg.max_steps:
        return cfg.min_lr
    span = max(1, cfg.max_steps - cfg.warmup_steps)
    ratio = (step - cfg.warmup_steps) / span
    return cfg.min_lr + 0.5 * (1.0 + math.cos(math.pi * ratio)) * (cfg.lr - cfg.min_lr)


def resolve_dtype(name: str, device):
    """--dtype as a torch dtype. auto: bfloat16 autocast where bf16 matmuls are native (a CUDA
    device that supports it, a CPU with AMX or AVX512-BF16), else float32. On such a CPU the
    bf16 step is faster at the same loss curve (benchmarks/results/training_precision.md,
    test_training_precision); weights, optimizer state, LayerNorm and the residual stream stay
    float32 either way."""
    import torch

    from mapf_gpt_core.policy import native_bf16

    if name == "auto":
        return torch.bfloat16 if native_bf16(device) else torch.float32
    return {"float32": torch.float32, "bfloat16": torch.bfloat16}[name]


def export_weights(src: Path, dst: Path) -> None:
    """Keep only the model (and descriptive metadata) of a training checkpoint."""
    from mapf_gpt_core.checkpoint import read_checkpoint, save_checkpoint

    ckpt = read_checkpoint(src)
    keep = {k: ckpt.metadata[k] for k in ("iter_num", "best_val_loss", "config", "train_stats")
            if k in ckpt.metadata}
    save_checkpoint(dst, ckpt.model, **keep)


def check_resume_agrees(cfg: TrainConfig, resume: str, ckpt) -> None:
    """OptionError when an option that decides the model disagrees with the checkpoint being
    resumed (it would otherwise be silently ignored): --init-from must be the one the run
    started from, and a non-default --preset or any --n-layer/--n-head/--n-embd must describe
    the checkpoint's model."""
    from mapf_gpt_core.model import PRESETS

    started = ckpt.metadata.get("config", {}) if isinstance(ckpt.metadata.get("config"), dict) else {}
    if cfg.init_from is not None:
        before = started.get("init_from")
        if before is None or os.path.realpath(str(before)) != os.path.realpath(cfg.init_from):
            raise OptionError(
                f"--init-from {cfg.init_from} conflicts with resuming {resume}, which "
                + (f"started from {before}" if before else "did not start from --init-from")
                + ": drop one of them (or use another --out)")
    overrides = {k: getattr(cfg, k) for k in ("n_layer", "n_head", "n_embd") if getattr(cfg, k) is not None}
    if not overrides and cfg.preset == TrainConfig.preset:  # nothing said about the model
        return
    base = PRESETS.get(cfg.preset)
    if base is None:
        raise OptionError(f"unknown preset {cfg.preset!r}; choose one of {sorted(PRESETS)}")
    wanted = {k: overrides.get(k, getattr(base, k)) for k in ("n_layer", "n_head", "n_embd")}
    have = {k: getattr(ckpt.config, k) for k in wanted}
    if wanted != have:
        diff = ", ".join(f"{k} {wanted[k]} vs {have[k]}" for k in wanted if wanted[k] != have[k])
        raise OptionError(f"--preset {cfg.preset}" + "".join(f" --{k.replace('_', '-')} {v}" for k, v in overrides.items())
                          + f" conflicts with resuming {resume}, whose model differs ({diff}): the model of a "
                          f"resumed run is the checkpoint's; drop these options or use another --out")


def build_model(cfg: TrainConfig):
    from mapf_gpt_core.model import GPT, PRESETS

    if cfg.preset not in PRESETS:
        raise OptionError(f"unknown preset {cfg.preset!r}; choose one of {sorted(PRESETS)}")
    overrides = {k: v for k, v in (("n_layer", cfg.n_layer), ("n_head", cfg.n_head),
                                   ("n_embd", cfg.n_embd), ("dropout", cfg.dropout)) if v is not None}
    try:  # GPTConfig checks its fields (ValueError) and nothing else here raises
        config = dataclasses.replace(PRESETS[cfg.preset], **overrides)
    except ValueError as exc:
        raise OptionError(f"--preset {cfg.preset} with {overrides}: {exc}") from exc
    return GPT(config)


def make_optimizer(model, cfg: TrainConfig, fused: bool):
    import torch

    decay = [p for p in model.parameters() if p.requires_grad and p.dim() >= 2]
    no_decay = [p for p in model.parameters() if p.requires_grad and p.dim() < 2]
    groups = [{"params": decay, "weight_decay": cfg.weight_decay}, {"params": no_decay, "weight_decay": 0.0}]
    kwargs = {"fused": True} if fused else {}
    return torch.optim.AdamW(groups, lr=cfg.lr, betas=(cfg.beta1, cfg.beta2), **kwargs)


def draw_curves(log_path: Path) -> None:
    """Redraw the run's picture beside its log (0.3-0.8 s for a 7,500-step log here, next to a
    validation every few minutes). A picture that cannot be drawn is a warning: it must never
    stop a run."""
    try:
        plot_curves(log_path, log_path.with_name(CURVES_NAME))
    except (OSError, ValueError, RuntimeError, ImportError) as error:
        # a log or picture it cannot read or write, a record it cannot plot, no matplotlib
        # or no backend for it: a warning, the run goes on
        print(f"warning: {CURVES_NAME} not drawn: {type(error).__name__}: {error}",
              file=sys.stderr, flush=True)


class _Logger:
    def __init__(self, out: Path | None):
        self.path = out / "log.jsonl" if out is not None else None
        self.file = open(self.path, "a") if out is not None else None

    def forget_after(self, step: int) -> None:
        """Drop the records of steps after `step`: a run resumed from a checkpoint at `step`
        trains those steps again, and the log must hold each step once."""
        if self.file is None:
            return
        self.file.close()
        kept = [line for line in self.path.read_text().splitlines(keepends=True)
                if json.loads(line).get("step", 0) <= step]
        atomic_write(self.path, lambda f: f.write("".join(kept).encode()))
        self.file = open(self.path, "a")

    def __call__(self, record: dict, text: str | None = None) -> None:
        if text:
            print(text, flush=True)
        if self.file:
            try:
                self.file.write(json.dumps(record) + "\n")
                self.file.flush()
            except OSError as e:   # a full disk mid-run: one line at the CLI, not a traceback
                raise OutputError(f"cannot write {self.path}: {e.strerror or e}", e.errno) from e


# ----------------------------------------------------------------------------- the loop

def train(cfg: TrainConfig) -> dict:
    """Run (or resume) training; return a summary dict. Usable from Python as well as the CLI."""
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
    if cfg.device:
        try:
            device = torch.device(cfg.device)
        except RuntimeError as exc:
            raise OptionError(f"--device {cfg.device!r}: {exc}") from exc
    elif torch.cuda.is_available():
        device = torch.device(f"cuda:{local_rank}")
    else:
        device = torch.device("cpu")
    if device.type == "cuda":
        torch.cuda.set_device(device)
    if ddp:
        backend = cfg.backend or ("nccl" if device.type == "cuda" else "gloo")
        dist.init_process_group(backend=backend)
    master = rank == 0
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    # every step frees and reallocates the same activations: keep them in the heap instead of
    # faulting them in again (5-10 % of a CPU step; benchmarks/results/training_precision.md)
    from mapf_gpt_core.allocator import keep_freed_memory
    keep_freed_memory()

    out = Path(cfg.out)
    if master:
        out.mkdir(parents=True, exist_ok=True)
    log = _Logger(out if master else None)

    try:
        # --- data
        if not cfg.data:
            raise DatasetError("--data is required (a dataset folder, a folder of .arrow files or an .arrow file)")
        train_sources = open_sources(cfg.data, "train")
        val_spec = cfg.val_data
        if val_spec is None and (Path(cfg.data) / "manifest.json").exists():
            from training.shards import read_manifest
            if read_manifest(cfg.data)["splits"].get("val", {}).get("shards"):
                val_spec = cfg.data
        val_sources = open_sources(val_spec, "val") if val_spec else None
        if cfg.mix_data:
            from training.loader import mixed_loader, open_many
            loader = mixed_loader(train_sources, open_many(cfg.mix_data, "train"), cfg.batch_size,
                                  cfg.mix_fraction, seed=cfg.seed, rank=rank,
                                  world_size=world_size, mix_sources=cfg.mix_sources)
        else:
            loader = BatchLoader(train_sources, cfg.batch_size, seed=cfg.seed, rank=rank,
                                 world_size=world_size, mix_sources=cfg.mix_sources)

        # --- model, optimizer, state
        resume = cfg.resume
        if resume == "auto":
            resume = str(out / CHECKPOINT_NAME) if (out / CHECKPOINT_NAME).exists() else None
        torch.manual_seed(cfg.seed)
        raw = None
        if resume:
            ckpt = read_checkpoint(resume)
            check_resume_agrees(cfg, resume, ckpt)
            model, raw = ckpt.model, ckpt.metadata
        elif cfg.init_from:
            model = load_checkpoint(cfg.init_from)
        else:
            model = build_model(cfg)
        model.to(device)
        model.train()
        optimizer = make_optimizer(model, cfg, fused=device.type == "cuda")
        step, best_val = 0, float("inf")
        samples_seen = 0
        elapsed_before = 0.0
        if raw is not None:
            log.forget_after(int(raw.get("iter_num", 0)))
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
                if int(ls.get("num_samples", -1)) != loader.num_samples or int(ls.get("seed", -1)) != cfg.seed:
                    log({"event": "warning"}, f"warning: the data or seed differ from the checkpoint's "
                        f"({ls.get('num_samples')} samples, seed {ls.get('seed')}); the data order restarts")
                else:
                    loader.load_state_dict(ls)
        n_params = sum(p.numel() for p in model.parameters())

        dtype = resolve_dtype(cfg.dtype, device)
        autocast = torch.autocast(device_type=device.type, dtype=dtype, enabled=dtype != torch.float32)

        raw_model = model
        fwd_model = torch.compile(model) if cfg.compile else model
        if ddp:
            from torch.nn.parallel import DistributedDataParallel as DDP
            fwd_model = DDP(fwd_model, device_ids=[local_rank] if device.type == "cuda" else None)

        if master:
            log({"event": "start", "step": step, "params": n_params, "world_size": world_size,
                 "train_samples": loader.num_samples, "device": str(device), "dtype": str(dtype),
                 "resumed_from": resume, "args": dataclasses.asdict(cfg)},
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
            vloader = BatchLoader(val_sources, cfg.batch_size, seed=12345, drop_last=False)
            for i, batch in enumerate(vloader):
                if i >= cfg.eval_batches or (i >= vloader.batches_per_epoch()):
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
                    "config": cfg.scalars()}
            meta.update(extra or {})
            save_checkpoint(out / path_name, raw_model, **meta)

        stop = {"flag": False}

        def _on_signal(signum, frame):
            stop["flag"] = True

        old_handler = signal.signal(signal.SIGTERM, _on_signal) if master or ddp else None

        first_step = step
        signalled = False
        data_iter = iter(loader)
        t_start = time.time()
        t_log, samples_log = time.time(), 0
        t_ckpt = time.time()
        last_val = None
        last_rollout = None
        loss_value = float("nan")
        while step < cfg.max_steps:
            lr = lr_at(step, cfg)
            for group in optimizer.param_groups:
                group["lr"] = lr
            loss_sum = torch.zeros((), device=device)
            for micro in range(cfg.grad_accum):
                x, y = to_device(next(data_iter))
                sync = (not ddp) or micro == cfg.grad_accum - 1
                ctx = fwd_model.no_sync() if ddp and not sync else contextlib.nullcontext()
                with ctx:
                    with autocast:
                        logits = fwd_model(x)
                    loss = F.cross_entropy(logits.float(), y) / cfg.grad_accum
                    loss.backward()
                loss_sum += loss.detach()
            if cfg.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(raw_model.parameters(), cfg.grad_clip)
            optimizer.step()
            optimizer.zero_grad(set_to_none=True)
            step += 1
            n_batch = cfg.batch_size * cfg.grad_accum * world_size
            samples_seen += n_batch
            samples_log += n_batch

            # stopping conditions are agreed by all ranks so that DDP never hangs
            want_stop = (stop["flag"] or (cfg.max_minutes is not None and time.time() - t_start > 60 * cfg.max_minutes)
                         or (cfg.steps_this_run is not None and step - first_step >= cfg.steps_this_run))
            signalled = stop["flag"]
            if ddp:
                flag = torch.tensor([1.0 if want_stop else 0.0, 1.0 if signalled else 0.0], device=device)
                dist.all_reduce(flag, op=dist.ReduceOp.MAX)
                want_stop, signalled = bool(flag[0].item()), bool(flag[1].item())

            if master and (step % cfg.log_interval == 0 or step == cfg.max_steps):
                loss_value = loss_sum.item()
                now = time.time()
                sps = samples_log / max(now - t_log, 1e-9)
                log({"event": "train", "step": step, "loss": loss_value, "lr": lr, "samples_per_s": sps,
                     "samples_seen": samples_seen, "time": now},
                    f"step {step}/{cfg.max_steps}  loss {loss_value:.4f}  lr {lr:.2e}  {sps:,.0f} samples/s")
                t_log, samples_log = now, 0

            at_end = step >= cfg.max_steps or want_stop
            do_eval = val_sources is not None and ((cfg.eval_interval and step % cfg.eval_interval == 0) or at_end)
            do_rollout = cfg.rollout_interval and (step % cfg.rollout_interval == 0 or at_end)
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
                    if log.path is not None:
                        draw_curves(log.path)
                if do_rollout:
                    from training.evaluate import evaluate_model_quick
                    raw_model.eval()
                    last_rollout = evaluate_model_quick(raw_model, device, cfg.rollout_instances)
                    raw_model.train()
                    log({"event": "rollout", "step": step, **last_rollout},
                        f"step {step}: rollout " + "  ".join(f"{k} {v:.3f}" for k, v in last_rollout.items()))
                if at_end or do_eval or step % cfg.checkpoint_interval == 0 or \
                        time.time() - t_ckpt > 60 * cfg.checkpoint_minutes:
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
            rate = (step - first_step) * cfg.batch_size * cfg.grad_accum * world_size / max(train_seconds, 1e-9)
            summary["samples_per_s"] = rate
            if signalled:  # not done: the same command with --resume auto continues
                log({"event": "stopped", **summary})
                print(f"train: stopped by SIGTERM at step {step} of {cfg.max_steps}; the checkpoint "
                      f"{out / CHECKPOINT_NAME} is saved, --resume auto continues", file=sys.stderr, flush=True)
            else:
                log({"event": "end", **summary},
                    f"done: step {step}, best val loss {best_val:.4f}, {rate:,.0f} samples/s over this run")
        summary["stopped_by_signal"] = signalled
        if old_handler is not None:
            signal.signal(signal.SIGTERM, old_handler)
        if ddp:  # tear down together: a rank that destroyed its group while the master still
            dist.barrier()  # saved was seen to abort (SIGABRT) on a loaded machine
        return summary
    finally:
        if ddp and dist.is_initialized():
            dist.destroy_process_group()


def main(args: argparse.Namespace) -> int:
    from mapf_gpt_core.commands.outputs import check_outputs

    export = args.export or [None, None]
    if export[1] is not None and Path(export[1]).name == CHECKPOINT_NAME:
        raise OptionError(f"--export {export[1]}: an export holds no optimizer or data position, "
                          f"so it cannot resume; it may not be named {CHECKPOINT_NAME} like a run's "
                          f"checkpoint (name it e.g. weights.pt)")
    check_outputs(files={"--export": export[1]},
                  folders={"--out": None if args.export else args.out},
                  inputs={"CKPT of --export": export[0]})
    cfg = TrainConfig.from_args(args)
    if cfg.export:
        export_weights(Path(cfg.export[0]), Path(cfg.export[1]))
        print(f"wrote weights of {cfg.export[0]} to {cfg.export[1]}")
        return 0
    summary = train(cfg)
    return 128 + signal.SIGTERM if summary["stopped_by_signal"] else 0


if __name__ == "__main__":
    from mapf_gpt_core.cli import run_main

    _parser = argparse.ArgumentParser(prog="python -m training.train", description=DESCRIPTION,
                                      formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_arguments(_parser)
    sys.exit(run_main(main, _parser.parse_args()))
