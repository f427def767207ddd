"""Behavioural cloning: the loss falls, resume is exact, DDP runs on two CPU processes, errors are clear."""
import argparse
import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from mapf_gpt_core.cli import run_main
from mapf_gpt_core import fileio
from mapf_gpt_core.checkpoint import read_raw_checkpoint
from training import loader, shards
from training import train as tr
from training.train_config import TrainConfig

REPO = Path(__file__).resolve().parents[2]
TINY = ["--preset", "tiny", "--n-layer", "1", "--n-embd", "32", "--n-head", "2"]


def _learnable_dataset(root: Path, n=256, val=64):
    """The action is written in the last token, so a model can learn it in a few steps."""
    rng = np.random.default_rng(0)
    manifest = shards.empty_manifest({"test": "learnable"})
    for split, count, num_shards in (("train", n, 2), ("val", val, 1)):
        for i in range(num_shards):
            t = rng.integers(0, shards.VOCAB_SIZE, (count // num_shards, shards.NUM_TOKENS), dtype=np.uint8)
            a = rng.integers(0, shards.NUM_ACTIONS, count // num_shards, dtype=np.uint8)
            t[:, -1] = a + 45  # the 'w u d l r' history letters
            manifest["splits"][split]["shards"].append(shards.write_shard(root, split, i, t, a))
    fileio.atomic_write_json(root / shards.MANIFEST, shards.update_counts(manifest))


def _args(*argv):
    p = argparse.ArgumentParser()
    tr.add_arguments(p)
    return p.parse_args(list(argv))


def _config(*argv) -> TrainConfig:
    return TrainConfig.from_args(_args(*argv))


def _loss_of(ckpt: Path, data: Path) -> float:
    from mapf_gpt_core.checkpoint import load_checkpoint

    model = load_checkpoint(ckpt)
    tokens, actions = loader.load_all(data, "val")
    with torch.no_grad():
        logits = model(torch.from_numpy(tokens).long())
    return float(torch.nn.functional.cross_entropy(logits, torch.from_numpy(actions).long()))


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("bc")
    _learnable_dataset(root)
    return root


def test_few_steps_lower_the_validation_loss(data, tmp_path):
    common = [*TINY, "--data", str(data), "--batch-size", "32", "--lr", "3e-3", "--warmup-steps", "2",
              "--eval-interval", "0", "--threads", "1", "--log-interval", "5"]
    tr.train(_config(*common, "--out", str(tmp_path / "r0"), "--max-steps", "1", "--lr", "1e-9"))
    before = _loss_of(tmp_path / "r0" / tr.CHECKPOINT_NAME, data)
    summary = tr.train(_config(*common, "--out", str(tmp_path / "r1"), "--max-steps", "40"))
    after = _loss_of(tmp_path / "r1" / tr.CHECKPOINT_NAME, data)
    assert before > 1.5  # ~ln 5 at initialisation
    assert after < before - 0.5, (before, after)
    assert summary["best_val_loss"] < before - 0.5
    log = [json.loads(line) for line in open(tmp_path / "r1" / "log.jsonl")]
    assert any(r["event"] == "val" for r in log)
    assert all(r["samples_per_s"] > 0 for r in log if r["event"] == "train")
    # the run's picture is redrawn at every validation
    assert (tmp_path / "r1" / tr.CURVES_NAME).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_resume_continues_from_the_same_step_exactly(data, tmp_path):
    common = [*TINY, "--data", str(data), "--batch-size", "16", "--grad-accum", "2", "--max-steps", "12",
              "--warmup-steps", "3", "--eval-interval", "0", "--threads", "1", "--seed", "3"]
    tr.train(_config(*common, "--out", str(tmp_path / "straight")))
    first = tr.train(_config(*common, "--out", str(tmp_path / "split"), "--steps-this-run", "5"))
    assert first["step"] == 5
    raw = read_raw_checkpoint(tmp_path / "split" / tr.CHECKPOINT_NAME)
    assert raw["iter_num"] == 5 and "optimizer" in raw and raw["loader_state"]["position"] > 0
    second = tr.train(_config(*common, "--out", str(tmp_path / "split"), "--resume", "auto"))
    assert second["step"] == 12
    a = read_raw_checkpoint(tmp_path / "straight" / tr.CHECKPOINT_NAME)["model"]
    b = read_raw_checkpoint(tmp_path / "split" / tr.CHECKPOINT_NAME)["model"]
    for k in a:
        assert torch.equal(a[k], b[k]), k


def test_export_keeps_weights_only(data, tmp_path):
    tr.train(_config(*TINY, "--data", str(data), "--batch-size", "16", "--max-steps", "2", "--out", str(tmp_path),
                   "--threads", "1"))
    assert run_main(tr.main, _args("--export", str(tmp_path / tr.CHECKPOINT_NAME), str(tmp_path / "w.pt"))) == 0
    raw = torch.load(tmp_path / "w.pt", weights_only=True)
    assert "optimizer" not in raw and raw["iter_num"] == 2
    assert (tmp_path / "w.pt").stat().st_size < (tmp_path / tr.CHECKPOINT_NAME).stat().st_size


def test_bad_inputs_give_clear_errors(data, tmp_path, capsys):
    assert run_main(tr.main, _args("--data", str(tmp_path / "missing"), "--out", str(tmp_path / "r"))) == 2
    assert "does not exist" in capsys.readouterr().err
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"definitely not a checkpoint")
    assert run_main(tr.main, _args(*TINY, "--data", str(data), "--out", str(tmp_path / "r"), "--resume", str(bad))) == 2
    assert "bad.pt" in capsys.readouterr().err


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_ddp_with_two_cpu_processes(data, tmp_path):
    out = tmp_path / "ddp"
    env = dict(os.environ, OMP_NUM_THREADS="1", MASTER_ADDR="127.0.0.1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_addr", "127.0.0.1",
           "--master_port", str(_free_port()), "-m", "training.train", *TINY, "--data", str(data),
           "--out", str(out), "--batch-size", "16", "--grad-accum", "2", "--max-steps", "4",
           "--eval-interval", "2", "--threads", "1", "--backend", "gloo"]
    proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=150)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    log = [json.loads(line) for line in open(out / "log.jsonl")]
    start = next(r for r in log if r["event"] == "start")
    end = next(r for r in log if r["event"] == "end")
    assert start["world_size"] == 2
    assert end["step"] == 4 and end["samples_seen"] == 4 * 16 * 2 * 2
    raw = read_raw_checkpoint(out / tr.CHECKPOINT_NAME)
    assert raw["iter_num"] == 4


def test_options_come_from_train_config():
    # one definition: the parser's defaults are the dataclass's, and every field is an option
    import dataclasses

    assert TrainConfig.from_args(_args()) == TrainConfig()
    p = argparse.ArgumentParser()
    tr.add_arguments(p)
    dests = {a.dest for a in p._actions} - {"help"}
    assert dests == {f.name for f in dataclasses.fields(TrainConfig)}
    groups = [g.title for g in p._action_groups][2:]
    assert groups == ["data", "model", "optimisation", "run, logging and checkpoints"]
    # the checkpoint's `config` entry: the scalar fields, in field order
    cfg = _config("--export", "a.pt", "b.pt", "--lr", "1e-3")
    assert list(cfg.scalars()) == [f.name for f in dataclasses.fields(TrainConfig) if f.name != "export"]
    assert cfg.export == ["a.pt", "b.pt"] and cfg.scalars()["lr"] == 1e-3


def test_a_bug_is_not_reported_as_a_user_error(data, tmp_path, monkeypatch, capsys):
    # the CLI edge turns dataset, checkpoint and option errors into one line; any other
    # ValueError is a bug and must surface as one
    def broken(cfg):
        raise ValueError("a bug")

    monkeypatch.setattr(tr, "train", broken)
    with pytest.raises(ValueError, match="a bug"):
        tr.main(_args(*TINY, "--data", str(data), "--out", str(tmp_path / "r")))
    monkeypatch.undo()
    assert run_main(tr.main, _args(*TINY, "--data", str(data), "--out", str(tmp_path / "r"), "--log-interval", "0")) == 2
    assert "--log-interval must be at least 1" in capsys.readouterr().err
    assert run_main(tr.main, _args("--data", str(data), "--out", str(tmp_path / "r"), "--preset", "tiny",
                         "--n-head", "3")) == 2
    assert "divisible" in capsys.readouterr().err


def test_sigterm_stops_with_a_checkpoint_a_nonzero_exit_and_no_done(data, tmp_path):
    import signal
    import time

    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "training.train", *TINY, "--data", str(data), "--out", str(out),
           "--batch-size", "16", "--max-steps", "100000", "--log-interval", "1", "--eval-interval", "0",
           "--threads", "1"]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=dict(os.environ, OMP_NUM_THREADS="1"))
    deadline = time.time() + 120
    while time.time() < deadline and not (out / "log.jsonl").exists():
        time.sleep(0.2)
    while time.time() < deadline and '"event": "train"' not in (out / "log.jsonl").read_text():
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, stdout[-2000:] + stderr[-2000:]
    assert "done" not in stdout and "stopped by SIGTERM" in stderr
    raw = read_raw_checkpoint(out / tr.CHECKPOINT_NAME)  # the state is kept for --resume auto
    log = [json.loads(line) for line in open(out / "log.jsonl")]
    assert raw["iter_num"] == log[-1]["step"] and log[-1]["event"] == "stopped"
    assert not any(r["event"] == "end" for r in log)


def test_a_resumed_log_holds_each_step_once(data, tmp_path):
    import shutil

    common = [*TINY, "--data", str(data), "--batch-size", "16", "--max-steps", "12", "--warmup-steps", "2",
              "--eval-interval", "4", "--log-interval", "1", "--threads", "1", "--out", str(tmp_path)]
    tr.train(_config(*common, "--steps-this-run", "4"))
    shutil.copy(tmp_path / tr.CHECKPOINT_NAME, tmp_path / "step4.pt")
    tr.train(_config(*common, "--steps-this-run", "4", "--resume", "auto"))
    # the process dies at step 8 after logging it, before its checkpoint reached the disk:
    shutil.copy(tmp_path / "step4.pt", tmp_path / tr.CHECKPOINT_NAME)
    tr.train(_config(*common, "--resume", "auto"))
    log = [json.loads(line) for line in open(tmp_path / "log.jsonl")]
    for event in ("train", "val"):
        steps = [r["step"] for r in log if r["event"] == event]
        assert steps == sorted(set(steps)), (event, steps)
    assert [r["step"] for r in log if r["event"] == "train"] == list(range(1, 13))
