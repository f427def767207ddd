"""MAPF-GPT's non-autoregressive transformer (checkpoint files: `mapf_gpt_core.checkpoint`).

The network is the one of MAPF-GPT (a nanoGPT derivative): token + position embeddings,
pre-norm blocks with *non-causal* self-attention and a 4x GELU MLP, a final LayerNorm and an
output head tied to the token embedding. Parameter names are the reference's, so that public
MAPF-GPT-2M/6M/85M and MAPF-GPT-DDG-2M checkpoints load unchanged and ours load in their code.

The action is read from the logits of the last position restricted to the first 5 vocabulary
entries (token ids 0..4 double as the 5 actions). `GPT.forward` therefore returns only those
5 logits, and computes them the cheap way: in the final block only the last position's query,
attention row and MLP row are needed, everything else of that block is dead work.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import torch
import torch.nn as nn
from torch.nn import functional as F

from mapf_gpt_core.attention import attention, merge_heads, packed_attention, split_heads
from mapf_gpt_core.constants import NUM_ACTIONS, NUM_TOKENS, VOCAB_SIZE
from mapf_gpt_core.errors import OptionError


@dataclass
class GPTConfig:
    """Field names and meaning as in nanoGPT / MAPF-GPT (`model_args` in their checkpoints)."""

    block_size: int = NUM_TOKENS
    vocab_size: int = VOCAB_SIZE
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
        raise OptionError(f"unknown model preset {name!r}; choose one of {', '.join(PRESETS)}")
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

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.attend(self.c_attn(x))

    def attend(self, qkv: torch.Tensor) -> torch.Tensor:
        """The attention output from the packed q/k/v projection (B, T, 3C)."""
        y = packed_attention(qkv, self.n_head, dropout_p=self.dropout if self.training else 0.0)
        return self.resid_dropout(self.c_proj(y))

    def forward_last_query(self, x: torch.Tensor) -> torch.Tensor:
        """Attention output of the last position only: keys/values for all, one query."""
        c = x.shape[2]
        w, bias = self.c_attn.weight, self.c_attn.bias
        q = F.linear(x[:, -1:], w[:c], None if bias is None else bias[:c])
        kv = F.linear(x, w[c:], None if bias is None else bias[c:])
        k, v = kv.split(c, dim=2)
        y = attention(split_heads(q, self.n_head), split_heads(k, self.n_head), split_heads(v, self.n_head),
                      dropout_p=self.dropout if self.training else 0.0)
        return self.resid_dropout(self.c_proj(merge_heads(y)))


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

    def forward(self, x: torch.Tensor, qkv: torch.Tensor | None = None,
                mlp_rows: int | None = None) -> torch.Tensor:
        """qkv: `attn.c_attn(ln_1(x))` when the caller has it already (an InferencePlan);
        mlp_rows: run the MLP in slices of that many rows (inference only)."""
        if qkv is None:
            qkv = self.attn.c_attn(self.ln_1(x))
        x = x + self.attn.attend(qkv)
        if mlp_rows is None:
            return x + self.mlp(self.ln_2(x))
        rows = x.reshape(-1, x.shape[-1])
        out = torch.empty_like(rows)
        for start in range(0, rows.shape[0], mlp_rows):
            part = rows[start:start + mlp_rows]
            torch.add(part, self.mlp(self.ln_2(part)), out=out[start:start + mlp_rows])
        return out.view(x.shape)

    def forward_last(self, x: torch.Tensor) -> torch.Tensor:
        """The block's output at the last position only, (B, 1, C)."""
        x_last = x[:, -1:] + self.attn.forward_last_query(self.ln_1(x))
        return x_last + self.mlp(self.ln_2(x_last))


# Rows per MLP slice in CPU inference: the 4x wide hidden layer of a slice is read back while
# still in cache. In a side-by-side probe against 4096, 8192, 32768 rows and no slicing, 16384
# was best for the tiny and 2M presets (8192 made the tiny policy slower than no slicing).
MLP_ROWS = 16384


@dataclass(frozen=True, eq=False)
class InferencePlan:
    """Two shortcuts for inference that give the plain forward's logits bit for bit on CPU
    for the same batch, and for a row in any batch of 12 rows or more (LayerNorm, GELU, the
    last query's row-wise attention and the CPU matmuls compute each row alike at those row
    counts; tested in test_model and test_decision_speed_paths, which CI runs on an AVX2 AMD
    EPYC). Exception measured on the AVX2 machine (MKL 2024.2): a matmul of 1-11 rows
    other than 4 and 8 takes another kernel and rounds some outputs differently, so a row's
    logits in such a small batch differ from the same row's in a larger one by up to ~1e-6
    (measured for the shipped weights, 2026-12-22):

    - Block 0's embedding x0 = wte[token] + wpe[position] and its q/k/v projection
      c_attn(ln_1(x0)) depend on (token, position) only: vocab_size x block_size rows (67 x 256)
      computed once per weights, looked up instead of an embedding, a LayerNorm and a matmul
      over every row of every batch (about a tenth of the tiny policy's decision here).
    - The MLPs run in slices of `mlp_rows` rows (keeps a slice's hidden layer in cache; the
      committed benchmark times the plan as a whole, not this part alone).
    """
    embedding: torch.Tensor  # (vocab_size * block_size, C): row token * block_size + position
    qkv: torch.Tensor        # (vocab_size * block_size, 3C)
    block_size: int
    mlp_rows: int = MLP_ROWS

    def lookup(self, idx: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(B, T) int64 tokens -> x0 (B, T, C) and qkv (B, T, 3C)."""
        b, t = idx.shape
        positions = torch.arange(t, dtype=torch.long, device=idx.device)
        rows = (idx * self.block_size + positions).view(-1)
        return (self.embedding.index_select(0, rows).view(b, t, -1),
                self.qkv.index_select(0, rows).view(b, t, -1))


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

    def _check_tokens(self, idx: torch.Tensor) -> torch.Tensor:
        """(B, T) int tokens as int64, T in 1..block_size."""
        if idx.dim() != 2:
            raise ValueError(f"tokens must be a (batch, {self.config.block_size}) tensor, "
                             f"got shape {tuple(idx.shape)}")
        t = idx.shape[1]
        if not 0 < t <= self.config.block_size:
            raise ValueError(f"sequence length {t} is not in 1..{self.config.block_size}")
        return idx if idx.dtype == torch.long else idx.long()

    def _embed(self, idx: torch.Tensor) -> torch.Tensor:
        idx = self._check_tokens(idx)
        pos = torch.arange(idx.shape[1], dtype=torch.long, device=idx.device)
        return self.transformer.drop(self.transformer.wte(idx) + self.transformer.wpe(pos))

    def hidden_last(self, idx: torch.Tensor, plan: InferencePlan | None = None) -> torch.Tensor:
        """Final-LayerNorm output at the last position, (B, C), via the last-query shortcut.
        `plan` (from `inference_plan`, same weights and precision) adds the inference
        shortcuts."""
        blocks = self.transformer.h
        if plan is None:
            x = self._embed(idx)
            for block in blocks[:-1]:
                x = block(x)
        else:
            if self.training or torch.is_grad_enabled():
                raise ValueError("an InferencePlan is for inference: it carries no gradient and "
                                 "skips the embedding dropout (eval mode, under "
                                 "torch.inference_mode() or torch.no_grad())")
            x, qkv = plan.lookup(self._check_tokens(idx))
            x = blocks[0](x, qkv, plan.mlp_rows)
            for block in blocks[1:-1]:
                x = block(x, mlp_rows=plan.mlp_rows)
        x = blocks[-1].forward_last(x)
        return self.transformer.ln_f(x[:, 0])

    def forward(self, idx: torch.Tensor, plan: InferencePlan | None = None) -> torch.Tensor:
        """(B, T) tokens -> (B, 5) logits of the 5 actions at the last position."""
        return F.linear(self.hidden_last(idx, plan), self.lm_head.weight[:NUM_ACTIONS])

    @torch.no_grad()
    def inference_plan(self, mlp_rows: int = MLP_ROWS) -> InferencePlan:
        """The shortcuts for these weights in the dtype the model runs now (call it under the
        same autocast as inference). Block 0's table is computed here, once."""
        if self.config.n_layer < 2:
            raise ValueError("an InferencePlan needs at least 2 layers (with 1, block 0 is "
                             "the last block, which projects only the last query)")
        if mlp_rows <= 0:
            raise ValueError(f"mlp_rows must be positive, got {mlp_rows}")
        v, t = self.config.vocab_size, self.config.block_size
        device = self.lm_head.weight.device
        tokens = torch.arange(v, device=device).repeat_interleave(t)
        positions = torch.arange(t, device=device).repeat(v)
        embedding = self.transformer.wte(tokens) + self.transformer.wpe(positions)
        block = self.transformer.h[0]
        return InferencePlan(embedding, block.attn.c_attn(block.ln_1(embedding)), t, mlp_rows)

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


# --------------------------------------------------------------------------- wrappers and growth

def unwrap(model: nn.Module) -> GPT:
    """The GPT inside a torch.compile / DDP wrapper."""
    while True:
        inner = getattr(model, "_orig_mod", None) or getattr(model, "module", None)
        if inner is None or not isinstance(inner, nn.Module):
            break
        model = inner
    if not isinstance(model, GPT):
        raise TypeError(f"expected a mapf_gpt_core.model.GPT, got {type(model).__name__}")
    return model


def grow_depth(model: GPT, n_layer: int, seed: int = 0) -> GPT:
    """A deeper copy of `model` that computes exactly the same function: the new blocks go in
    before the last block (the one read out at the last position) with zero output
    projections, so each starts as the identity on the residual stream and fine-tuning grows
    it from there. Lets a small trained policy continue as a larger one without starting over."""
    old = unwrap(model)
    if n_layer <= old.config.n_layer:
        raise OptionError(f"n_layer must exceed the model's {old.config.n_layer} layers, got {n_layer}")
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

