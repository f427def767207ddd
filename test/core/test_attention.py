"""mapf_gpt_core.attention: the bf16 training paths compute SDPA's forward and a gradient within
1 % of float32's (full self-attention: compiled, or the float32 kernel's where it cannot
compile; the last block's one query: the float32 kernel's); every other call is SDPA itself."""
import pytest
import torch
import torch.nn.functional as F

from mapf_gpt_core import attention as attn
from mapf_gpt_core.model import random_model


def _packed(dtype, batch=3, heads=2, length=64, width=16, seed=0):
    """A (B, T, 3C) projection as the model makes it, and its head count."""
    g = torch.Generator().manual_seed(seed)
    return torch.randn(batch, length, 3 * heads * width, generator=g).to(dtype).requires_grad_(), heads


def _sdpa_packed(qkv, n_head):
    """The model's attention as it was written before this module: split, SDPA, merge."""
    b, t, c3 = qkv.shape
    q, k, v = (x.view(b, t, n_head, c3 // 3 // n_head).transpose(1, 2) for x in qkv.split(c3 // 3, dim=2))
    return F.scaled_dot_product_attention(q, k, v).transpose(1, 2).reshape(b, t, c3 // 3)


def _backward_of(out) -> str:
    return type(out.grad_fn).__name__


def _grad(fn, qkv, n_head, grad):
    qkv.grad = None
    fn(qkv, n_head).backward(grad)
    return qkv.grad.float()


def _packed_errors(qkv, n_head):
    """Relative gradient errors against float32 on the same bf16 inputs: the packed bf16 path's
    and the bf16 kernel's. Also checks that the path was taken and its forward is SDPA's."""
    out = attn.packed_attention(qkv, n_head)
    assert _backward_of(out) == attn._PackedBf16Attention.__name__ + "Backward"
    assert torch.equal(out, _sdpa_packed(qkv, n_head))
    grad = torch.randn(out.shape, generator=torch.Generator().manual_seed(1)).to(torch.bfloat16)
    ours = _grad(attn.packed_attention, qkv, n_head, grad)
    kernel = _grad(_sdpa_packed, qkv, n_head, grad)
    exact = _grad(_sdpa_packed, qkv.detach().float().requires_grad_(), n_head, grad.float())
    return float((ours - exact).norm() / exact.norm()), float((kernel - exact).norm() / exact.norm()), ours


@pytest.mark.parametrize("length,rows", [(64, 4), (256, 64)])  # 3 batch rows of 2 heads, 4 a call: a partial call
def test_bf16_training_compiles_its_backward_within_1_percent_of_float32s(length, rows, monkeypatch):
    """The compiled backward (bf16 matmuls, float32 softmax terms) is the default here. It rounds
    the recomputed scores to bf16 once, so its error is about twice the bf16 kernel's (0.5 % at
    256 tokens), well inside what bf16 training tolerates (test_training_precision)."""
    monkeypatch.setattr(attn, "ROWS_PER_CALL", rows)
    qkv, n_head = _packed(torch.bfloat16, length=length, width=32)
    ours, _, _ = _packed_errors(qkv, n_head)
    assert attn._compiled_packed_backward not in (None, False)  # compiled on first use, and it worked
    assert ours < 0.01


def test_without_a_compiler_the_backward_is_the_float32_kernels(monkeypatch):
    def no_toolchain(*args):
        raise RuntimeError("InvalidCxxCompiler: No working C++ compiler found")

    qkv, n_head = _packed(torch.bfloat16)
    monkeypatch.setattr(attn, "_compiled_packed_backward", None)
    monkeypatch.setattr(torch, "compile", lambda fn, **options: no_toolchain)
    with pytest.warns(UserWarning, match="torch.compile failed .*using the float32 kernel"):
        ours, kernel, grad = _packed_errors(qkv, n_head)
    assert attn._compiled_packed_backward is False  # tried once, not again every step
    assert ours < 0.01 and ours <= kernel * 1.05  # no worse than the bf16 kernel's own backward
    # and it is exactly the last-query path's float32-kernel gradient
    q, k, v = (x.detach().requires_grad_() for x in attn._split_qkv(qkv.detach(), n_head))
    out = attn.attention(q, k, v)
    assert _backward_of(out) == attn._Bf16ForwardFloat32Backward.__name__ + "Backward"
    out.backward(torch.randn(out.shape, generator=torch.Generator().manual_seed(1)).to(torch.bfloat16)
                 .view(3, 64, 2, 16).transpose(1, 2))
    assert torch.equal(grad, torch.cat([attn.merge_heads(x.grad) for x in (q, k, v)], dim=2).float())


def test_the_last_querys_bf16_gradient_is_float32s_rounded():
    g = torch.Generator().manual_seed(0)
    q = torch.randn(3, 2, 1, 16, generator=g).bfloat16().requires_grad_()
    k, v = (torch.randn(3, 2, 64, 16, generator=g).bfloat16().requires_grad_() for _ in range(2))
    out = attn.attention(q, k, v)
    assert torch.equal(out, F.scaled_dot_product_attention(q, k, v))
    grad = torch.randn(out.shape, generator=g).bfloat16()
    out.backward(grad)
    exact = [x.detach().float().requires_grad_() for x in (q, k, v)]
    F.scaled_dot_product_attention(*exact).backward(grad.float())
    for ours, reference in zip((q, k, v), exact):
        assert float((ours.grad.float() - reference.grad).norm() / reference.grad.norm()) < 0.01


@pytest.mark.parametrize("dtype,grad", [(torch.float32, True), (torch.float32, False), (torch.bfloat16, False)])
def test_other_calls_are_plain_sdpa(dtype, grad):
    qkv, n_head = _packed(dtype)
    with torch.set_grad_enabled(grad):
        out = attn.packed_attention(qkv, n_head)
        assert torch.equal(out, _sdpa_packed(qkv, n_head))
    assert "Bf16" not in _backward_of(out)


def test_model_float32_training_gradients_unchanged_by_the_bf16_paths(monkeypatch):
    """The model's float32 step never takes a bf16 path: its gradients equal, bit for bit,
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
    monkeypatch.setattr(model_module, "packed_attention", lambda qkv, n_head, dropout_p=0.0: _sdpa_packed(qkv, n_head))
    for a, b in zip(ours, gradients()):
        assert torch.equal(a, b)
