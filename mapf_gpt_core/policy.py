"""The MAPF-GPT policy: tokens in, actions out, batched, with hot-swappable weights.

Sampling follows the reference inference (mapf_gpt/inference.py + GPT.act): softmax over the
first 5 logits of the last position, the rest masked out, then `torch.multinomial` on the
full-width (vocab_size) probability row with a `torch.Generator` seeded once. Drawing on the
full-width row consumes the generator exactly as the reference does, so with equal logits and
seed the two give the same actions. `greedy=True` takes the argmax instead.

Speed (see benchmarks/bench_policy.py): the model's forward already skips the dead work of the
final block; on top of that we run under torch.inference_mode, in bf16 autocast where the
hardware has native bf16 (AMX / AVX512-BF16 CPUs, bf16-capable GPUs), with optional
torch.compile and thread count.
"""
from __future__ import annotations

import contextlib
import copy
import os
import threading
from typing import Union

import numpy as np
import torch
import torch.nn.functional as F

from mapf_gpt_core import NUM_ACTIONS
from mapf_gpt_core.allocator import keep_freed_memory
from mapf_gpt_core.checkpoint import CheckpointError, read_checkpoint, state_dict_digest
from mapf_gpt_core.errors import MapfGptError, OptionError
from mapf_gpt_core.model import GPT, unwrap

# Activations are freed and reallocated every call: keep them in the heap (no page faults).
keep_freed_memory()

ID_LENGTH = 12  # hex characters of sha256 kept in checkpoint_id
# "bfloat16": autocast (fp32 weights, LayerNorm and residual stream; bf16 matmuls).
# "bfloat16-full": weights and activations in bf16 (faster on CPU, measured in the benchmark).
PRECISIONS = ("auto", "float32", "bfloat16", "bfloat16-full")
# Per-call batch sizes that measured best (benchmarks/results/policy.md): on the 2-core CPU
# the optimised paths were fastest at 256 rows; a GPU wants as many rows as memory allows.
DEFAULT_BATCH_SIZE = {"cpu": 256, "cuda": 8192, "mps": 1024}


class PolicyOutputError(MapfGptError, ArithmeticError):
    """The model's output is not a distribution (non-finite logits): the weights overflow on
    this input. The caller reports it (a command: one line; a node: its log) and acts no
    further on that batch."""


def resolve_device(device: Union[str, torch.device, None] = None) -> torch.device:
    """None -> CUDA, then MPS, then CPU. A named device that is not available is an error."""
    if device is None or str(device) == "auto":
        if torch.cuda.is_available():
            return torch.device("cuda")
        mps = getattr(torch.backends, "mps", None)
        if mps is not None and mps.is_available():
            return torch.device("mps")
        return torch.device("cpu")
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise OptionError(f"invalid device {device!r}: {exc}") from exc
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise OptionError(f"device {device!r} requested but CUDA is not available")
        if dev.index is not None and dev.index >= torch.cuda.device_count():
            raise OptionError(f"device {device!r} requested but only "
                              f"{torch.cuda.device_count()} CUDA device(s) exist")
    elif dev.type == "mps":
        mps = getattr(torch.backends, "mps", None)
        if mps is None or not mps.is_available():
            raise OptionError(f"device {device!r} requested but MPS is not available")
    elif dev.type != "cpu":
        raise OptionError(f"unsupported device {device!r} (use cpu, cuda[:N] or mps)")
    return dev


def native_bf16(device: torch.device) -> bool:
    """Whether bf16 matmuls run natively (fast) on this device."""
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    if device.type == "cpu":
        cpu = torch.cpu
        amx = getattr(cpu, "_is_amx_tile_supported", lambda: False)()
        avx512_bf16 = getattr(cpu, "_is_avx512_bf16_supported", lambda: False)()
        return bool(torch.backends.mkldnn.is_available() and (amx or avx512_bf16))
    return False


def resolve_precision(precision: str, device: torch.device) -> torch.dtype:
    if precision not in PRECISIONS:
        raise OptionError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    if precision == "float32":
        return torch.float32
    if precision in ("bfloat16", "bfloat16-full"):
        if device.type == "mps":
            raise OptionError("bfloat16 is not supported on MPS here; use float32")
        return torch.bfloat16
    # auto: bf16 only where it is native; test_policy/bench measure that decisions agree.
    return torch.bfloat16 if native_bf16(device) else torch.float32


# Odd 64-bit multipliers of the row hash in distinct_rows (fixed: the result never depends on
# them, only how often a collision sends a call down the plain path).
_ROW_HASH = (np.random.default_rng(20261216).integers(1, 2**63, size=4096, dtype=np.uint64)
             | np.uint64(1))


def distinct_rows(tokens: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor] | None:
    """For (N, T) integer tokens on the CPU: (index of one row per distinct row, inverse) with
    tokens[index][inverse] == tokens, or None when every row is distinct. Rows are hashed as
    64-bit words (a few ms for 16,384 rows of bytes; sorting whole rows took 0.13-3 s) and the
    grouping is checked against the rows themselves, so a hash collision only costs the
    shortcut, never a wrong answer."""
    if tokens.device.type != "cpu":
        return None
    rows = tokens.contiguous().numpy()
    if rows.shape[0] < 2 or rows.shape[1] * rows.itemsize % 8:
        return None
    words = rows.view(np.uint64)
    if words.shape[1] > _ROW_HASH.size:
        return None
    hashes = (words * _ROW_HASH[:words.shape[1]]).sum(axis=1, dtype=np.uint64)
    _, index, inverse = np.unique(hashes, return_index=True, return_inverse=True)
    if len(index) == len(rows) or not np.array_equal(words[index][inverse], words):
        return None
    return torch.from_numpy(index), torch.from_numpy(inverse.reshape(-1))


class Policy:
    """`Policy(model_or_checkpoint_path, device=None, greedy=False, seed=0)`.

    `act(tokens (N, 256) uint8/int) -> (N,) int64` actions 0..4, batched by `batch_size`;
    `decide(tokens) -> (actions, probabilities (N, 5))` adds the distribution they come from.
    `load_weights(path)` swaps the model while running (a bad file raises CheckpointError
    and the old model stays). `checkpoint_id` is a sha256 prefix of the weights file, or of
    the state dict for a model given in memory.

    precision: "auto" (bf16 autocast where native, else fp32), "float32", "bfloat16"
    (autocast) or "bfloat16-full" (bf16 weights and activations: fastest on CPU).
    compile: wrap the model with torch.compile (slow first call; worth it for long runs).
    shortcuts: on CPU, compute each distinct token row once and run the model with its
    InferencePlan, built per weights (block 0 looked up in a table, the MLPs in row slices):
    the same logits bit for bit wherever each batch the plain path and the shortcut run holds 12
    rows or more (a batch of 1-11 rows, other than 4 or 8, may differ by up to ~1e-6 on
    AVX2 CPUs: see model.InferencePlan). The plan alone is 1.09-1.19x faster for the shipped weights;
    distinct rows matter in open space (16,384 agents on an empty 2048x2048 map: about half
    the rows are distinct, 2x overall), not on mazes (benchmarks/results/decision.md).
    False runs every row through the plain forward (the yardstick in tests and benchmarks).
    `rows_seen` / `rows_computed` count the observations asked for and the rows the model
    ran on, since construction: their ratio is the share the shortcut left to compute.
    num_threads: set torch's intra-op thread count (process-wide), None leaves it alone.
    """

    def __init__(self, model_or_checkpoint_path: Union[GPT, str, os.PathLike],
                 device: Union[str, torch.device, None] = None, greedy: bool = False,
                 seed: int = 0, batch_size: int | None = None, precision: str = "auto",
                 compile: bool = False, num_threads: int | None = None,
                 shortcuts: bool = True):
        self.device = resolve_device(device)
        self.greedy = bool(greedy)
        self.seed = int(seed)
        self.precision = resolve_precision(precision, self.device)
        self.full_bf16 = precision == "bfloat16-full"
        self.compile = bool(compile)
        self.shortcuts = bool(shortcuts)
        # CPU only: that is where unchanged logits are tested (a GPU's matmul may round a row
        # differently at another row count or in other company).
        self._cpu_shortcuts = self.shortcuts and self.device.type == "cpu"
        if batch_size is None:
            batch_size = DEFAULT_BATCH_SIZE.get(self.device.type, 1024)
        if int(batch_size) <= 0:
            raise OptionError(f"batch_size must be positive, got {batch_size}")
        self.batch_size = int(batch_size)
        if num_threads is not None:
            if int(num_threads) <= 0:
                raise OptionError(f"num_threads must be positive, got {num_threads}")
            torch.set_num_threads(int(num_threads))
        self._lock = threading.RLock()
        self._generator = torch.Generator(device=self.device)
        self._generator.manual_seed(self.seed)
        if isinstance(model_or_checkpoint_path, torch.nn.Module):
            # A private copy: the caller's model (maybe mid-training) keeps its mode/device.
            model = copy.deepcopy(unwrap(model_or_checkpoint_path))
            ident = state_dict_digest(model.state_dict())[:ID_LENGTH]
            self.weights_path = None
        elif isinstance(model_or_checkpoint_path, (str, os.PathLike)):
            ckpt = read_checkpoint(model_or_checkpoint_path, map_location="cpu")
            model, ident = ckpt.model, ckpt.sha256[:ID_LENGTH]
            self.weights_path = os.fspath(model_or_checkpoint_path)
        else:
            raise TypeError("Policy needs a GPT model or a checkpoint path, got "
                            f"{type(model_or_checkpoint_path).__name__}")
        self._model, self._runner, self._plan = self._prepare(model)
        self._checkpoint_id = ident
        self.rows_seen = self.rows_computed = 0

    # ------------------------------------------------------------------ model handling
    def _prepare(self, model: GPT):
        """Move to the device in eval mode; returns (model, callable used for inference, its
        InferencePlan or None)."""
        model = model.to(self.device).eval()
        if self.full_bf16:
            model = model.to(torch.bfloat16)
        runner = torch.compile(model) if self.compile else model
        plan = None
        if self._cpu_shortcuts and model.config.n_layer > 1:
            with torch.inference_mode(), self._autocast():
                plan = model.inference_plan()
        return model, runner, plan

    @property
    def model(self) -> GPT:
        return self._model

    @property
    def config(self):
        return self._model.config

    @property
    def checkpoint_id(self) -> str:
        return self._checkpoint_id

    def load_weights(self, path: Union[str, os.PathLike]) -> str:
        """Replace the model by the checkpoint at `path`; returns the new checkpoint_id.
        Reading and checking happen before the swap, so in-flight `act` calls finish on the
        old model and a bad file (CheckpointError) leaves the policy exactly as it was."""
        ckpt = read_checkpoint(path, map_location="cpu")
        prepared = self._prepare(ckpt.model)
        with self._lock:
            self._model, self._runner, self._plan = prepared
            self._checkpoint_id = ckpt.sha256[:ID_LENGTH]
            self.weights_path = os.fspath(path)
        return self._checkpoint_id

    def set_model(self, model: GPT) -> str:
        """Swap in a copy of an in-memory model (e.g. fresh from training); returns its
        checkpoint_id."""
        model = copy.deepcopy(unwrap(model))
        ident = state_dict_digest(model.state_dict())[:ID_LENGTH]
        prepared = self._prepare(model)
        with self._lock:
            (self._model, self._runner, self._plan), self._checkpoint_id = prepared, ident
            self.weights_path = None
        return ident

    def sibling(self, seed: int) -> "Policy":
        """A policy over this one's prepared model (shared, not copied) with its own sampler
        seeded `seed`, its own lock and counters: the policy nodes of one process share one
        model's memory and set-up. `load_weights` on either swaps only its own model."""
        other = copy.copy(self)
        other.seed = int(seed)
        other._lock = threading.RLock()
        other._generator = torch.Generator(device=self.device)
        other._generator.manual_seed(other.seed)
        other.rows_seen = other.rows_computed = 0
        return other

    def reset(self, seed: int | None = None) -> None:
        """Re-seed the sampling generator (the reference does this per episode)."""
        with self._lock:
            if seed is not None:
                self.seed = int(seed)
            self._generator.manual_seed(self.seed)

    # ------------------------------------------------------------------ inference
    def _autocast(self):
        if self.precision == torch.float32 or self.full_bf16:
            return contextlib.nullcontext()
        return torch.autocast(device_type=self.device.type, dtype=self.precision)

    def _check_tokens(self, tokens) -> torch.Tensor:
        if isinstance(tokens, np.ndarray):
            if not np.issubdtype(tokens.dtype, np.integer):
                raise ValueError(f"tokens must be integers, got dtype {tokens.dtype}")
            tokens = torch.from_numpy(np.ascontiguousarray(tokens))
        elif not isinstance(tokens, torch.Tensor):
            raise ValueError(f"tokens must be a numpy array or torch tensor, "
                             f"got {type(tokens).__name__}")
        if tokens.is_floating_point() or tokens.is_complex() or tokens.dtype == torch.bool:
            raise ValueError(f"tokens must be integers, got dtype {tokens.dtype}")
        config = self._model.config
        if tokens.dim() != 2 or tokens.shape[1] != config.block_size:
            raise ValueError(f"tokens must have shape (N, {config.block_size}), "
                             f"got {tuple(tokens.shape)}")
        if tokens.numel():
            lo, hi = int(tokens.min()), int(tokens.max())
            if lo < 0 or hi >= config.vocab_size:
                raise ValueError(f"token values must be in 0..{config.vocab_size - 1}, "
                                 f"found {lo}..{hi}")
        return tokens

    def _logits_batches(self, tokens: torch.Tensor):
        for start in range(0, tokens.shape[0], self.batch_size):
            chunk = tokens[start:start + self.batch_size].to(self.device, non_blocking=True)
            with self._autocast():
                logits = self._runner(chunk.long(), self._plan)
            yield logits.float()

    def _all_logits(self, tokens: torch.Tensor) -> torch.Tensor:
        """(N, 5) float32 logits. With the shortcuts on CPU each distinct row is computed once:
        a row's logits do not depend on the rows batched with it there in batches of 12 rows or
        more (tested; see model.InferencePlan for smaller ones), and a large
        fleet in open space sees many identical observations."""
        distinct = None
        if self._cpu_shortcuts:  # tokens are checked to be < vocab_size: bytes when that fits
            small = self._model.config.vocab_size <= 256 and tokens.dtype != torch.uint8
            distinct = distinct_rows(tokens.to(torch.uint8) if small else tokens)
        rows = tokens if distinct is None else tokens[distinct[0]]
        self.rows_seen += tokens.shape[0]
        self.rows_computed += rows.shape[0]
        logits = torch.cat(list(self._logits_batches(rows)))
        return logits if distinct is None else logits[distinct[1]]

    def logits(self, tokens) -> np.ndarray:
        """(N, 256) tokens -> (N, 5) float32 action logits (no sampling)."""
        tokens = self._check_tokens(tokens)
        if tokens.shape[0] == 0:
            return np.zeros((0, NUM_ACTIONS), dtype=np.float32)
        with self._lock, torch.inference_mode():
            return self._all_logits(tokens).cpu().numpy()

    def act(self, tokens) -> np.ndarray:
        """(N, 256) tokens -> (N,) int64 actions in 0..4."""
        return self._decide(tokens, want_probabilities=False)[0]

    def decide(self, tokens) -> tuple[np.ndarray, np.ndarray]:
        """(N, 256) tokens -> (actions (N,) int64, probabilities (N, 5) float32): the same
        actions as `act` (drawing the same numbers from the sampler) and the distribution
        they were drawn from (softmax of the same logits; greedy takes its argmax). What a
        collision shield ranks by (mapf_gpt_core.shield)."""
        return self._decide(tokens, want_probabilities=True)

    def _decide(self, tokens, want_probabilities: bool):
        tokens = self._check_tokens(tokens)
        if tokens.shape[0] == 0:
            return np.zeros(0, dtype=np.int64), np.zeros((0, NUM_ACTIONS), dtype=np.float32)
        vocab = self._model.config.vocab_size
        actions, probabilities = [], []
        with self._lock, torch.inference_mode():
            # sampled in the same chunks as the batches, so the generator is drawn alike
            for logits in self._all_logits(tokens).split(self.batch_size):
                self._check_logits(logits)
                softmax = torch.softmax(logits, dim=1)
                if want_probabilities:
                    probabilities.append(softmax)
                if self.greedy:
                    actions.append(torch.argmax(logits, dim=1))
                    continue
                probs = F.pad(softmax, (0, vocab - NUM_ACTIONS))
                actions.append(torch.multinomial(probs, 1, generator=self._generator)[:, 0])
            out = torch.cat(actions).to("cpu", torch.int64)
            dist = torch.cat(probabilities).cpu().numpy() if want_probabilities else None
        return out.numpy(), dist

    def _check_logits(self, logits: torch.Tensor) -> None:
        bad = ~torch.isfinite(logits).all(dim=1)
        if bool(bad.any()):
            raise PolicyOutputError(
                f"checkpoint {self._checkpoint_id}: the policy's output is not a distribution "
                f"(non-finite logits for {int(bad.sum())} of {logits.shape[0]} observations)")

    def __repr__(self) -> str:
        c = self._model.config
        precision = str(self.precision).replace("torch.", "") + ("-full" if self.full_bf16 else "")
        return (f"Policy(layers={c.n_layer}, width={c.n_embd}, device={self.device}, "
                f"precision={precision}, greedy={self.greedy}, "
                f"checkpoint_id={self._checkpoint_id})")


__all__ = ["Policy", "CheckpointError", "PolicyOutputError", "distinct_rows", "resolve_device", "native_bf16",
           "resolve_precision"]
