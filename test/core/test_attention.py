"""mapf_gpt_core.attention: the bf16 training path computes SDPA's forward and a gradient
within 1 % of float32's (compiled, or the float32 kernel's where it cannot compile); every
other call is SDPA itself."""
import pytest
import torch
import torch.nn.functional as F

from mapf_gpt_core import attention as attn
from mapf_gpt_core.model import random_model


def _qkv(dtype, batch=3, heads=2, length=64, width=16, seed=0):
    g = torch.Generator().manual_seed(seed)
    # the model's layout: (B, T, H, d) transposed to (B, H, T, d)
    return [torch.randn(batch, length, heads, width, generator=g).to(dtype).transpose(1, 2).requires_grad_()
            for _ in range(3)]


def _took_the_bf16_path(out) -> bool:
    return type(out.grad_fn).__name__ == attn._Bf16FlashAttention.__name__ + "Backward"


def _grads(fn, q, k, v, grad):
    for t in (q, k, v):
        t.grad = None
    fn(q, k, v).backward(grad)
    return [t.grad.float() for t in (q, k, v)]


def _gradient_errors(q, k, v):
    """Relative errors of the bf16 path's and of the bf16 kernel's gradients against float32's
    on the same bf16 inputs; also checks the forward is SDPA's."""
    out = attn.attention(q, k, v)
    assert _took_the_bf16_path(out)
    assert torch.equal(out, F.scaled_dot_product_attention(q, k, v))
    grad = torch.randn(out.shape, generator=torch.Generator().manual_seed(1)).to(torch.bfloat16)
    ours = _grads(attn.attention, q, k, v, grad)
    kernel = _grads(F.scaled_dot_product_attention, q, k, v, grad)
    ref_inputs = [t.detach().float().requires_grad_() for t in (q, k, v)]
    reference = _grads(F.scaled_dot_product_attention, *ref_inputs, grad.float())
    rel = lambda a, b: float((a - b).norm() / b.norm())
    return [rel(m, e) for m, e in zip(ours, reference)], [rel(t, e) for t, e in zip(kernel, reference)]


@pytest.mark.parametrize("length,rows", [(64, 5), (256, 40)])  # 5 rows: one partial call
def test_bf16_training_compiles_its_backward_within_1_percent_of_float32s(length, rows, monkeypatch):
    """The compiled backward (bf16 matmuls, float32 softmax terms) is the default here; its
    scores are rounded to bf16 once, so its error is about twice the bf16 kernel's (0.5 % at
    256 tokens), well inside what bf16 training tolerates (test_training_precision)."""
    monkeypatch.setattr(attn, "ROWS_PER_CALL", rows)
    q, k, v = _qkv(torch.bfloat16, batch=4, heads=3, length=length, width=32)
    ours, _ = _gradient_errors(q, k, v)
    assert attn._compiled_rows not in (None, False)  # compiled on first use, and it worked
    assert max(ours) < 0.01, ours


def test_without_a_compiler_the_backward_is_the_float32_kernels_rounded(monkeypatch):
    def no_toolchain(*args):
        raise RuntimeError("InvalidCxxCompiler: No working C++ compiler found")

    monkeypatch.setattr(attn, "_compiled_rows", None)
    monkeypatch.setattr(torch, "compile", lambda fn, **options: no_toolchain)
    q, k, v = _qkv(torch.bfloat16)
    with pytest.warns(UserWarning, match="torch.compile failed .*using the float32 kernel"):
        ours, kernel = _gradient_errors(q, k, v)
    assert attn._compiled_rows is False  # tried once, not again every step
    for mine, theirs in zip(ours, kernel):
        assert mine < 0.01
        assert mine <= theirs * 1.05  # no worse than the bf16 kernel's own backward


@pytest.mark.parametrize("dtype,grad", [(torch.float32, True), (torch.float32, False), (torch.bfloat16, False)])
def test_other_calls_are_plain_sdpa(dtype, grad):
    q, k, v = _qkv(dtype)
    with torch.set_grad_enabled(grad):
        out = attn.attention(q, k, v)
        assert torch.equal(out, F.scaled_dot_product_attention(q, k, v))
    assert not _took_the_bf16_path(out)


def test_model_float32_training_gradients_unchanged_by_the_bf16_path(monkeypatch):
    """The model's float32 step never takes the bf16 path: its gradients equal, bit for bit,
    those of the same model calling SDPA directly (as it did before this module)."""
    from mapf_gpt_core import model as model_module

    model = random_model("tiny", 0).train()
    x = torch.randint(0, 67, (4, 256), generator=torch.Generator().manual_seed(2))
    y = torch.tensor([0, 1, 2, 3])

    def gradients():
        model.zero_grad()
        F.cross_entropy(model(x), y).backward()
        return [p.grad.clone() for p in model.parameters()]

    ours = gradients()
    monkeypatch.setattr(model_module, "attention", lambda q, k, v, dropout_p=0.0: F.scaled_dot_product_attention(
        q, k, v, attn_mask=None, dropout_p=dropout_p, is_causal=False))
    for a, b in zip(ours, gradients()):
        assert torch.equal(a, b)
