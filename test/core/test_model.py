"""The MAPF-GPT network and its checkpoint files (reference layout, refusal of bad files)."""
import contextlib
import dataclasses
import os
import pickle

import pytest
import torch

from mapf_gpt_core import tokenizer
from mapf_gpt_core.checkpoint import (CheckpointError, load_checkpoint, read_checkpoint,
                                      save_checkpoint)
from mapf_gpt_core.model import GPT, PRESETS, GPTConfig, random_model

# Parameter names of MAPF-GPT's GPT (bias=False), per block N.
REFERENCE_BLOCK_KEYS = ["ln_1.weight", "attn.c_attn.weight", "attn.c_proj.weight",
                        "ln_2.weight", "mlp.c_fc.weight", "mlp.c_proj.weight"]
REFERENCE_MODEL_ARGS = {"n_layer", "n_head", "n_embd", "block_size", "bias", "vocab_size",
                        "dropout"}


def tokens(n, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randint(0, 67, (n, 256), generator=g)


def reference_keys(n_layer):
    keys = ["transformer.wte.weight", "transformer.wpe.weight", "transformer.ln_f.weight",
            "lm_head.weight"]
    keys += [f"transformer.h.{i}.{k}" for i in range(n_layer) for k in REFERENCE_BLOCK_KEYS]
    return set(keys)


def test_shapes_match_the_tokenizer():
    assert GPTConfig().vocab_size == tokenizer.VOCAB_SIZE == 67
    assert GPTConfig().block_size == tokenizer.NUM_TOKENS == 256


def test_2m_preset_has_the_published_parameter_count():
    # Per block 12*C^2 (qkv 3C^2, proj C^2, MLP 8C^2) + 2*C (two LayerNorm weights, no bias).
    # C=160, L=5: 5*307,520 + tied wte/head 67*160 + ln_f 160 = 1,548,480 (nanoGPT's count,
    # which leaves out the 256*160 = 40,960 position embeddings). The paper rounds this to
    # "2M"; 6M and 85M are the same formula for (8, 256) and (12, 768).
    model = GPT(PRESETS["2M"])
    assert model.get_num_params() == 5 * (12 * 160 ** 2 + 2 * 160) + 67 * 160 + 160 == 1_548_480
    assert model.get_num_params(non_embedding=False) == 1_548_480 + 256 * 160
    with torch.device("meta"):  # shapes only: no memory, no initialisation
        assert GPT(PRESETS["6M"]).get_num_params() == 6_312_960
        assert GPT(PRESETS["85M"]).get_num_params() == 85_005_312


def test_parameter_names_are_the_references():
    for name in ("tiny", "2M"):
        model = GPT(PRESETS[name])
        assert set(model.state_dict()) == reference_keys(PRESETS[name].n_layer)
    model = GPT(PRESETS["tiny"])
    assert model.lm_head.weight is model.transformer.wte.weight  # tied


@pytest.mark.parametrize("config", [PRESETS["tiny"], PRESETS["2M"],
                                    dataclasses.replace(PRESETS["tiny"], bias=True)])
def test_last_position_shortcut_equals_full_forward(config):
    torch.manual_seed(1)
    model = GPT(config).eval()
    if config.bias:  # make the biases matter
        for name, p in model.named_parameters():
            if name.endswith("bias"):
                torch.nn.init.normal_(p, std=0.1)
    x = tokens(6)
    with torch.inference_mode():
        full = model.forward_full(x)[:, -1]
        fast = model(x)
        assert fast.shape == (6, 5)
        torch.testing.assert_close(fast, full[:, :5], rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(model.last_logits(x), full, rtol=1e-5, atol=1e-5)
        # uint8 input (what the tokenizer gives) is the same
        torch.testing.assert_close(model(x.to(torch.uint8)), fast)


@pytest.mark.parametrize("config", [PRESETS["tiny"], PRESETS["2M"],
                                    dataclasses.replace(PRESETS["tiny"], bias=True)],
                         ids=["tiny", "2M", "tiny-bias"])
@pytest.mark.parametrize("precision", ["float32", "autocast", "bfloat16-full"])
def test_inference_plan_gives_the_plain_forwards_logits_bit_for_bit(config, precision):
    """The table's rows come from a matmul over 67 x 256 rows, the plain forward's from one
    over batch x 256 rows, and the plan's MLPs run in slices: on this CPU every row gets the
    same bits either way (batch sizes below, above and not a multiple of the table's or the
    slice's, a slice smaller than a batch, a shorter sequence too)."""
    torch.manual_seed(2)
    model = GPT(config).eval()
    for name, p in model.named_parameters():
        if name.endswith("bias"):  # make the biases matter
            torch.nn.init.normal_(p, std=0.1)
    if precision == "bfloat16-full":
        model = model.to(torch.bfloat16)
    autocast = (torch.autocast("cpu", dtype=torch.bfloat16) if precision == "autocast"
                else contextlib.nullcontext())
    with torch.inference_mode(), autocast:
        plans = [model.inference_plan(), model.inference_plan(mlp_rows=1000)]
        for rows, length, seed in ((1, 256, 0), (37, 256, 1), (300, 256, 2), (70, 100, 3)):
            x = tokens(rows, seed)[:, :length]
            plain = model(x)
            for plan in plans:
                assert torch.equal(model(x, plan), plain), (rows, length, plan.mlp_rows)
        skewed = torch.randint(0, 5, (64, 256), generator=torch.Generator().manual_seed(4))
        assert torch.equal(model(skewed, plans[1]), model(skewed))


def test_inference_plan_is_for_inference_with_two_or_more_layers():
    model = random_model("tiny")
    plan = model.inference_plan()
    assert plan.embedding.shape == (67 * 256, model.config.n_embd)
    assert plan.qkv.shape == (67 * 256, 3 * model.config.n_embd)
    assert not plan.qkv.requires_grad
    with pytest.raises(ValueError, match="inference"):
        model(tokens(2), plan)  # eval mode, but gradients on
    with torch.no_grad(), pytest.raises(ValueError, match="inference"):
        model.train()(tokens(2), plan)
    with pytest.raises(ValueError, match="mlp_rows"):
        model.inference_plan(mlp_rows=0)
    one_layer = GPT(dataclasses.replace(PRESETS["tiny"], n_layer=1))
    with pytest.raises(ValueError, match="at least 2 layers"):
        one_layer.inference_plan()


def test_forward_rejects_wrong_shapes():
    model = random_model("tiny")
    with pytest.raises(ValueError, match="shape"):
        model(torch.zeros(256, dtype=torch.long))
    with pytest.raises(ValueError, match="sequence length"):
        model(torch.zeros((1, 257), dtype=torch.long))


def test_random_model_is_seeded_and_leaves_global_rng_alone():
    state = torch.random.get_rng_state()
    a, b, c = random_model("tiny", 3), random_model("tiny", 3), random_model("tiny", 4)
    assert torch.equal(torch.random.get_rng_state(), state)
    assert torch.equal(a.lm_head.weight, b.lm_head.weight)
    assert not torch.equal(a.lm_head.weight, c.lm_head.weight)


def test_checkpoint_round_trip_in_reference_layout(tmp_path):
    model = random_model("tiny", 5)
    path = save_checkpoint(tmp_path / "ckpt.pt", model, iter_num=7, best_val_loss=0.25,
                           config={"lr": 1e-3, "note": "x"})
    raw = torch.load(path, weights_only=True)
    assert {"model", "model_args", "iter_num", "best_val_loss", "config"} == set(raw)
    # What MAPF-GPT's own loader does: GPTConfig(**model_args) accepts exactly its fields.
    assert set(raw["model_args"]) == REFERENCE_MODEL_ARGS
    assert set(raw["model"]) == reference_keys(2)
    loaded = load_checkpoint(path)
    assert not loaded.training
    x = tokens(4)
    with torch.inference_mode():
        torch.testing.assert_close(loaded(x), model(x), rtol=0, atol=0)
    ckpt = read_checkpoint(path)
    assert ckpt.metadata == {"iter_num": 7, "best_val_loss": 0.25,
                             "config": {"lr": 1e-3, "note": "x"}}
    assert ckpt.config == model.config
    assert [p.name for p in tmp_path.iterdir()] == ["ckpt.pt"]  # no temp file left behind


def nanogpt_style_file(path, model, prefix="", with_optimizer=True):
    """A file laid out the way MAPF-GPT's train.py writes it."""
    state = {prefix + k: v for k, v in model.state_dict().items()}
    ckpt = {"model": state, "model_args": model.config.to_dict(), "iter_num": 30000,
            "best_val_loss": torch.tensor(0.5), "config": {"batch_size": 4096, "compile": True}}
    if with_optimizer:
        opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
        model(tokens(2)).sum().backward()
        opt.step()
        model.zero_grad()
        ckpt["optimizer"] = opt.state_dict()
        ckpt["model"] = {prefix + k: v for k, v in model.state_dict().items()}
    torch.save(ckpt, path)
    return model


@pytest.mark.parametrize("prefix", ["", "_orig_mod."])
def test_reference_files_load_with_and_without_compile_prefix(tmp_path, prefix):
    model = nanogpt_style_file(tmp_path / "ref.pt", random_model("tiny", 2).train(), prefix)
    loaded = load_checkpoint(tmp_path / "ref.pt")
    x = tokens(3)
    with torch.inference_mode():
        torch.testing.assert_close(loaded(x), model.eval()(x), rtol=0, atol=0)


def test_save_accepts_a_compiled_wrapper(tmp_path):
    model = random_model("tiny", 2)
    wrapped = torch.nn.Module()
    wrapped._orig_mod = model  # what torch.compile's OptimizedModule looks like
    save_checkpoint(tmp_path / "w.pt", wrapped)
    assert set(torch.load(tmp_path / "w.pt", weights_only=True)["model"]) == reference_keys(2)


def test_save_replaces_atomically_and_refuses_bad_metadata(tmp_path):
    path = tmp_path / "w.pt"
    save_checkpoint(path, random_model("tiny", 1))
    before = path.read_bytes()
    with pytest.raises(ValueError, match="weights-only"):
        save_checkpoint(path, random_model("tiny", 2), extra=object())
    with pytest.raises(ValueError, match="reserved"):
        save_checkpoint(path, random_model("tiny", 2), model_args={})
    assert path.read_bytes() == before
    save_checkpoint(path, random_model("tiny", 2))
    assert path.read_bytes() != before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["w.pt"]


class _Foreign:
    pass


def test_bad_files_raise_checkpoint_error(tmp_path):
    good = save_checkpoint(tmp_path / "good.pt", random_model("tiny", 1))
    data = good.read_bytes()
    cases = {}
    cases["missing"] = (tmp_path / "nope.pt", "no such weights file")
    (tmp_path / "trunc.pt").write_bytes(data[: len(data) // 2])
    cases["truncated"] = (tmp_path / "trunc.pt", "truncated or corrupt")
    (tmp_path / "text.pt").write_text("hello, not a checkpoint\n")
    cases["text"] = (tmp_path / "text.pt", "not a")
    with open(tmp_path / "pickle.pt", "wb") as f:
        pickle.dump({"model": _Foreign(), "model_args": {}}, f, protocol=2)
    cases["unsafe pickle"] = (tmp_path / "pickle.pt", "weights-only|not a readable")
    torch.save({"state_dict": {}}, tmp_path / "foreign.pt")
    cases["foreign dict"] = (tmp_path / "foreign.pt", "expected a dict with 'model'")
    torch.save([1, 2, 3], tmp_path / "list.pt")
    cases["list"] = (tmp_path / "list.pt", "not a MAPF-GPT checkpoint")
    big_vocab = GPT(dataclasses.replace(PRESETS["tiny"], vocab_size=100))
    save_checkpoint(tmp_path / "vocab.pt", big_vocab)
    cases["vocab"] = (tmp_path / "vocab.pt", "vocab_size=100.*tokenizer needs vocab_size=67")
    short = GPT(dataclasses.replace(PRESETS["tiny"], block_size=128))
    save_checkpoint(tmp_path / "ctx.pt", short)
    cases["context"] = (tmp_path / "ctx.pt", "block_size=128")
    raw = torch.load(good, weights_only=True)
    raw["model_args"]["n_embd"] = 32
    raw["model_args"]["n_head"] = 2
    torch.save(raw, tmp_path / "shape.pt")
    cases["shapes"] = (tmp_path / "shape.pt", "shapes do not match")
    raw = torch.load(good, weights_only=True)
    del raw["model"]["transformer.h.1.mlp.c_fc.weight"]
    torch.save(raw, tmp_path / "keys.pt")
    cases["missing key"] = (tmp_path / "keys.pt", "missing 1 keys")
    raw = torch.load(good, weights_only=True)
    raw["model"]["transformer.ln_f.weight"][0] = float("nan")
    torch.save(raw, tmp_path / "nan.pt")
    cases["nan"] = (tmp_path / "nan.pt", "non-finite")
    cases["directory"] = (tmp_path, "not a regular file")
    for name, (path, message) in cases.items():
        with pytest.raises(CheckpointError, match=message) as info:
            load_checkpoint(path)
        assert isinstance(info.value, ValueError), name
        assert str(path) in str(info.value), name


def test_grow_depth_keeps_the_policy_and_then_learns(tmp_path):
    from training.grow import grow

    small = random_model("tiny", seed=3)
    save_checkpoint(tmp_path / "small.pt", small)
    grow(tmp_path / "small.pt", 4, tmp_path / "grown.pt")
    ckpt = read_checkpoint(tmp_path / "grown.pt")
    grown = ckpt.model
    assert grown.config.n_layer == 4 and set(grown.state_dict()) == reference_keys(4)
    assert ckpt.metadata["grown_from"]["n_layer"] == 2
    x = tokens(32, seed=5)
    with torch.no_grad():
        assert torch.allclose(grown(x), small(x), atol=1e-5)
        # the last block (the readout) is the small model's last block
        assert torch.equal(grown.transformer.h[3].mlp.c_fc.weight, small.transformer.h[1].mlp.c_fc.weight)
    # the inserted blocks start as identities but do train: one step moves their projections
    grown.train()
    opt = torch.optim.SGD(grown.parameters(), lr=0.1)
    torch.nn.functional.cross_entropy(grown(x), torch.randint(0, 5, (32,))).backward()
    opt.step()
    assert grown.transformer.h[1].mlp.c_proj.weight.abs().sum() > 0
    with pytest.raises(ValueError, match="must exceed"):
        grow(tmp_path / "small.pt", 2, tmp_path / "same.pt")


def test_grow_command_names_a_bad_checkpoint(tmp_path, capsys):
    from mapf_gpt_core import cli

    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    assert cli.main(["grow", "--weights", str(tmp_path / "junk.pt"), "--n-layer", "4",
                     "--out", str(tmp_path / "out.pt")]) == 2
    assert "junk.pt" in capsys.readouterr().err and not (tmp_path / "out.pt").exists()


def _lying_file(tmp_path, name, **model_args):
    """The tiny model's tensors under model_args that claim another size (a 480 KB file that
    says n_embd = 10^6, or 64 layers of 4096)."""
    good = save_checkpoint(tmp_path / "good.pt", random_model("tiny", 1))
    raw = torch.load(good, weights_only=True)
    raw["model_args"].update(model_args)
    torch.save(raw, tmp_path / name)
    return tmp_path / name


@pytest.mark.parametrize("model_args,message", [
    ({"n_embd": 10 ** 6}, "n_embd=1000000 is beyond the limit"),
    ({"n_layer": 64, "n_embd": 4096, "n_head": 32}, "missing 372 keys"),
    ({"n_layer": 2, "n_embd": 4096, "n_head": 32}, "shapes do not match"),
    ({"n_layer": 10 ** 6}, "n_layer=1000000 is beyond the limit"),
    ({"n_head": 3}, "divisible"),
    ({"n_layer": 3}, "missing 6 keys"),
])
def test_model_args_are_checked_against_the_tensors_before_any_model_is_built(tmp_path, monkeypatch,
                                                                               model_args, message):
    from mapf_gpt_core import checkpoint

    built = []
    real_gpt = checkpoint.GPT

    def spy(config):
        # a model on the meta device holds no memory; any other is a real allocation
        if torch.get_default_device().type != "meta":
            built.append(config)
        return real_gpt(config)

    monkeypatch.setattr(checkpoint, "GPT", spy)
    path = _lying_file(tmp_path, "lying.pt", **model_args)
    with pytest.raises(CheckpointError, match=message) as info:
        read_checkpoint(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)
    # refused before the file's model is allocated: at most a bounded shape probe was built
    # (models up to CPU_SHAPES_PARAMS parameters give their shapes from a CPU build)
    def params(c):
        return 12 * c.n_layer * c.n_embd ** 2 + (c.vocab_size + c.block_size) * c.n_embd
    assert all(params(c) <= checkpoint.CPU_SHAPES_PARAMS for c in built), built
    built.clear()
    read_checkpoint(tmp_path / "good.pt")  # a true file still builds its model
    assert len(built) >= 1


def test_a_policy_keeps_its_weights_when_a_reload_lies_about_the_size(tmp_path):
    from mapf_gpt_core.policy import Policy

    policy = Policy(random_model("tiny", 3), device="cpu", greedy=True)
    before = policy.checkpoint_id
    x = tokens(8).to(torch.uint8).numpy()
    actions = policy.act(x)
    with pytest.raises(CheckpointError):
        policy.load_weights(_lying_file(tmp_path, "big.pt", n_layer=64, n_embd=4096, n_head=32))
    assert policy.checkpoint_id == before
    assert (policy.act(x) == actions).all()


def test_run_refuses_a_lying_checkpoint_in_one_line(tmp_path, capsys):
    from mapf_gpt_core import cli

    path = _lying_file(tmp_path, "big.pt", n_embd=10 ** 6)
    assert cli.main(["run", "--weights", str(path), "--map", "empty:8x8", "--agents", "2",
                     "--max-steps", "4"]) == 2
    err = capsys.readouterr().err.strip()
    assert "big.pt" in err and len(err.splitlines()) == 1
