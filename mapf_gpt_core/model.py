"""MAPF-GPT's non-autoregressive transformer and its checkpoint files.

The network is the one of MAPF-GPT (a nanoGPT derivative): token + position embeddings,
pre-norm blocks with *non-causal* self-attention and a 4x GELU MLP, a final LayerNorm and an
output head tied to the token embedding. Parameter names are the reference's, so that public
MAPF-GPT-2M/6M/85M and MAPF-GPT-DDG-2M checkpoints load unchanged and ours load in their code.

The action is read from the logits of the last position restricted to the first 5 vocabulary
entries (token ids 0..4 double as the 5 actions). `GPT.forward` therefore returns only those
5 logits, and computes them the cheap way: in the final block only the last position's query,
attention row and MLP row are needed, everything else of that block is dead work.

Checkpoint layout (MAPF-GPT's `train.py`): a torch file holding a dict with
`model` (state dict; the `_orig_mod.` prefix that torch.compile adds is tolerated) and
`model_args` (the GPTConfig fields), plus any training metadata beside them.
"""
from __future__ import annotations

import dataclasses
import hashlib
import io
import math
import os
import pickle
import zipfile
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.nn as nn
from torch.nn import functional as F

from mapf_gpt_core import NUM_ACTIONS
from mapf_gpt_core.fileio import atomic_write

# The tokenizer's fixed shapes (mapf_gpt_core.tokenizer.VOCAB_SIZE / NUM_TOKENS). Repeated here
# so that importing the model does not import the tokenizer; test_model checks they agree.
TOKENIZER_VOCAB_SIZE = 67
TOKENIZER_NUM_TOKENS = 256

# Prefixes that wrappers add to state-dict keys: torch.compile and DistributedDataParallel.
_WRAPPER_PREFIXES = ("_orig_mod.", "module.")


class CheckpointError(ValueError):
    """A weights file that cannot be used: missing, unreadable, foreign, or mismatched."""


@dataclass
class GPTConfig:
    """Field names and meaning as in nanoGPT / MAPF-GPT (`model_args` in their checkpoints)."""

    block_size: int = TOKENIZER_NUM_TOKENS
    vocab_size: int = TOKENIZER_VOCAB_SIZE
    n_layer: int = 5
    n_head: int = 5
    n_embd: int = 160
    dropout: float = 0.0
    bias: bool = False

    def __post_init__(self):
        for name in ("block_size", "vocab_size", "n_layer", "n_head", "n_embd"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
                raise ValueError(f"GPTConfig.{name} must be a positive int, got {value!r}")
        if self.n_embd % self.n_head:
            raise ValueError(f"GPTConfig.n_embd ({self.n_embd}) must be divisible by "
                             f"n_head ({self.n_head})")
        if self.vocab_size < NUM_ACTIONS:
            raise ValueError(f"GPTConfig.vocab_size must be at least {NUM_ACTIONS} (the actions)")
        if not 0.0 <= float(self.dropout) < 1.0:
            raise ValueError(f"GPTConfig.dropout must be in [0, 1), got {self.dropout!r}")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, args: dict) -> "GPTConfig":
        """Build from a `model_args` dict; unknown keys are ignored (nanoGPT forks add some)."""
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in args.items() if k in names})


# Published MAPF-GPT sizes ("2M" is really 1.55M parameters, see test_model) and two small
# presets that train and run comfortably on a laptop CPU.
PRESETS: dict[str, GPTConfig] = {
    "tiny": GPTConfig(n_layer=2, n_head=2, n_embd=64),     # ~0.1M: unit tests, smoke runs
    "small": GPTConfig(n_layer=3, n_head=4, n_embd=96),    # ~0.34M: quick CPU training
    "2M": GPTConfig(n_layer=5, n_head=5, n_embd=160),      # MAPF-GPT-2M, MAPF-GPT-DDG-2M
    "6M": GPTConfig(n_layer=8, n_head=8, n_embd=256),      # MAPF-GPT-6M
    "85M": GPTConfig(n_layer=12, n_head=12, n_embd=768),   # MAPF-GPT-85M
}


def preset(name: str) -> GPTConfig:
    """A fresh copy of a preset config (so callers may modify it)."""
    if name not in PRESETS:
        raise ValueError(f"unknown model preset {name!r}; choose one of {', '.join(PRESETS)}")
    return dataclasses.replace(PRESETS[name])


class SelfAttention(nn.Module):
    """Non-causal multi-head self-attention (every token sees every token)."""

    def __init__(self, config: GPTConfig):
        super().__init__()
        self.c_attn = nn.Linear(config.n_embd, 3 * config.n_embd, bias=config.bias)
        self.c_proj = nn.Linear(config.n_embd, config.n_embd, bias=config.bias)
        self.resid_dropout = nn.Dropout(config.dropout)
        self.n_head = config.n_head
        self.n_embd = config.n_embd
        self.dropout = config.dropout

    def _heads(self, t: torch.Tensor) -> torch.Tensor:
        b, n, _ = t.shape
        return t.view(b, n, self.n_head, self.n_embd // self.n_head).transpose(1, 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, t, c = x.shape
        q, k, v = self.c_attn(x).split(c, dim=2)
        y = F.scaled_dot_product_attention(
            self._heads(q), self._heads(k), self._heads(v), attn_mask=None,
            dropout_p=self.dropout if self.training else 0.0, is_causal=False)
        y = y.transpose(1, 2).reshape(b, t, c)
        return self.resid_dropout(self.c_proj(y))

    def forward_last_query(self, x: torch.Tensor) -> torch.Tensor:
        """Attention output of the last position only: keys/values for all, one query."""
        b, t, c = x.shape
        w, bias = self.c_attn.weight, self.c_attn.bias
        q = F.linear(x[:, -1:], w[:c], None if bias is None else bias[:c])
        kv = F.linear(x, w[c:], None if bias is None else bias[c:])
        k, v = kv.split(c, dim=2)
        y = F.scaled_dot_product_attention(
            self._heads(q), self._heads(k), self._heads(v), attn_mask=None,
            dropout_p=self.dropout if self.training else 0.0, is_causal=False)
        return self.resid_dropout(self.c_proj(y.transpose(1, 2).reshape(b, 1, c)))


class MLP(nn.Module):
    def __init__(self, config: GPTConfig):
        super().__init__()
        self.c_fc = nn.Linear(config.n_embd, 4 * config.n_embd, bias=config.bias)
        self.gelu = nn.GELU()
        self.c_proj = nn.Linear(4 * config.n_embd, config.n_embd, bias=config.bias)
        self.dropout = nn.Dropout(config.dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.dropout(self.c_proj(self.gelu(self.c_fc(x))))


class Block(nn.Module):
    def __init__(self, config: GPTConfig):
        super().__init__()
        self.ln_1 = nn.LayerNorm(config.n_embd, eps=1e-5, bias=config.bias)
        self.attn = SelfAttention(config)
        self.ln_2 = nn.LayerNorm(config.n_embd, eps=1e-5, bias=config.bias)
        self.mlp = MLP(config)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(self.ln_1(x))
        return x + self.mlp(self.ln_2(x))

    def forward_last(self, x: torch.Tensor) -> torch.Tensor:
        """The block's output at the last position only, (B, 1, C)."""
        x_last = x[:, -1:] + self.attn.forward_last_query(self.ln_1(x))
        return x_last + self.mlp(self.ln_2(x_last))


class GPT(nn.Module):
    """MAPF-GPT. `forward(tokens (B, T) int) -> (B, 5)` action logits of the last position."""

    def __init__(self, config: GPTConfig | None = None):
        super().__init__()
        self.config = config = config if config is not None else GPTConfig()
        self.transformer = nn.ModuleDict(dict(
            wte=nn.Embedding(config.vocab_size, config.n_embd),
            wpe=nn.Embedding(config.block_size, config.n_embd),
            drop=nn.Dropout(config.dropout),
            h=nn.ModuleList([Block(config) for _ in range(config.n_layer)]),
            ln_f=nn.LayerNorm(config.n_embd, eps=1e-5, bias=config.bias),
        ))
        self.lm_head = nn.Linear(config.n_embd, config.vocab_size, bias=False)
        self.transformer.wte.weight = self.lm_head.weight  # weight tying, as in the reference
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """GPT-2 initialisation (normal 0.02, residual projections scaled by 1/sqrt(2L)).
        Seed with torch.manual_seed beforehand for a reproducible random model."""
        for module in self.modules():
            if isinstance(module, nn.Linear):
                nn.init.normal_(module.weight, mean=0.0, std=0.02)
                if module.bias is not None:
                    nn.init.zeros_(module.bias)
            elif isinstance(module, nn.Embedding):
                nn.init.normal_(module.weight, mean=0.0, std=0.02)
            elif isinstance(module, nn.LayerNorm):
                nn.init.ones_(module.weight)
                if module.bias is not None:
                    nn.init.zeros_(module.bias)
        for name, p in self.named_parameters():
            if name.endswith("c_proj.weight"):
                nn.init.normal_(p, mean=0.0, std=0.02 / math.sqrt(2 * self.config.n_layer))

    def get_num_params(self, non_embedding: bool = True) -> int:
        """Parameter count; like nanoGPT, non_embedding=True leaves out the position
        embeddings (the tied token embedding counts once, as the output head)."""
        n = sum(p.numel() for p in self.parameters())  # parameters() yields tied weights once
        if non_embedding:
            n -= self.transformer.wpe.weight.numel()
        return n

    def _embed(self, idx: torch.Tensor) -> torch.Tensor:
        if idx.dim() != 2:
            raise ValueError(f"tokens must be a (batch, {self.config.block_size}) tensor, "
                             f"got shape {tuple(idx.shape)}")
        t = idx.shape[1]
        if not 0 < t <= self.config.block_size:
            raise ValueError(f"sequence length {t} is not in 1..{self.config.block_size}")
        if idx.dtype != torch.long:
            idx = idx.long()
        pos = torch.arange(t, dtype=torch.long, device=idx.device)
        return self.transformer.drop(self.transformer.wte(idx) + self.transformer.wpe(pos))

    def hidden_last(self, idx: torch.Tensor) -> torch.Tensor:
        """Final-LayerNorm output at the last position, (B, C), via the last-query shortcut."""
        x = self._embed(idx)
        blocks = self.transformer.h
        for block in blocks[:-1]:
            x = block(x)
        x = blocks[-1].forward_last(x)
        return self.transformer.ln_f(x[:, 0])

    def forward(self, idx: torch.Tensor) -> torch.Tensor:
        """(B, T) tokens -> (B, 5) logits of the 5 actions at the last position."""
        return F.linear(self.hidden_last(idx), self.lm_head.weight[:NUM_ACTIONS])

    def last_logits(self, idx: torch.Tensor) -> torch.Tensor:
        """(B, T) -> (B, vocab_size) logits of the last position (the reference trains its
        cross-entropy over the whole vocabulary; use this to reproduce that loss)."""
        return self.lm_head(self.hidden_last(idx))

    def forward_full(self, idx: torch.Tensor) -> torch.Tensor:
        """The reference computation, every block on every position: (B, T, vocab_size).
        Slow; kept as the yardstick for the shortcut and for benchmarks."""
        x = self._embed(idx)
        for block in self.transformer.h:
            x = block(x)
        return self.lm_head(self.transformer.ln_f(x))


# --------------------------------------------------------------------------- checkpoints

def _unwrap(model: nn.Module) -> GPT:
    """The GPT inside a torch.compile / DDP wrapper."""
    while True:
        inner = getattr(model, "_orig_mod", None) or getattr(model, "module", None)
        if inner is None or not isinstance(inner, nn.Module):
            break
        model = inner
    if not isinstance(model, GPT):
        raise TypeError(f"expected a mapf_gpt_core.model.GPT, got {type(model).__name__}")
    return model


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


def file_digest(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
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
    if config.vocab_size != TOKENIZER_VOCAB_SIZE or config.block_size != TOKENIZER_NUM_TOKENS:
        raise CheckpointError(
            f"{path}: model has vocab_size={config.vocab_size}, block_size={config.block_size}, "
            f"but the MAPF-GPT tokenizer needs vocab_size={TOKENIZER_VOCAB_SIZE}, "
            f"block_size={TOKENIZER_NUM_TOKENS}")
    return config


def _check_state_dict(path: Path, model: GPT, state: object) -> dict:
    if not isinstance(state, dict) or not all(isinstance(k, str) for k in state):
        raise CheckpointError(f"{path}: 'model' is not a state dict")
    state = strip_wrapper_prefix(state)
    bad = [k for k, v in state.items() if not isinstance(v, torch.Tensor)]
    if bad:
        raise CheckpointError(f"{path}: state dict entries are not tensors: {bad[:3]}")
    # Old nanoGPT runs (no flash attention) saved the causal-mask buffer `attn.bias`; it is
    # not a parameter of the non-causal model and is ignored when bias=False.
    if not model.config.bias:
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
    expected = model.state_dict()
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    if missing or unexpected:
        parts = []
        if missing:
            parts.append(f"missing {len(missing)} keys (e.g. {missing[:3]})")
        if unexpected:
            parts.append(f"unexpected {len(unexpected)} keys (e.g. {unexpected[:3]})")
        raise CheckpointError(f"{path}: state dict does not match a MAPF-GPT model with "
                              f"{model.config}: " + "; ".join(parts))
    shapes = [f"{k}: file {tuple(state[k].shape)} vs model {tuple(v.shape)}"
              for k, v in expected.items() if state[k].shape != v.shape]
    if shapes:
        raise CheckpointError(f"{path}: tensor shapes do not match model_args: {shapes[:3]}")
    nonfinite = [k for k, v in state.items() if v.is_floating_point() and not torch.isfinite(v).all()]
    if nonfinite:
        raise CheckpointError(f"{path}: non-finite values (NaN/inf) in {nonfinite[:3]}")
    return state


def read_checkpoint(path: str | os.PathLike, map_location="cpu") -> Checkpoint:
    """Read, check and build a checkpoint. Raises CheckpointError with the reason."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"{path}: no such weights file")
    if not path.is_file():
        raise CheckpointError(f"{path}: not a regular file")
    sha = file_digest(path)
    data = _torch_load(path, map_location)
    if not isinstance(data, dict) or "model" not in data or "model_args" not in data:
        keys = sorted(map(str, data)) if isinstance(data, dict) else type(data).__name__
        raise CheckpointError(f"{path}: not a MAPF-GPT checkpoint (expected a dict with "
                              f"'model' and 'model_args', found {keys})")
    config = _config_from_args(path, data["model_args"])
    model = GPT(config)
    state = _check_state_dict(path, model, data["model"])
    model.load_state_dict(state, strict=True)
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
    gpt = _unwrap(model)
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


def grow_depth(model: GPT, n_layer: int, seed: int = 0) -> GPT:
    """A deeper copy of `model` that computes exactly the same function: the new blocks go in
    before the last block (the one read out at the last position) with zero output
    projections, so each starts as the identity on the residual stream and fine-tuning grows
    it from there. Lets a small trained policy continue as a larger one without starting over."""
    old = _unwrap(model)
    if n_layer <= old.config.n_layer:
        raise ValueError(f"n_layer must exceed the model's {old.config.n_layer} layers, got {n_layer}")
    config = dataclasses.replace(old.config, n_layer=n_layer)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        grown = GPT(config)
    blocks = list(old.transformer.h)
    new = list(grown.transformer.h)[:n_layer - len(blocks)]
    for block in new:
        nn.init.zeros_(block.attn.c_proj.weight)
        nn.init.zeros_(block.mlp.c_proj.weight)
        for proj in (block.attn.c_proj, block.mlp.c_proj):
            if proj.bias is not None:
                nn.init.zeros_(proj.bias)
    order = blocks[:-1] + new + blocks[-1:]
    state = {k: v for k, v in old.state_dict().items() if not k.startswith("transformer.h.")}
    for i, block in enumerate(order):
        state.update({f"transformer.h.{i}.{k}": v for k, v in block.state_dict().items()})
    # clone: the new blocks' tensors are `grown`'s own (blocks 0.. of it), which this load
    # overwrites while it still reads them for the positions they move to
    grown.load_state_dict({k: v.detach().clone() for k, v in state.items()}, strict=True)
    return grown.train(old.training)


def random_model(preset_name: str = "2M", seed: int = 0) -> GPT:
    """A seeded random initialisation of a preset (eval mode); the RNG state is restored."""
    config = preset(preset_name)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = GPT(config)
    return model.eval()
