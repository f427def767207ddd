"""The Ray backend (training/ray_backend.py) on a local Ray of two CPUs: it writes the same
shards as the process pool, it listens on the loopback only, and ddg --async-collect collects
each iteration with the weights its help names."""
import argparse
import json
import os
import subprocess
from pathlib import Path

import pytest
import ray  # a requirement (requirements.txt): a venv without it fails here, never skips

from mapf_gpt_core.checkpoint import save_checkpoint
from mapf_gpt_core.errors import OptionError
from mapf_gpt_core.model import random_model
from training import ddg
from training import collection
from training import generate as gen
from training import ray_backend, shards

pytestmark = pytest.mark.slow  # a local Ray takes 10-30 s to start on the shared 2-core machine

SMALL = ["--agents", "4,6", "--sizes", "8,9", "--maze-ratio", "0.5", "--max-steps", "32"]


@pytest.fixture(scope="module")
def local_ray():
    with ray_backend.RaySession(num_cpus=2) as session:
        assert session.owned
        yield session
    assert not ray.is_initialized()


def _shard_files(root: Path) -> dict:
    manifest = shards.read_manifest(root)
    return {(split, s["index"]): ((root / s["tokens"]).read_bytes(), (root / s["actions"]).read_bytes(), s["sha256"])
            for split in shards.SPLITS for s in manifest["splits"][split]["shards"]}


def _generate_settings():
    p = argparse.ArgumentParser()
    gen.add_arguments(p)
    # the default deterministic expert budget: a shard's content does not depend on the clock
    return gen.settings_from_args(p.parse_args(SMALL + ["--instances-per-shard", "2"]))


def test_generate_on_ray_writes_the_shards_the_process_pool_writes(tmp_path, local_ray):
    settings = _generate_settings()
    collection.generate(tmp_path / "processes", settings, shards=3, val_shards=1, workers=2, progress=False)
    collection.generate(tmp_path / "ray", settings, shards=3, val_shards=1, progress=False, pool=ray_backend.RayShardPool())
    ours, theirs = _shard_files(tmp_path / "ray"), _shard_files(tmp_path / "processes")
    assert len(ours) == 4 and ours == theirs
    shards.verify_dataset(tmp_path / "ray")


def _ddg_args(tmp_path, *extra):
    p = argparse.ArgumentParser()
    ddg.add_arguments(p)
    weights = tmp_path / "start.pt"
    if not weights.exists():
        save_checkpoint(weights, random_model("tiny", 0))
    return p.parse_args(["--weights", str(weights), "--mode", "dagger", "--instances", "4",
                         "--instances-per-shard", "2", "--greedy", "--no-progress", "--eval-instances", "0",
                         "--steps", "4", "--batch-size", "16", "--warmup-steps", "1", "--threads", "1",
                         *SMALL, *extra])


def test_ddg_collection_on_ray_writes_the_shards_the_process_pool_writes(tmp_path, local_ray):
    args = _ddg_args(tmp_path)
    settings = ddg.collect_settings(args, Path(args.weights), 0)
    ddg.collect(tmp_path / "processes", settings, args.instances, workers=2, progress=False)
    ddg.collect(tmp_path / "ray", settings, args.instances, progress=False,
                pool=ray_backend.RayShardPool(ddg.build_shard))
    ours, theirs = _shard_files(tmp_path / "ray"), _shard_files(tmp_path / "processes")
    assert len(ours) == 2 and ours == theirs


def _descendants(pid: int) -> set[int]:
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                fields = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()
            except OSError:  # exited meanwhile
                continue
            children.setdefault(int(fields[1]), []).append(int(entry))
    found, todo = set(), [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            found.add(child)
            todo.append(child)
    return found


def test_the_local_ray_listens_on_the_loopback_only(local_ray):
    from ray._private import services

    assert services.get_node_ip_address() == ray_backend.LOOPBACK
    assert ray.util.get_node_ip_address() == ray_backend.LOOPBACK
    ours = _descendants(os.getpid()) | {os.getpid()}
    listening = subprocess.run(["ss", "-Htlnup"], capture_output=True, text=True, check=True).stdout
    addresses = []
    for line in listening.splitlines():
        pids = {int(p.split("=")[1]) for p in line.split("users:")[-1].replace(")", ",").split(",")
                if p.startswith("pid=")} if "users:" in line else set()
        if pids & ours:
            addresses.append(line.split()[4].rsplit(":", 1)[0])
    assert len(addresses) >= 3  # the GCS, the raylet, the driver's core worker at least
    assert set(addresses) <= {"127.0.0.1", "[::ffff:127.0.0.1]", "[::1]"}, addresses


def test_collection_weights_lag_one_iteration_with_async_collect():
    done = [{"weights": f"iter_{k:02d}/weights.pt"} for k in range(3)]
    start = Path("start.pt")
    assert [ddg.collection_weights(start, done, k, lag=0) for k in range(4)] == \
        [start] + [Path(f"iter_{k:02d}/weights.pt") for k in range(3)]
    assert [ddg.collection_weights(start, done, k, lag=1) for k in range(4)] == \
        [start, start, Path("iter_00/weights.pt"), Path("iter_01/weights.pt")]


def test_async_collect_fine_tunes_while_collecting_with_the_weights_it_names(tmp_path, local_ray):
    data = tmp_path / "bc"
    collection.generate(data, _generate_settings(), shards=2, val_shards=1, workers=1, progress=False)
    out = tmp_path / "run"
    args = _ddg_args(tmp_path, "--data", str(data), "--out", str(out), "--iterations", "3", "--backend", "ray",
                     "--async-collect")
    state = ddg.run(args)
    records = state["iterations"]
    assert state["async_collect"] and [r["iteration"] for r in records] == [0, 1, 2]
    expected = [args.weights, args.weights, str(out / "iter_00" / "weights.pt")]
    assert [r["collected_with"] for r in records] == expected
    for k, weights in enumerate(expected):  # the data's own manifests say the same
        manifest = json.loads((out / f"iter_{k:02d}" / "data" / shards.MANIFEST).read_text())
        assert manifest["settings"]["ddg"]["weights"] == weights
        assert (out / f"iter_{k:02d}" / "weights.pt").exists()
    # resuming the finished run without the flag would change whose weights collect: refused
    args.async_collect = False
    args.iterations = 4
    with pytest.raises(ddg.RunStateError, match="async-collect"):
        ddg.run(args)


def test_async_collect_needs_the_ray_backend(tmp_path):
    args = _ddg_args(tmp_path, "--data", str(tmp_path), "--out", str(tmp_path / "run"), "--async-collect")
    with pytest.raises(OptionError, match="--backend ray"):
        ddg.run(args)
    assert not (tmp_path / "run").exists()  # refused before any work
