"""Checkpoint files in MAPF-GPT's layout: read, checked, written atomically.

Layout (MAPF-GPT's `train.py`): a torch file holding a dict with `model` (state dict; the
`_orig_mod.` prefix that torch.compile adds and DDP's `module.` are tolerated) and
`model_args` (the GPTConfig fields), plus any training metadata beside them (`optimizer`,
`iter_num`, `best_val_loss`, `config`, ...). Files are read with `weights_only=True`, so a
file never runs code, and every defect is reported as one CheckpointError naming the file.
"""
from __future__ import annotations

import hashlib
import io
import os
import pickle
import zipfile
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn as nn

from mapf_gpt_core.errors import MapfGptError
from mapf_gpt_core.fileio import atomic_write, file_digest
from mapf_gpt_core.constants import NUM_TOKENS, VOCAB_SIZE
from mapf_gpt_core.model import GPT, GPTConfig, unwrap

# Prefixes that wrappers add to state-dict keys: torch.compile and DistributedDataParallel.
_WRAPPER_PREFIXES = ("_orig_mod.", "module.")

# The largest sizes a file's model_args may claim. Past them even the empty (meta-device)
# module tree that the tensors are checked against takes long to build; the largest
# published MAPF-GPT (85M) has 12 layers of width 768 and 12 heads.
MAX_SIZES = {"n_layer": 256, "n_embd": 16384, "n_head": 1024}

# The only tensors a state dict may hold: dense, strided CPU-loadable storage of the float
# dtypes the model computes in. Sparse, quantized, meta, nested and float8 tensors are
# refused before any value is looked at (torch's own checks crash on several of them).
WEIGHT_DTYPES = (torch.float32, torch.float16, torch.bfloat16)

# The largest magnitude a weight may have. Trained MAPF-GPT weights stay far below it (the
# shipped 2M model's largest is 1.27); past this bound the products of a forward pass
# overflow to inf and the softmax to NaN, so a file holding such values is refused at load.
MAX_ABS_WEIGHT = 1e4

# The largest checkpoint file read: the 85M MAPF-GPT with its optimizer state is about 1 GB.
MAX_CHECKPOINT_BYTES = 8 << 30


class CheckpointError(MapfGptError, ValueError):
    """A weights file that cannot be used: missing, unreadable, foreign, or mismatched."""


def strip_wrapper_prefix(state_dict: dict) -> dict:
    """Remove the `_orig_mod.` (torch.compile) and `module.` (DDP) key prefixes."""
    out = {}
    for key, value in state_dict.items():
        changed = True
        while changed:
            changed = False
            for prefix in _WRAPPER_PREFIXES:
                if key.startswith(prefix):
                    key, changed = key[len(prefix):], True
        out[key] = value
    return out


def state_dict_digest(state_dict: dict) -> str:
    """sha256 over names, dtypes, shapes and bytes of a state dict, in sorted key order."""
    h = hashlib.sha256()
    for key in sorted(state_dict):
        t = state_dict[key].detach().to("cpu").contiguous()
        h.update(f"{key}|{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


@dataclass
class Checkpoint:
    """A checkpoint file read and checked: the model (eval mode) plus everything beside it."""

    model: GPT
    config: GPTConfig
    metadata: dict
    sha256: str


def _torch_load(path: Path, map_location) -> object:
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as exc:
        # weights_only refuses arbitrary pickled objects: a foreign or unsafe file. Keep the
        # line that names the offending global, not torch's advice to disable the check.
        lines = [ln.strip() for ln in str(exc).splitlines() if "global" in ln.lower()]
        detail = f" ({lines[0]})" if lines else ""
        raise CheckpointError(f"{path}: not a weights-only torch checkpoint: it holds Python "
                              f"objects other than tensors and plain data{detail}") from exc
    except (RuntimeError, EOFError, OSError, zipfile.BadZipFile, ValueError, KeyError,
            IndexError, TypeError, AttributeError) as exc:
        text = str(exc).strip().splitlines()
        detail = f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__
        raise CheckpointError(f"{path}: not a readable torch checkpoint, truncated or "
                              f"corrupt? ({detail})") from exc


def _config_from_args(path: Path, args: object) -> GPTConfig:
    if not isinstance(args, dict):
        raise CheckpointError(f"{path}: 'model_args' must be a dict, got {type(args).__name__}")
    missing = [k for k in ("n_layer", "n_head", "n_embd") if k not in args]
    if missing:
        raise CheckpointError(f"{path}: 'model_args' lacks {', '.join(missing)}")
    try:
        config = GPTConfig.from_dict(args)
    except (TypeError, ValueError) as exc:
        raise CheckpointError(f"{path}: invalid 'model_args': {exc}") from exc
    if config.vocab_size != VOCAB_SIZE or config.block_size != NUM_TOKENS:
        raise CheckpointError(
            f"{path}: model has vocab_size={config.vocab_size}, block_size={config.block_size}, "
            f"but the MAPF-GPT tokenizer needs vocab_size={VOCAB_SIZE}, "
            f"block_size={NUM_TOKENS}")
    for name, limit in MAX_SIZES.items():
        if getattr(config, name) > limit:
            raise CheckpointError(f"{path}: model_args {name}={getattr(config, name)} is beyond the "
                                  f"limit {limit}")
    return config


_SHAPES: dict[tuple, dict] = {}  # per config: a process that reads one checkpoint for many nodes
CPU_SHAPES_PARAMS = 32_000_000  # up to ~this many parameters the shapes come from a CPU build


def _expected_shapes(config: GPTConfig) -> dict[str, torch.Size]:
    """Every tensor name and shape of a model with `config`, once per config. A small model
    is built on the CPU with torch's random state saved and restored (so reading a checkpoint
    draws nothing from it); a large one on the meta device (parameters without storage), which
    costs seconds of one-time set-up in a fresh process but allocates nothing."""
    key = tuple(sorted(vars(config).items()))
    if key not in _SHAPES:
        approx = 12 * config.n_layer * config.n_embd ** 2 + (config.vocab_size + config.block_size) * config.n_embd
        if approx <= CPU_SHAPES_PARAMS:
            with torch.random.fork_rng(devices=[]):
                _SHAPES[key] = {k: v.shape for k, v in GPT(config).state_dict().items()}
        else:
            with torch.device("meta"):
                _SHAPES[key] = {k: v.shape for k, v in GPT(config).state_dict().items()}
    return dict(_SHAPES[key])


def _check_state_dict(path: Path, config: GPTConfig, state: object) -> dict:
    """The file's state dict, normalised, once its names and shapes are those of `config`
    (so that building the model allocates no more than the file holds)."""
    if not isinstance(state, dict) or not all(isinstance(k, str) for k in state):
        raise CheckpointError(f"{path}: 'model' is not a state dict")
    state = strip_wrapper_prefix(state)
    bad = [k for k, v in state.items() if not isinstance(v, torch.Tensor)]
    if bad:
        raise CheckpointError(f"{path}: state dict entries are not tensors: {bad[:3]}")
    kinds = [f"{k} ({_tensor_kind(v)})" for k, v in state.items() if _tensor_kind(v) is not None]
    if kinds:
        raise CheckpointError(f"{path}: only dense float32/float16/bfloat16 tensors are "
                              f"accepted, found {', '.join(kinds[:3])}")
    # Old nanoGPT runs (no flash attention) saved the causal-mask buffer `attn.bias`; it is
    # not a parameter of the non-causal model and is ignored when bias=False.
    if not config.bias:
        state = {k: v for k, v in state.items() if not k.endswith(".attn.bias")}
    # Tied weights: accept a file that holds only one of the two names.
    wte, head = "transformer.wte.weight", "lm_head.weight"
    if wte in state and head not in state:
        state[head] = state[wte]
    elif head in state and wte not in state:
        state[wte] = state[head]
    elif wte in state and head in state and (
            state[wte].shape != state[head].shape or not torch.equal(state[wte], state[head])):
        raise CheckpointError(f"{path}: {wte} and {head} differ, but the model ties them")
    expected = _expected_shapes(config)
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    if missing or unexpected:
        parts = []
        if missing:
            parts.append(f"missing {len(missing)} keys (e.g. {missing[:3]})")
        if unexpected:
            parts.append(f"unexpected {len(unexpected)} keys (e.g. {unexpected[:3]})")
        raise CheckpointError(f"{path}: state dict does not match a MAPF-GPT model with "
                              f"{config}: " + "; ".join(parts))
    shapes = [f"{k}: file {tuple(state[k].shape)} vs model_args {tuple(v)}"
              for k, v in expected.items() if state[k].shape != v]
    if shapes:
        raise CheckpointError(f"{path}: tensor shapes do not match model_args: {shapes[:3]}")
    nonfinite = [k for k, v in state.items() if not torch.isfinite(v).all()]
    if nonfinite:
        raise CheckpointError(f"{path}: non-finite values (NaN/inf) in {nonfinite[:3]}")
    huge = [f"{k} (|w| up to {float(v.abs().max()):.3g})" for k, v in state.items()
            if v.numel() and float(v.abs().max()) > MAX_ABS_WEIGHT]
    if huge:
        raise CheckpointError(f"{path}: weights beyond the sane magnitude {MAX_ABS_WEIGHT:g} "
                              f"(a forward pass would overflow): {huge[:3]}")
    return state


def _tensor_kind(t: torch.Tensor) -> str | None:
    """None for a dense strided tensor of a WEIGHT_DTYPES dtype, else what it is instead."""
    if t.is_meta or t.device.type == "meta":
        return "meta tensor, no data"
    if t.layout != torch.strided or t.is_sparse:
        return f"layout {str(t.layout).replace('torch.', '')}"
    if getattr(t, "is_nested", False):
        return "nested tensor"
    if t.is_quantized:
        return f"quantized {str(t.dtype).replace('torch.', '')}"
    if type(t) not in (torch.Tensor, torch.nn.Parameter):
        return f"tensor subclass {type(t).__name__}"
    if t.dtype not in WEIGHT_DTYPES:
        return f"dtype {str(t.dtype).replace('torch.', '')}"
    return None


def _check_file(path: Path) -> None:
    if not path.exists():
        raise CheckpointError(f"{path}: no such weights file")
    if not path.is_file():
        raise CheckpointError(f"{path}: not a regular file")
    size = path.stat().st_size
    if size > MAX_CHECKPOINT_BYTES:
        raise CheckpointError(f"{path}: {size:,} bytes, more than the {MAX_CHECKPOINT_BYTES:,} "
                              f"bytes a weights file may have")


def _load_dict(path: Path, map_location) -> dict:
    data = _torch_load(path, map_location)
    if not isinstance(data, dict) or "model" not in data or "model_args" not in data:
        keys = sorted(map(str, data)) if isinstance(data, dict) else type(data).__name__
        raise CheckpointError(f"{path}: not a MAPF-GPT checkpoint (expected a dict with "
                              f"'model' and 'model_args', found {keys})")
    return data


def read_raw_checkpoint(path: str | os.PathLike, map_location="cpu") -> dict:
    """The checkpoint's dict as stored ('model' state dict, 'model_args', training metadata such
    as 'optimizer'), read weights-only; no model is built. Raises CheckpointError."""
    path = Path(path)
    _check_file(path)
    return _load_dict(path, map_location)


def read_checkpoint(path: str | os.PathLike, map_location="cpu") -> Checkpoint:
    """Read, check and build a checkpoint. Raises CheckpointError with the reason."""
    path = Path(path)
    _check_file(path)
    sha = file_digest(path)
    data = _load_dict(path, map_location)
    config = _config_from_args(path, data["model_args"])
    state = _check_state_dict(path, config, data["model"])
    model = GPT(config)  # only now: its tensors are exactly the file's, checked above
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:  # whatever the checks above missed is still this file's fault
        raise CheckpointError(f"{path}: its tensors do not load into the model: "
                              f"{str(exc).strip().splitlines()[0]}") from exc
    model.to(map_location if map_location is not None else "cpu")
    model.eval()
    metadata = {k: v for k, v in data.items() if k not in ("model", "model_args")}
    return Checkpoint(model=model, config=config, metadata=metadata, sha256=sha)


def load_checkpoint(path: str | os.PathLike, map_location="cpu") -> GPT:
    """The model of a MAPF-GPT checkpoint file, in eval mode, on `map_location`."""
    return read_checkpoint(path, map_location).model


_PLAIN = (type(None), bool, int, float, str, torch.Tensor, torch.dtype, torch.device, torch.Size)


def _check_loadable(value, where: str) -> None:
    """Refuse metadata that torch.load(weights_only=True) could not read back."""
    if isinstance(value, _PLAIN):
        return
    if isinstance(value, (list, tuple, set)):
        for i, v in enumerate(value):
            _check_loadable(v, f"{where}[{i}]")
        return
    if isinstance(value, dict):
        for k, v in value.items():
            _check_loadable(k, f"{where} key")
            _check_loadable(v, f"{where}[{k!r}]")
        return
    raise ValueError(f"checkpoint metadata {where} is a {type(value).__name__}, which "
                     f"weights-only loading cannot read; convert it to plain Python/tensors")


def save_checkpoint(path: str | os.PathLike, model: nn.Module, **metadata) -> Path:
    """Write `model` in MAPF-GPT's layout ({'model', 'model_args', **metadata}), atomically:
    the file appears complete or not at all, so a policy hot-reloading it never sees half."""
    gpt = unwrap(model)
    reserved = {"model", "model_args"} & set(metadata)
    if reserved:
        raise ValueError(f"metadata may not use the reserved keys {sorted(reserved)}")
    for key, value in metadata.items():
        _check_loadable(value, repr(key))
    state = {k: v.detach().to("cpu").clone() for k, v in gpt.state_dict().items()}
    # Keep the tie visible to torch.save (one storage), as nanoGPT files have it.
    state["lm_head.weight"] = state["transformer.wte.weight"]
    checkpoint = {"model": state, "model_args": gpt.config.to_dict(), **metadata}
    buffer = io.BytesIO()
    torch.save(checkpoint, buffer)
    return atomic_write(path, lambda f: f.write(buffer.getbuffer()))
