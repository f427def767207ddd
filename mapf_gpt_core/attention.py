"""Non-causal scaled dot-product attention, with a faster backward for bf16 training on CPU.

On CPU, PyTorch's flash-attention kernel runs its bf16 forward about twice as fast as float32,
but its bf16 backward is slower than its float32 backward (heads of 32 here; see
benchmarks/results/training_precision.md), and in bf16 training the attention backward was the
largest single cost of a step. So where a step trains in bf16 on CPU, the forward runs the
bf16 kernel and the backward is FlashAttention's backward written out (`_backward_rows`):
scores recomputed from the saved log-sum-exp, the four matmuls in bf16 (AMX), the softmax
terms in float32, compiled once per process with torch.compile so that the elementwise work
is fused. Where compiling fails (no C++ compiler, say) the backward falls back, with one
warning, to the float32 kernel on the same saved inputs, output and log-sum-exp.

Everything else (float32, inference, CUDA, dropout) calls F.scaled_dot_product_attention
exactly as before, so float32 outputs are bit-identical.
"""
from __future__ import annotations

import warnings

import torch
from torch.nn import functional as F

_flash_forward = torch.ops.aten._scaled_dot_product_flash_attention_for_cpu
_flash_backward = torch.ops.aten._scaled_dot_product_flash_attention_for_cpu_backward

# (batch x head) rows per compiled call: its float32 score block (32 x 256 x 256, 8 MB) is
# the largest temporary; 16-64 measured alike, the whole batch at once 2x slower (memory)
ROWS_PER_CALL = 32


def _backward_rows(q, k, v, out, grad_out, logsumexp):
    """Attention backward on (n, Tq, d) / (n, Tk, d) bf16 rows and (n, Tq, 1) float32
    log-sum-exp: P = exp(q k^T s - lse), dv = P^T do, dS = P (do v^T - rowsum(do o)) s,
    dq = dS k, dk = dS^T q."""
    scale = q.shape[-1] ** -0.5
    delta = (grad_out.float() * out.float()).sum(-1, keepdim=True)
    p = torch.exp(torch.bmm(q, k.transpose(1, 2)).float() * scale - logsumexp)
    dv = torch.bmm(p.to(q.dtype).transpose(1, 2), grad_out)
    dp = torch.bmm(grad_out, v.transpose(1, 2)).float()
    ds = (p * (dp - delta) * scale).to(q.dtype)
    return torch.bmm(ds, k), torch.bmm(ds.transpose(1, 2), q), dv


_compiled_rows = None  # torch.compile(_backward_rows) on first use; False once compiling failed


def _compiled_backward(q, k, v, out, grad_out, logsumexp):
    """(B, H, T, d) gradients through the compiled `_backward_rows`, ROWS_PER_CALL rows a call;
    None when it cannot be compiled here."""
    global _compiled_rows
    if _compiled_rows is False:
        return None
    if _compiled_rows is None:
        import torch._inductor.config as inductor
        inductor.compile_threads = 1  # compile in this process: no worker pool outliving a step
        _compiled_rows = torch.compile(_backward_rows, dynamic=False)  # static shapes: 1.3x faster
    b, h, tq, d = q.shape
    rows = [t.reshape(b * h, t.shape[2], d) for t in (q, k, v, out, grad_out)]
    lse = logsumexp.reshape(b * h, tq, 1)
    grads = ([], [], [])
    try:
        for start in range(0, b * h, ROWS_PER_CALL):
            part = slice(start, start + ROWS_PER_CALL)
            for acc, g in zip(grads, _compiled_rows(*(t[part] for t in rows), lse[part])):
                acc.append(g)
    except Exception as error:  # inductor needs a working C++ toolchain
        warnings.warn(f"bf16 attention backward: torch.compile failed ({type(error).__name__}: "
                      f"{str(error).splitlines()[0] if str(error) else ''}); using the float32 kernel")
        _compiled_rows = False
        return None
    return tuple(torch.cat(acc).view(b, h, t.shape[2], d) for acc, t in zip(grads, (q, k, v)))


class _Bf16FlashAttention(torch.autograd.Function):
    """Flash attention: the bf16 kernel forward, the compiled bf16 backward (or the float32
    kernel's where it cannot compile)."""

    @staticmethod
    def forward(ctx, q, k, v):
        out, logsumexp = _flash_forward(q, k, v, 0.0, False)
        ctx.save_for_backward(q, k, v, out, logsumexp)
        return out

    @staticmethod
    def backward(ctx, grad_out):
        q, k, v, out, logsumexp = ctx.saved_tensors
        with torch.autocast("cpu", enabled=False):
            grads = _compiled_backward(q, k, v, out, grad_out, logsumexp)
            if grads is not None:
                return grads
            f32 = torch.float32
            dq, dk, dv = _flash_backward(grad_out.to(f32), q.to(f32), k.to(f32), v.to(f32), out.to(f32),
                                         logsumexp, 0.0, False)
        return dq.to(q.dtype), dk.to(k.dtype), dv.to(v.dtype)


def _trains_bf16_on_cpu(q, k, v, dropout_p: float) -> bool:
    return (dropout_p == 0.0 and q.device.type == "cpu" and torch.is_grad_enabled()
            and q.dtype == k.dtype == v.dtype == torch.bfloat16
            and (q.requires_grad or k.requires_grad or v.requires_grad))


def attention(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, dropout_p: float = 0.0) -> torch.Tensor:
    """softmax(q k^T / sqrt(d)) v over (B, heads, T, d) tensors, every position seeing every key."""
    if _trains_bf16_on_cpu(q, k, v, dropout_p):
        return _Bf16FlashAttention.apply(q, k, v)
    return F.scaled_dot_product_attention(q, k, v, attn_mask=None, dropout_p=dropout_p, is_causal=False)
