"""Non-causal scaled dot-product attention, with a faster backward for bf16 training on CPU.

On CPU, PyTorch's flash-attention kernel runs its bf16 forward about twice as fast as float32,
but its bf16 backward is slower than its float32 backward (heads of 32 here; see
benchmarks/results/training_precision.md), and in bf16 training the attention backward was the
largest single cost of a step. So where a step trains in bf16 on CPU, the forward runs the
bf16 kernel and the backward is:

- for full self-attention (`packed_attention`, every block but the last), FlashAttention's
  backward written out (`_packed_backward`): scores recomputed from the saved log-sum-exp, the
  four matmuls in bf16 (AMX), the softmax terms in float32, reading the packed (B, T, 3C)
  projection and writing its gradient directly, compiled once per process and shape with
  torch.compile so that the elementwise work and the head transposes are fused. Where compiling
  fails (no C++ compiler, say) it falls back, with one warning, to the float32 kernel;
- for the last block's one query (`attention`), the float32 kernel on the saved bf16 inputs,
  output and log-sum-exp (a small cost: one query row).

The last query in CPU inference (`attention` with gradients off) is two batched matmuls and a
float32 softmax (`_rowwise_attention`): the flash kernel with one query row rounds a (batch,
head) pair differently depending on how the batch's pairs fall on the threads, which made a
row's logits depend on the rows batched with it. Everything else (full self-attention,
training, CUDA, dropout) calls F.scaled_dot_product_attention exactly as before, so float32
training outputs and gradients are bit-identical.
"""
from __future__ import annotations

import warnings

import torch
from torch.nn import functional as F

_flash_forward = torch.ops.aten._scaled_dot_product_flash_attention_for_cpu
_flash_backward = torch.ops.aten._scaled_dot_product_flash_attention_for_cpu_backward

# (batch x head) rows per compiled call: the float32 score block (ROWS x T x T) is the largest
# temporary. On the 2M preset 32 and 64 rows measured alike (62-68 ms a layer); one eager call
# over the whole batch of 128 was 2.4x slower than 16-row chunks (memory traffic)
ROWS_PER_CALL = 64


def split_heads(t: torch.Tensor, n_head: int) -> torch.Tensor:
    """(B, T, C) -> (B, heads, T, C / heads), a view."""
    b, n, c = t.shape
    return t.view(b, n, n_head, c // n_head).transpose(1, 2)


def merge_heads(t: torch.Tensor) -> torch.Tensor:
    """(B, heads, T, d) -> (B, T, heads * d)."""
    b, h, n, d = t.shape
    return t.transpose(1, 2).reshape(b, n, h * d)


def _split_qkv(qkv: torch.Tensor, n_head: int):
    """(B, T, 3C) [q | k | v] -> q, k, v as (B, heads, T, d) views."""
    return tuple(split_heads(t, n_head) for t in qkv.split(qkv.shape[2] // 3, dim=2))


def _merge_qkv(q, k, v) -> torch.Tensor:
    """The inverse of _split_qkv: three (B, heads, T, d) -> one (B, T, 3C)."""
    return torch.cat([merge_heads(t) for t in (q, k, v)], dim=2)


def _kernel_backward(grad_out, q, k, v, out, logsumexp):
    """The float32 flash kernel's backward on bf16 saved values, rounded back to their dtype."""
    f32 = torch.float32
    dq, dk, dv = _flash_backward(grad_out.to(f32), q.to(f32), k.to(f32), v.to(f32), out.to(f32),
                                 logsumexp, 0.0, False)
    return dq.to(q.dtype), dk.to(k.dtype), dv.to(v.dtype)


def _packed_backward(qkv, out, grad_y, logsumexp):
    """d qkv (b, T, 3C) from the packed projection qkv (b, T, 3C), the forward's output
    (b, H, T, d), the output gradient (b, T, C) and log-sum-exp (b, H, T):
    P = exp(q k^T s - lse), dv = P^T do, dS = P (do v^T - rowsum(do o)) s, dq = dS k, dk = dS^T q."""
    n_head = out.shape[1]
    q, k, v = _split_qkv(qkv, n_head)
    grad_out = split_heads(grad_y, n_head)
    scale = q.shape[-1] ** -0.5
    delta = (grad_out.float() * out.float()).sum(-1, keepdim=True)
    p = torch.exp(torch.matmul(q, k.transpose(-1, -2)).float() * scale - logsumexp.unsqueeze(-1))
    dv = torch.matmul(p.to(q.dtype).transpose(-1, -2), grad_out)
    dp = torch.matmul(grad_out, v.transpose(-1, -2)).float()
    ds = (p * (dp - delta) * scale).to(q.dtype)
    dq, dk = torch.matmul(ds, k), torch.matmul(ds.transpose(-1, -2), q)
    return _merge_qkv(dq, dk, dv)


_compiled_packed_backward = None  # torch.compile(_packed_backward) on first use; False once it failed


def _compiled_backward(qkv, out, grad_y, logsumexp):
    """d qkv through the compiled `_packed_backward`, a few batch rows a call; None where it
    cannot be compiled here."""
    global _compiled_packed_backward
    if _compiled_packed_backward is False:
        return None
    if _compiled_packed_backward is None:
        import torch._inductor.config as inductor
        inductor.compile_threads = 1  # compile in this process: no worker pool outliving a step
        # static shapes: 1.3x faster here than dynamic ones (a batch makes at most two shapes)
        _compiled_packed_backward = torch.compile(_packed_backward, dynamic=False)
    rows = max(1, ROWS_PER_CALL // out.shape[1])
    try:
        parts = [_compiled_packed_backward(qkv[s:s + rows], out[s:s + rows], grad_y[s:s + rows],
                                           logsumexp[s:s + rows])
                 for s in range(0, qkv.shape[0], rows)]
    except (RuntimeError, OSError) as error:
        # inductor needs a working C++ toolchain; dynamo reports a failed compile as
        # BackendCompilerFailed, a RuntimeError
        first_line = str(error).splitlines()[0] if str(error) else ""
        warnings.warn(f"bf16 attention backward: torch.compile failed ({type(error).__name__}: "
                      f"{first_line}); using the float32 kernel")
        _compiled_packed_backward = False
        return None
    return torch.cat(parts)


class _PackedBf16Attention(torch.autograd.Function):
    """Full self-attention from the packed projection: bf16 kernel forward, compiled backward."""

    @staticmethod
    def forward(ctx, qkv, n_head):
        q, k, v = _split_qkv(qkv, n_head)
        out, logsumexp = _flash_forward(q, k, v, 0.0, False)
        ctx.save_for_backward(qkv, out, logsumexp)
        return merge_heads(out)

    @staticmethod
    def backward(ctx, grad_y):
        qkv, out, logsumexp = ctx.saved_tensors
        with torch.autocast("cpu", enabled=False):
            grad = _compiled_backward(qkv, out, grad_y, logsumexp)
            if grad is None:
                n_head = out.shape[1]
                grad = _merge_qkv(*_kernel_backward(split_heads(grad_y, n_head), *_split_qkv(qkv, n_head),
                                                    out, logsumexp))
        return grad, None


class _Bf16ForwardFloat32Backward(torch.autograd.Function):
    """Flash attention on (B, H, T, d): the bf16 kernel forward, the float32 kernel backward."""

    @staticmethod
    def forward(ctx, q, k, v):
        out, logsumexp = _flash_forward(q, k, v, 0.0, False)
        ctx.save_for_backward(q, k, v, out, logsumexp)
        return out

    @staticmethod
    def backward(ctx, grad_out):
        with torch.autocast("cpu", enabled=False):
            return _kernel_backward(grad_out, *ctx.saved_tensors)


def _trains_bf16_on_cpu(tensors, dropout_p: float) -> bool:
    return (dropout_p == 0.0 and torch.is_grad_enabled()
            and all(t.device.type == "cpu" and t.dtype == torch.bfloat16 for t in tensors)
            and any(t.requires_grad for t in tensors))


def attention(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, dropout_p: float = 0.0) -> torch.Tensor:
    """softmax(q k^T / sqrt(d)) v over (B, heads, T, d) tensors, every position seeing every key."""
    if _trains_bf16_on_cpu((q, k, v), dropout_p):
        return _Bf16ForwardFloat32Backward.apply(q, k, v)
    if q.device.type == "cpu" and dropout_p == 0.0 and not torch.is_grad_enabled():
        return _rowwise_attention(q, k, v)
    return F.scaled_dot_product_attention(q, k, v, attn_mask=None, dropout_p=dropout_p, is_causal=False)


def _rowwise_attention(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """CPU inference: the attention as two batched matmuls and a float32 softmax, each
    (batch, head) pair computed alike whatever the batch holds. With few query rows (the last
    block's one query) the CPU flash kernel rounds a pair differently depending on how the
    batch's pairs fall on the threads (measured on an AVX2 machine with 2 threads: up to 1 ulp
    in ~1% of outputs when the same rows came in another batch), so a row's logits would
    depend on the rows batched with it."""
    scores = torch.matmul(q, k.transpose(-1, -2)).float() * (q.shape[-1] ** -0.5)
    return torch.matmul(torch.softmax(scores, dim=-1).to(v.dtype), v)


def packed_attention(qkv: torch.Tensor, n_head: int, dropout_p: float = 0.0) -> torch.Tensor:
    """Self-attention from the packed projection: (B, T, 3C) [q | k | v] -> (B, T, C), heads
    merged, every position seeing every key."""
    if _trains_bf16_on_cpu((qkv,), dropout_p):
        return _PackedBf16Attention.apply(qkv, n_head)
    q, k, v = _split_qkv(qkv, n_head)
    return merge_heads(F.scaled_dot_product_attention(q, k, v, attn_mask=None, dropout_p=dropout_p,
                                                       is_causal=False))
