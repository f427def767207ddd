"""Policy: seeded sampling as the reference does it, greedy, batching, hot swap of weights."""
import dataclasses
import threading

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from mapf_gpt_core.checkpoint import CheckpointError, file_digest, save_checkpoint
from mapf_gpt_core.model import GPT, PRESETS, random_model
from mapf_gpt_core import policy as policy_module
from mapf_gpt_core.policy import Policy, resolve_device, resolve_precision


def tokens(n, seed=0):
    rng = np.random.default_rng(seed)
    return rng.integers(0, 67, size=(n, 256), dtype=np.uint8)


def confident(model, scale=40.0):
    """Scale the output head so that action probabilities are far from uniform."""
    with torch.no_grad():
        model.transformer.ln_f.weight.mul_(scale)
    return model


def reference_act(model, x, generator, do_sample=True):
    """MAPF-GPT's GPT.act: mask all but the first 5 logits, softmax, multinomial / top-1."""
    with torch.no_grad():
        logits = model.forward_full(torch.as_tensor(x).long())[:, -1, :]
        masked = torch.full_like(logits, float("-inf"))
        masked[:, :5] = logits[:, :5]
        probs = F.softmax(masked, dim=-1)
        if do_sample:
            return torch.multinomial(probs, 1, generator=generator)[:, 0].numpy()
        return torch.topk(probs, k=1, dim=-1)[1][:, 0].numpy()


def test_sampling_reproduces_the_reference_stream():
    model = confident(random_model("tiny", 0), scale=5.0)
    x = tokens(120, 1)
    policy = Policy(model, device="cpu", precision="float32", seed=0, batch_size=16)
    ours = np.concatenate([policy.act(x[:50]), policy.act(x[50:])])
    gen = torch.Generator().manual_seed(0)
    ref = np.concatenate([reference_act(model, x[:50], gen), reference_act(model, x[50:], gen)])
    assert ours.dtype == np.int64 and ours.shape == (120,)
    np.testing.assert_array_equal(ours, ref)
    assert len(np.unique(ours)) > 1  # it really samples


def test_seeded_sampling_is_reproducible_and_seed_dependent():
    model = random_model("tiny", 0)
    x = tokens(100, 2)
    a = Policy(model, device="cpu", seed=7).act(x)
    b = Policy(model, device="cpu", seed=7).act(x)
    c = Policy(model, device="cpu", seed=8).act(x)
    np.testing.assert_array_equal(a, b)
    assert (a != c).mean() > 0.3  # near-uniform probabilities: most draws differ
    p = Policy(model, device="cpu", seed=7)
    first = p.act(x)
    assert (p.act(x) != first).any()  # the stream moves on
    p.reset()
    np.testing.assert_array_equal(p.act(x), first)


def test_greedy_is_the_argmax_and_independent_of_batch_size():
    model = random_model("tiny", 3)
    x = tokens(40, 3)
    gen = torch.Generator().manual_seed(0)
    expected = reference_act(model, x, gen, do_sample=False)
    for batch_size in (1, 7, 1000):
        policy = Policy(model, device="cpu", greedy=True, precision="float32",
                        batch_size=batch_size)
        np.testing.assert_array_equal(policy.act(x), expected)
    assert Policy(model, device="cpu").act(x[:0]).shape == (0,)


def test_decide_gives_acts_actions_and_the_distribution_they_are_drawn_from():
    model = confident(random_model("tiny", 0), scale=5.0)
    x = tokens(120, 4)
    act_only = Policy(model, device="cpu", precision="float32", seed=5, batch_size=16)
    mixed = Policy(model, device="cpu", precision="float32", seed=5, batch_size=16)
    # act and decide draw the same numbers from the sampler, call for call
    a1, a2 = act_only.act(x[:70]), act_only.act(x[70:])
    d1, p1 = mixed.decide(x[:70])
    d2 = mixed.act(x[70:])
    np.testing.assert_array_equal(a1, d1)
    np.testing.assert_array_equal(a2, d2)
    assert p1.shape == (70, 5) and p1.dtype == np.float32
    expected = torch.softmax(torch.from_numpy(mixed.logits(x[:70])), dim=1).numpy()
    np.testing.assert_allclose(p1, expected, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(p1.sum(axis=1), 1.0, atol=1e-5)
    # sampled actions follow their probabilities: the drawn action is rarely unlikely
    assert p1[np.arange(70), d1].mean() > p1.mean()
    greedy = Policy(model, device="cpu", precision="float32", greedy=True)
    g, pg = greedy.decide(x)
    np.testing.assert_array_equal(g, pg.argmax(axis=1))
    np.testing.assert_array_equal(g, greedy.act(x))
    empty_a, empty_p = greedy.decide(x[:0])
    assert empty_a.shape == (0,) and empty_p.shape == (0, 5)


def test_act_rejects_bad_tokens():
    policy = Policy(random_model("tiny"), device="cpu")
    with pytest.raises(ValueError, match=r"shape \(N, 256\)"):
        policy.act(np.zeros((2, 255), dtype=np.uint8))
    with pytest.raises(ValueError, match=r"0\.\.66"):
        policy.act(np.full((2, 256), 67, dtype=np.int64))
    with pytest.raises(ValueError, match="integers"):
        policy.act(np.zeros((2, 256), dtype=np.float32))


def test_checkpoint_id_is_the_file_hash_prefix(tmp_path):
    model = random_model("tiny", 1)
    path = save_checkpoint(tmp_path / "a.pt", model)
    from_file = Policy(path, device="cpu")
    assert from_file.checkpoint_id == file_digest(path)[:12]
    in_memory = Policy(model, device="cpu")
    assert len(in_memory.checkpoint_id) == 12
    assert in_memory.checkpoint_id == Policy(random_model("tiny", 1)).checkpoint_id
    assert in_memory.checkpoint_id != Policy(random_model("tiny", 2)).checkpoint_id


def test_load_weights_swaps_and_a_bad_file_keeps_the_old_model(tmp_path):
    a = save_checkpoint(tmp_path / "a.pt", confident(random_model("tiny", 1)))
    b = save_checkpoint(tmp_path / "b.pt", confident(random_model("tiny", 2)))
    x = tokens(100, 4)
    policy = Policy(a, device="cpu", greedy=True)
    before, id_a = policy.act(x), policy.checkpoint_id
    id_b = policy.load_weights(b)
    after = policy.act(x)
    assert id_b == policy.checkpoint_id == file_digest(b)[:12] != id_a
    assert (after != before).mean() > 0.3
    (tmp_path / "bad.pt").write_bytes(b.read_bytes()[:1000])
    with pytest.raises(CheckpointError, match="bad.pt"):
        policy.load_weights(tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match="no such"):
        policy.load_weights(tmp_path / "missing.pt")
    assert policy.checkpoint_id == id_b
    np.testing.assert_array_equal(policy.act(x), after)


def test_a_swap_rebuilds_the_inference_plan(tmp_path):
    """The plan's table is the weights' own: after load_weights / set_model the logits are the
    new model's plain forward, bit for bit (a stale table would mix the two models)."""
    a, b = random_model("tiny", 1), random_model("tiny", 2)
    path = save_checkpoint(tmp_path / "b.pt", b)
    x = tokens(60, 6)
    for precision in ("float32", "bfloat16-full"):
        policy = Policy(a, device="cpu", precision=precision)
        assert policy._plan is not None
        policy.load_weights(path)
        plain = Policy(path, device="cpu", precision=precision, shortcuts=False)
        assert plain._plan is None
        np.testing.assert_array_equal(policy.logits(x), plain.logits(x))
        policy.set_model(a)
        plain.set_model(a)
        np.testing.assert_array_equal(policy.logits(x), plain.logits(x))


def test_distinct_rows_groups_equal_rows_and_survives_a_hash_collision(monkeypatch):
    rng = np.random.default_rng(0)
    base = rng.integers(0, 67, size=(50, 256), dtype=np.uint8)
    rows = torch.from_numpy(base[rng.integers(0, 50, size=400)])
    index, inverse = policy_module.distinct_rows(rows)
    assert len(index) == len(torch.unique(rows, dim=0)) < 400
    assert torch.equal(rows[index][inverse], rows)
    assert policy_module.distinct_rows(torch.from_numpy(base)) is None  # all distinct
    # every row hashes alike: the check against the rows refuses the grouping
    monkeypatch.setattr(policy_module, "_ROW_HASH", np.zeros(4096, dtype=np.uint64))
    assert policy_module.distinct_rows(rows) is None


def test_duplicate_rows_get_the_plain_logits_and_their_own_draws():
    """Each distinct row is computed once, and every agent still draws its own action: the
    same logits and seeded actions as the plain path, row for row."""
    rng = np.random.default_rng(1)
    base = rng.integers(0, 67, size=(30, 256), dtype=np.uint8)
    x = base[rng.integers(0, 30, size=600)]
    x[:200] = base[0]  # one observation shared by 200 agents
    fast = Policy(random_model("tiny", 1), device="cpu", seed=3, batch_size=64)
    plain = Policy(random_model("tiny", 1), device="cpu", seed=3, batch_size=64,
                   shortcuts=False)
    np.testing.assert_array_equal(fast.logits(x), plain.logits(x))
    distinct = len(np.unique(x, axis=0))
    assert (fast.rows_seen, fast.rows_computed) == (600, distinct)
    assert (plain.rows_seen, plain.rows_computed) == (600, 600)
    actions = fast.act(x)
    np.testing.assert_array_equal(actions, plain.act(x))
    assert len(np.unique(actions[:200])) > 1  # not one draw copied to every duplicate


def test_a_one_layer_model_runs_without_the_plan():
    """With one block, block 0 is the last block (last query only): no table to look up."""
    one_layer = GPT(dataclasses.replace(PRESETS["tiny"], n_layer=1)).eval()
    policy = Policy(one_layer, device="cpu")
    assert policy._plan is None
    x = tokens(20, 7)
    np.testing.assert_array_equal(policy.logits(x),
                                  Policy(one_layer, device="cpu", shortcuts=False).logits(x))


def test_swap_during_concurrent_act_gives_whole_answers_of_one_model():
    m1, m2 = confident(random_model("tiny", 1)), confident(random_model("tiny", 2))
    x = tokens(24, 5)
    policy = Policy(m1, device="cpu", greedy=True, batch_size=8)
    out1 = policy.act(x)
    policy.set_model(m2)
    out2 = policy.act(x)
    assert (out1 != out2).any()
    results, errors = [], []

    def worker():
        try:
            for _ in range(10):
                results.append(policy.act(x))
        except Exception as exc:  # pragma: no cover - reported below
            errors.append(exc)

    threads = [threading.Thread(target=worker) for _ in range(2)]
    for t in threads:
        t.start()
    for i in range(20):
        policy.set_model(m1 if i % 2 else m2)
    for t in threads:
        t.join()
    assert not errors
    assert all(np.array_equal(r, out1) or np.array_equal(r, out2) for r in results)


def test_in_memory_model_is_copied_not_modified():
    model = random_model("tiny", 1).train()
    Policy(model, device="cpu")
    assert model.training and next(model.parameters()).requires_grad


def test_device_and_precision_choices():
    assert resolve_device("cpu") == torch.device("cpu")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="CUDA is not available"):
            resolve_device("cuda")
        assert resolve_device(None) in (torch.device("cpu"), torch.device("mps"))
    with pytest.raises(ValueError, match="unsupported device"):
        resolve_device("meta")
    with pytest.raises(ValueError, match="precision"):
        resolve_precision("fp8", torch.device("cpu"))
    assert resolve_precision("float32", torch.device("cpu")) == torch.float32


def test_bfloat16_keeps_confident_decisions():
    # Decisions with a clear margin do not change under bf16 autocast (the benchmark measures
    # the agreement rate on near-uniform models too).
    model = confident(random_model("tiny", 6))
    x = tokens(160, 6)
    fp32 = Policy(model, device="cpu", greedy=True, precision="float32")
    logits = torch.from_numpy(fp32.logits(x))
    top2 = logits.topk(2, dim=1).values
    clear = (top2[:, 0] - top2[:, 1]) > 0.5
    assert clear.sum() > 60
    for precision in ("bfloat16", "bfloat16-full"):
        bf16 = Policy(model, device="cpu", greedy=True, precision=precision)
        agree = fp32.act(x) == bf16.act(x)
        assert agree[clear.numpy()].all(), precision
        assert np.abs(bf16.logits(x) - logits.numpy()).max() < 0.25, precision
    assert next(model.parameters()).dtype == torch.float32  # the caller's model untouched
