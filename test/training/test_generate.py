"""Expert data generation: valid shards whose actions are the expert's plan, resumable, with a manifest."""
import argparse
import json

import numpy as np
import pytest

from mapf_gpt_core.cli import run_main
from mapf_gpt_core import fileio
from training import collection
from training import expert_data
from training import generate as gen
from training import loader, pairs, shards


def _settings(**over):
    p = argparse.ArgumentParser()
    gen.add_arguments(p)
    argv = ["--agents", "4,6", "--sizes", "8,9", "--maze-ratio", "0.5", "--instances-per-shard", "2",
            "--algorithm", "lacam", "--time-limit", "1.0", "--max-steps", "64", "--dedupe", "none",
            "--max-wait-fraction", "1"]
    for k, v in over.items():
        argv += [f"--{k.replace('_', '-')}", str(v)]
    return gen.settings_from_args(p.parse_args(argv))


def test_shards_hold_the_expert_plan_step_by_step(tmp_path):
    from mapf_gpt_core.expert import paths_to_actions, solve, validate_plan
    from mapf_gpt_core.tokenizer import Tokenizer

    settings = _settings()
    manifest = collection.generate(tmp_path, settings, shards=1, val_shards=1, workers=1, progress=False)
    shards.verify_dataset(tmp_path)
    entry = manifest["splits"]["train"]["shards"][0]
    tokens, actions = shards.open_npy_pair(tmp_path / entry["tokens"], tmp_path / entry["actions"])
    assert entry["num_solved"] >= 1 and len(actions) == entry["num_samples"] > 0
    # rebuild the same instances, plan them again (LaCAM with a seed is deterministic) and check
    # the stored rows are each agent's observation and the plan's action, step by step
    offset = 0
    for seed in range(entry["seed_start"], entry["seed_stop"]):
        inst, kind, spec = expert_data.instance_for_seed(settings, seed)
        sol = solve(inst.grid, inst.starts, inst.goals, time_limit=1.0, seed=seed, algorithm="lacam")
        if sol.status != "solved":
            continue
        validate_plan(inst.grid, inst.starts, inst.goals, sol.paths)
        plan_actions = paths_to_actions(sol.paths)
        n, steps = inst.num_agents, len(plan_actions)
        np.testing.assert_array_equal(actions[offset:offset + steps * n], plan_actions.reshape(-1))
        # first step: tokens of the start positions with no history
        tok = Tokenizer(inst.grid)
        tok.reset(inst.starts, inst.goals)
        first = tok.update(inst.starts, inst.goals, np.full(n, -1))
        np.testing.assert_array_equal(tokens[offset:offset + n], first)
        # the last step's tokens see the plan's second-to-last positions and its history
        tok2 = Tokenizer(inst.grid)
        tok2.reset(inst.starts, inst.goals)
        last = np.full(n, -1)
        for t in range(steps):
            obs = tok2.update(sol.paths[t], inst.goals, last)
            last = plan_actions[t]
        np.testing.assert_array_equal(tokens[offset + (steps - 1) * n:offset + steps * n], obs)
        offset += steps * n
    assert offset == len(actions)
    # the manifest records what made the data
    m = json.loads((tmp_path / shards.MANIFEST).read_text())
    assert m["settings"] == settings
    assert m["counts"]["train"]["samples"] == len(actions)
    assert m["counts"]["val"]["instances"] == 2
    val = m["splits"]["val"]["shards"][0]
    assert val["seed_start"] >= gen.VAL_SEED_BASE  # validation seeds never overlap training seeds
    assert entry["sha256"]["tokens"] == fileio.file_digest(tmp_path / entry["tokens"])


def test_resume_and_extend_neither_duplicate_nor_lose_shards(tmp_path):
    settings = _settings(agents=4)
    collection.generate(tmp_path, settings, shards=1, val_shards=0, workers=1, progress=False)
    first = shards.read_manifest(tmp_path)["splits"]["train"]["shards"][0]
    # an interrupted run: shard 1's files exist but the manifest never recorded it
    manifest = collection.generate(tmp_path, settings, shards=2, val_shards=0, workers=1, progress=False)
    shard1 = manifest["splits"]["train"]["shards"][1]
    m = shards.read_manifest(tmp_path)
    m["splits"]["train"]["shards"] = m["splits"]["train"]["shards"][:1]
    fileio.atomic_write_json(tmp_path / shards.MANIFEST, shards.update_counts(m))
    manifest = collection.generate(tmp_path, settings, shards=3, val_shards=0, workers=2, progress=False)
    entries = manifest["splits"]["train"]["shards"]
    assert [s["index"] for s in entries] == [0, 1, 2]
    assert entries[0]["sha256"] == first["sha256"]          # untouched
    assert entries[1]["sha256"] == shard1["sha256"]         # rebuilt identically (deterministic seeds)
    assert [s["seed_start"] for s in entries] == [0, 2, 4]
    assert manifest["counts"]["train"]["samples"] == sum(s["num_samples"] for s in entries)
    shards.verify_dataset(tmp_path)
    assert not list(tmp_path.rglob("*.tmp"))


def test_other_settings_refuse_to_mix(tmp_path):
    collection.generate(tmp_path, _settings(agents=4), shards=1, val_shards=0, workers=1, progress=False)
    with pytest.raises(shards.DatasetError, match="other settings"):
        collection.generate(tmp_path, _settings(agents=5), shards=2, val_shards=0, workers=1, progress=False)


def test_dedupe_removes_repeated_pairs_within_a_shard(tmp_path):
    settings = _settings(agents=4, dedupe="pair")
    manifest = collection.generate(tmp_path, settings, shards=1, val_shards=0, workers=1, progress=False)
    e = manifest["splits"]["train"]["shards"][0]
    tokens, actions = loader.load_all(tmp_path)
    rows = np.concatenate([tokens, actions[:, None]], 1)
    assert len({r.tobytes() for r in rows}) == len(rows)
    assert e["samples_before_dedupe"] == e["num_samples"] + e["duplicates_removed"]


def test_wait_cap_keeps_moves_and_caps_waits(tmp_path):
    full = collection.generate(tmp_path / "all", _settings(agents=6), shards=1, val_shards=0, workers=1, progress=False)
    capped = collection.generate(tmp_path / "cap", _settings(agents=6, max_wait_fraction=0.2), shards=1, val_shards=0,
                          workers=1, progress=False)
    a_full = loader.load_all(tmp_path / "all")[1]
    t_cap, a_cap = loader.load_all(tmp_path / "cap")
    e = capped["splits"]["train"]["shards"][0]
    assert (a_full == 0).mean() > 0.2                     # plans end with agents parked on goals
    assert e["parked_waits_dropped"] == len(a_full) - len(a_cap) > 0
    assert (a_cap != 0).sum() == (a_full != 0).sum()      # every move is kept
    # capped at 20 %, unless no parked wait was left to drop
    assert (a_cap == 0).mean() <= 0.2 + 1e-9 or not (pairs.on_goal_mask(t_cap) & (a_cap == 0)).any()


def test_cli_help_and_bad_options(capsys):
    from mapf_gpt_core import cli

    with pytest.raises(SystemExit):
        cli.main(["generate", "--help"])
    text = capsys.readouterr().out
    for opt in ("--maze-ratio", "--workers", "--dedupe", "--val-shards", "--time-limit"):
        assert opt in text
    p = argparse.ArgumentParser()
    gen.add_arguments(p)
    assert run_main(gen.main, p.parse_args(["--densities", "0.5,0.1", "--out", "/nonexistent/x"])) == 2
    assert "--densities" in capsys.readouterr().err


def test_maze_style_picks_the_maze_family():
    pogema = _settings(maze_ratio=1.0)
    corridor = _settings(maze_ratio=1.0, maze_style="corridor", maze_corridors=2)
    assert pogema["generator"]["maze_style"] == "pogema"  # MAPF-GPT's family is the default
    for seed in range(3):
        assert expert_data.instance_for_seed(pogema, seed)[2].startswith("maze:")
        assert expert_data.instance_for_seed(corridor, seed)[2].startswith("maze:") and \
            expert_data.instance_for_seed(corridor, seed)[2].endswith(":2:1")
    # manifests written before the option keep their corridor mazes
    old = {**corridor, "generator": {k: v for k, v in corridor["generator"].items() if k != "maze_style"}}
    assert expert_data.instance_for_seed(old, 0)[2] == expert_data.instance_for_seed(corridor, 0)[2]


def test_a_bug_is_not_reported_as_a_user_error(tmp_path, monkeypatch):
    def broken(*a, **k):
        raise ValueError("a bug")

    monkeypatch.setattr(gen, "generate", broken)
    p = argparse.ArgumentParser()
    gen.add_arguments(p)
    with pytest.raises(ValueError, match="a bug"):
        gen.main(p.parse_args(["--out", str(tmp_path / "d"), "--shards", "1"]))


def test_resume_rebuilds_a_corrupt_shard(tmp_path):
    settings = _settings(agents=4)
    manifest = collection.generate(tmp_path, settings, shards=2, val_shards=0, workers=1, progress=False)
    good = [dict(s) for s in manifest["splits"]["train"]["shards"]]
    path = tmp_path / good[1]["tokens"]
    data = bytearray(path.read_bytes())
    data[-1] ^= 0x01
    path.write_bytes(bytes(data))
    manifest = collection.generate(tmp_path, settings, shards=2, val_shards=0, workers=1, progress=False)
    assert [s["sha256"] for s in manifest["splits"]["train"]["shards"]] == [s["sha256"] for s in good]
    shards.verify_dataset(tmp_path)


def _lacam_star_settings(**over):
    """LaCAM* (the default expert) on instances big enough for its anytime part to matter."""
    p = argparse.ArgumentParser()
    gen.add_arguments(p)
    argv = ["--agents", "16", "--sizes", "12", "--maze-ratio", "0.5", "--instances-per-shard", "2",
            "--max-steps", "64", "--dedupe", "none", "--max-wait-fraction", "1"]
    for k, v in over.items():
        argv += [f"--{k.replace('_', '-')}", str(v)]
    return gen.settings_from_args(p.parse_args(argv))


def test_two_clean_runs_with_the_default_expert_write_identical_shards(tmp_path):
    settings = _lacam_star_settings(expert_budget=3000)
    assert settings["solver"] == {"algorithm": "lacam*", "time_limit": 2.0, "budget": 3000}
    a = collection.generate(tmp_path / "a", settings, shards=2, val_shards=0, workers=1, progress=False)
    b = collection.generate(tmp_path / "b", settings, shards=2, val_shards=0, workers=2, progress=False)
    assert [s["sha256"] for s in a["splits"]["train"]["shards"]] == \
        [s["sha256"] for s in b["splits"]["train"]["shards"]]
    assert a["counts"] == b["counts"]


def test_the_default_is_a_budget_and_the_time_limit_stays_an_option():
    assert _lacam_star_settings()["solver"]["budget"] == 20000
    timed = _lacam_star_settings(expert_budget=0, time_limit=0.5)
    assert timed["solver"] == {"algorithm": "lacam*", "time_limit": 0.5}  # as manifests had it
    assert expert_data.expert_options(timed) == {"algorithm": "lacam*", "time_limit": 0.5}


def _children(pid):
    """Pool workers of process `pid` (spawned interpreters running multiprocessing's spawn_main)."""
    from pathlib import Path as P

    out = []
    for proc in P("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            ppid = int((proc / "stat").read_text().rsplit(")", 1)[1].split()[1])
            cmd = (proc / "cmdline").read_bytes()
        except (OSError, IndexError, ValueError):
            continue
        if ppid == pid and b"spawn_main" in cmd:
            out.append(int(proc.name))
    return out


def _alive(pid):
    from pathlib import Path as P

    try:
        state = (P("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGKILL"])
def test_workers_stop_with_the_main_process(tmp_path, sig):
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path as P

    out = tmp_path / "d"
    cmd = [sys.executable, "-m", "training.generate", "--out", str(out), "--shards", "40", "--val-shards", "0",
           "--instances-per-shard", "2", "--agents", "32", "--sizes", "20", "--workers", "2", "--no-progress"]
    proc = subprocess.Popen(cmd, cwd=P(__file__).resolve().parents[2], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    workers = []
    while time.time() < deadline and len(workers) < 2:
        time.sleep(0.2)
        workers = _children(proc.pid)
    assert len(workers) == 2, proc.communicate(timeout=30)
    def recorded() -> int:  # shards the manifest lists: the workers are past their first ones
        try:
            return len(json.loads((out / shards.MANIFEST).read_text())["splits"]["train"]["shards"])
        except (OSError, ValueError, KeyError):
            return 0
    busy_by = time.time() + 120
    while time.time() < busy_by and not recorded() and proc.poll() is None:
        time.sleep(0.05)
    assert recorded(), "no shard recorded in 120 s"
    proc.send_signal(getattr(signal, sig))
    _, stderr = proc.communicate(timeout=60)
    if sig == "SIGTERM":
        assert proc.returncode == 128 + signal.SIGTERM and "stopped by SIGTERM" in stderr, stderr[-2000:]
    gone_by = time.time() + 2.0
    while time.time() < gone_by and any(_alive(w) for w in workers):
        time.sleep(0.05)
    assert not any(_alive(w) for w in workers)  # so nothing can write after this line
    listed = {s["tokens"] for s in json.loads((out / shards.MANIFEST).read_text())["splits"]["train"]["shards"]}
    on_disk = {f"train/{p.name}" for p in (out / "train").glob("*.tokens.npy")} if (out / "train").exists() else set()
    assert on_disk <= listed  # no worker went on to write a shard the manifest does not list
    if sig == "SIGTERM":
        assert not list(out.rglob("*.tmp"))
