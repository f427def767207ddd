"""Non-causal scaled dot-product attention, with a faster backward for bf16 training on CPU.

On CPU, PyTorch's flash-attention kernel runs its bf16 forward about twice as fast as float32,
but its bf16 backward about twice as slow as its float32 backward (heads of 32 here; see
benchmarks/results/training_precision.md), and in bf16 training the attention backward was the
largest single cost of a step. So where a step trains in bf16 on CPU, the forward runs the
bf16 kernel and the backward runs the float32 kernel on the same saved inputs, output and
log-sum-exp (the gradient is the float32 gradient at the bf16 forward's values, rounded to
bf16). Everything else (float32, inference, CUDA, dropout) calls
F.scaled_dot_product_attention exactly as before, so float32 outputs are bit-identical.
"""
from __future__ import annotations

import torch
from torch.nn import functional as F

_flash_forward = torch.ops.aten._scaled_dot_product_flash_attention_for_cpu
_flash_backward = torch.ops.aten._scaled_dot_product_flash_attention_for_cpu_backward


class _Bf16ForwardFloat32Backward(torch.autograd.Function):
    """Flash attention: the bf16 kernel forward, the float32 kernel backward."""

    @staticmethod
    def forward(ctx, q, k, v):
        out, logsumexp = _flash_forward(q, k, v, 0.0, False)
        ctx.save_for_backward(q, k, v, out, logsumexp)
        return out

    @staticmethod
    def backward(ctx, grad_out):
        q, k, v, out, logsumexp = ctx.saved_tensors
        f32 = torch.float32
        with torch.autocast("cpu", enabled=False):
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
        return _Bf16ForwardFloat32Backward.apply(q, k, v)
    return F.scaled_dot_product_attention(q, k, v, attn_mask=None, dropout_p=dropout_p, is_causal=False)
