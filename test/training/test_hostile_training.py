"""Hostile data and options for the training commands: shard paths that are FIFOs or devices,
bit rot that keeps a file's size and mtime, Arrow offsets outside their buffer, worker counts
beyond the jobs, and options that a resumed run would silently ignore."""
import argparse
import os
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mapf_gpt_core.errors import OptionError
from mapf_gpt_core import fileio
from training import shards
from training import train as tr
from training.loader import open_sources
from training.shards import DatasetError
from training.train_config import TrainConfig
from training.workers import capped_workers

REPO = Path(__file__).resolve().parents[2]
CLI = f"{shlex.quote(sys.executable)} -m mapf_gpt_core.cli"
TINY = ["--preset", "tiny", "--n-layer", "1", "--n-embd", "32", "--n-head", "2"]


def _dataset(root: Path, n: int = 64) -> dict:
    rng = np.random.default_rng(0)
    manifest = shards.empty_manifest({"test": "hostile"})
    for split, count in (("train", n), ("val", 16)):
        t = rng.integers(0, shards.VOCAB_SIZE, (count, shards.NUM_TOKENS), dtype=np.uint8)
        a = rng.integers(0, shards.NUM_ACTIONS, count, dtype=np.uint8)
        manifest["splits"][split]["shards"].append(shards.write_shard(root, split, 0, t, a))
    fileio.atomic_write_json(root / shards.MANIFEST, shards.update_counts(manifest))
    return manifest


def _cli(argv: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(f"{CLI} {argv}", shell=True, capture_output=True, text=True, timeout=timeout, cwd=REPO)


@pytest.mark.parametrize("kind", ["fifo", "device"])
def test_a_shard_that_is_a_fifo_or_a_device_is_refused_unopened(tmp_path, kind):
    manifest = _dataset(tmp_path)
    name = manifest["splits"]["train"]["shards"][0]["tokens"]
    os.unlink(tmp_path / name)
    if kind == "fifo":
        os.mkfifo(tmp_path / name)
    else:
        os.symlink("/dev/zero", tmp_path / name)
    for call in (lambda: open_sources(tmp_path, "train"), lambda: shards.verify_dataset(tmp_path),
                 lambda: open_sources(tmp_path, "train", checksums=False)):
        with pytest.raises(DatasetError, match="not a regular file"):
            call()
    got = _cli(f"dataset verify {tmp_path}", timeout=60)
    assert got.returncode == 2 and "not a regular file" in got.stderr and "Traceback" not in got.stderr, got.stderr


def test_a_shard_larger_than_its_rows_is_refused_before_hashing(tmp_path):
    manifest = _dataset(tmp_path)
    name = manifest["splits"]["train"]["shards"][0]["actions"]
    with open(tmp_path / name, "r+b") as f:
        f.truncate(3 << 30)                                   # sparse: no disk used
    with pytest.raises(DatasetError, match="more than the limit"):
        shards.verify_shards(tmp_path, manifest["splits"]["train"]["shards"])


def test_bit_rot_that_keeps_size_and_mtime_is_found_on_the_next_run(tmp_path):
    manifest = _dataset(tmp_path)
    entries = manifest["splits"]["train"]["shards"]
    open_sources(tmp_path, "train")                          # a first, verified run
    path = tmp_path / entries[0]["tokens"]
    st = path.stat()
    with open(path, "r+b") as f:                              # 64 bytes flipped in the data
        f.seek(st.st_size - 100)
        block = bytearray(f.read(64))
        f.seek(st.st_size - 100)
        f.write(bytes(b ^ 0xFF for b in block))
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert path.stat().st_size == st.st_size and path.stat().st_mtime_ns == st.st_mtime_ns
    with pytest.raises(DatasetError, match="corrupt"):
        open_sources(tmp_path, "train")


def _arrow_with_offsets(path: Path, offsets: np.ndarray) -> None:
    """A valid two-row file whose offsets buffer is then overwritten in place (pyarrow's
    writer refuses to write bad offsets; a damaged or hostile file has them all the same)."""
    from training.arrow_ipc import write_arrow

    write_arrow(path, np.zeros((2, shards.NUM_TOKENS), np.uint8), np.zeros(2, np.uint8))
    data = path.read_bytes()
    good = np.array([0, 256, 512], np.int32).tobytes()
    assert data.count(good) == 1
    path.write_bytes(data.replace(good, offsets.astype(np.int32).tobytes()))


@pytest.mark.parametrize("first", [-256, 2 ** 31 - 600])
def test_arrow_offsets_outside_the_values_are_one_error(tmp_path, first):
    from training.arrow_ipc import read_arrow

    path = tmp_path / "bad.arrow"
    _arrow_with_offsets(path, first + np.arange(3) * 256)
    with pytest.raises(DatasetError, match=str(path)):
        read_arrow(path)
    got = _cli(f"dataset from-arrow {path} --out {tmp_path / 'ds'}", timeout=60)
    assert got.returncode == 2 and "Traceback" not in got.stderr, got.stderr


def test_worker_counts_are_capped_at_the_jobs_and_the_cores():
    assert capped_workers(100_000, 1, cores=2) == 1
    assert capped_workers(12, 1, cores=16) == 1
    assert capped_workers(12, 40, cores=2) == 2
    assert capped_workers(3, 40, cores=16) == 3
    assert capped_workers(4, 0, cores=2) == 1


def test_generate_with_far_more_workers_than_jobs_starts_one(tmp_path, monkeypatch):
    import multiprocessing

    from training import generate as gen

    p = argparse.ArgumentParser()
    gen.add_arguments(p)
    settings = gen.settings_from_args(p.parse_args(
        ["--agents", "4", "--sizes", "8", "--instances-per-shard", "1", "--algorithm", "lacam",
         "--time-limit", "1.0", "--max-steps", "32", "--dedupe", "none", "--max-wait-fraction", "1"]))
    started = []
    real = multiprocessing.get_context

    def spy(method=None):
        if method == "spawn":                                # generate's worker pool
            started.append(method)
        return real(method)
    monkeypatch.setattr(multiprocessing, "get_context", spy)
    manifest = gen.generate(tmp_path, settings, shards=1, val_shards=0, workers=100_000, progress=False)
    assert manifest["counts"]["train"]["shards"] == 1
    assert started == []                                     # one job: served in this process


def _args(*argv):
    p = argparse.ArgumentParser()
    tr.add_arguments(p)
    return p.parse_args(list(argv))


def _config(*argv) -> TrainConfig:
    return TrainConfig.from_args(_args(*argv))


def test_options_a_resumed_run_would_ignore_are_refused(tmp_path):
    from mapf_gpt_core.checkpoint import save_checkpoint
    from mapf_gpt_core.model import random_model

    _dataset(tmp_path / "data")
    init = tmp_path / "init.pt"
    save_checkpoint(init, random_model("tiny", seed=1))
    common = ["--data", str(tmp_path / "data"), "--batch-size", "8", "--max-steps", "4", "--threads", "1",
              "--eval-interval", "0", "--out", str(tmp_path / "run")]
    tr.train(_config(*common, *TINY, "--steps-this-run", "1"))
    ckpt = str(tmp_path / "run" / tr.CHECKPOINT_NAME)
    with pytest.raises(OptionError, match="--init-from .* conflicts with resuming"):
        tr.train(_config(*common, *TINY, "--resume", "auto", "--init-from", str(init)))
    with pytest.raises(OptionError, match="n_layer 3 vs 1"):
        tr.train(_config(*common, "--preset", "2M", "--n-layer", "3", "--resume", ckpt))
    # the same options as the run started with, or none about the model, resume as before
    summary = tr.train(_config(*common, *TINY, "--resume", ckpt, "--steps-this-run", "1"))
    assert summary["step"] == 2
    summary = tr.train(_config(*common, "--resume", "auto", "--steps-this-run", "1"))
    assert summary["step"] == 3


def test_a_run_started_from_weights_resumes_with_the_same_init_from(tmp_path):
    from mapf_gpt_core.checkpoint import save_checkpoint
    from mapf_gpt_core.model import random_model

    _dataset(tmp_path / "data")
    init = tmp_path / "init.pt"
    save_checkpoint(init, random_model("tiny", seed=1))
    common = ["--data", str(tmp_path / "data"), "--batch-size", "8", "--max-steps", "3", "--threads", "1",
              "--eval-interval", "0", "--out", str(tmp_path / "run"), "--init-from", str(init), "--resume", "auto"]
    tr.train(_config(*common, "--steps-this-run", "1"))
    assert tr.train(_config(*common))["step"] == 3            # what `mapf-gpt ddg` does each iteration
