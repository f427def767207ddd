"""DDG / DAgger / plain data collection and the fine-tuning loop, and the 1:3 batch mix."""
import argparse
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from mapf_gpt_core.cli import run_main
from mapf_gpt_core.instances import Instance
from training import ddg
from training import collection
from training import expert_data
from training import generate as gen
from training import loader, shards

REPO = Path(__file__).resolve().parents[2]
SMALL = ["--agents", "4", "--sizes", "8", "--maze-ratio", "0.5", "--time-limit", "0.2",
         "--max-steps", "32", "--dedupe", "none", "--max-wait-fraction", "1"]


def _args(*argv):
    p = argparse.ArgumentParser()
    ddg.add_arguments(p)
    return p.parse_args(list(argv))


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    """A small untrained policy (collection only needs some policy; the shipped one works too)."""
    from mapf_gpt_core.checkpoint import save_checkpoint
    from mapf_gpt_core.model import GPT, PRESETS

    torch.manual_seed(0)
    cfg = PRESETS["tiny"]
    path = tmp_path_factory.mktemp("w") / "w.pt"
    save_checkpoint(path, GPT(cfg))
    return path


def _corridor_instance():
    """Two agents swap ends of an open 5x5 room (solvable, and any head-on policy stalls)."""
    grid = np.zeros((5, 5), bool)
    return Instance(grid, np.array([[2, 0], [2, 4]]), np.array([[2, 4], [2, 0]]), name="swap")


def _waiting_trajectory(inst, moves_first: int, waits: int):
    """Agent 0 walks right `moves_first` steps, then everyone waits `waits` steps."""
    pos = [inst.starts.copy()]
    acts = []
    for t in range(moves_first + waits):
        a = np.array([4 if t < moves_first else 0, 0])
        nxt = pos[-1].copy()
        if a[0] == 4:
            nxt[0, 1] += 1
        pos.append(nxt)
        acts.append(a)
    return np.array(pos), np.array(acts)


def test_projected_cost_rises_where_the_policy_stalls():
    # two agents on separate rows: the fast expert's plans are optimal, so J_t is exact
    inst = Instance(np.zeros((5, 5), bool), np.array([[0, 0], [4, 0]]), np.array([[0, 4], [4, 4]]), name="rows")
    traj, _ = _waiting_trajectory(inst, moves_first=0, waits=8)
    ts, costs = ddg.projected_costs(inst, traj, stride=4, fast={"algorithm": "lacam", "time_limit": 1.0}, seed=0)
    assert list(ts) == [0, 4, 8]
    # every step both agents stand still adds one step to each agent's arrival: +2 per step
    np.testing.assert_allclose(np.diff(costs), [8, 8])
    t, rise = ddg.worst_window(ts, costs)
    assert (t, rise) == (0, 8)


def test_worst_window_picks_the_largest_rise_and_skips_unknowns():
    ts = np.array([0, 4, 8, 12])
    assert ddg.worst_window(ts, np.array([10, 10, 18, np.nan])) == (4, 8.0)
    assert ddg.worst_window(ts, np.array([np.nan] * 4))[0] == -1


def test_ddg_pairs_carry_the_policy_history_and_replay_the_expert(tmp_path):
    from mapf_gpt_core.expert import paths_to_actions, solve
    from mapf_gpt_core.tokenizer import TOKEN_NO_ACTION, Tokenizer

    inst = _corridor_instance()
    traj, acts = _waiting_trajectory(inst, moves_first=1, waits=11)
    settings = gen.settings_from_args(_args(*SMALL, "--algorithm", "lacam"))
    settings["ddg"] = {"mode": "ddg", "stride": 4, "horizon": 3, "min_delta": 1.0,
                       "fast": {"algorithm": "lacam", "time_limit": 1.0}}
    tokens, actions, info = ddg.ddg_episode(inst, traj, acts, settings, seed=0)
    t = info["t"]
    assert info["rise"] >= 1 and t in (0, 4, 8)
    # the recorded actions are the accurate expert's plan from the policy's state at t
    sol = solve(inst.grid, traj[t], inst.goals, time_limit=0.2, seed=0, algorithm="lacam")
    plan = paths_to_actions(np.asarray(sol.paths))[:3]
    np.testing.assert_array_equal(actions, plan.reshape(-1))
    # the first observation is what a tokenizer sees that followed the policy's episode
    tok, last = Tokenizer(inst.grid), np.full(2, -1)
    tok.reset(inst.starts, inst.goals)
    for k in range(t + 1):
        seen = tok.update(traj[k], inst.goals, last)
        last = acts[k]
    np.testing.assert_array_equal(tokens[:2], seen)
    if t > 0:  # ... so its history is the policy's actions, not "no action"
        fresh, _ = expert_data.replay_tokenizer(inst)
        assert not np.array_equal(tokens[:2], fresh.update(traj[t], inst.goals, np.full(2, -1)))
        assert (tokens[:2] != TOKEN_NO_ACTION).any()


def test_no_loss_no_data():
    from mapf_gpt_core.expert import paths_to_actions, solve

    inst = _corridor_instance()
    sol = solve(inst.grid, inst.starts, inst.goals, time_limit=0.5, seed=0, algorithm="lacam")
    paths = np.asarray(sol.paths)
    settings = gen.settings_from_args(_args(*SMALL))
    settings["ddg"] = {"mode": "ddg", "stride": 2, "horizon": 4, "min_delta": 1.0,
                       "fast": {"algorithm": "lacam", "time_limit": 1.0}}
    tokens, actions, info = ddg.ddg_episode(inst, paths, paths_to_actions(paths), settings, seed=0)
    assert tokens is None and info["rise"] < 1  # the expert's own episode loses nothing


def _collect(tmp_path, weights, mode, **over):
    argv = [*SMALL, "--mode", mode, "--instances", "4", "--instances-per-shard", "2", "--stride", "4",
            "--horizon", "4", "--greedy"]
    for k, v in over.items():
        argv += [f"--{k.replace('_', '-')}", str(v)]
    args = _args(*argv)
    settings = ddg.collect_settings(args, weights, 0)
    return settings, ddg.collect(tmp_path, settings, args.instances, workers=1, progress=False)


def test_dagger_labels_visited_states_with_the_expert_first_action(tmp_path, weights):
    from mapf_gpt_core.expert import paths_to_actions, solve
    from mapf_gpt_core.rollout import rollout_many
    from mapf_gpt_core.tokenizer import Tokenizer

    settings, manifest = _collect(tmp_path, weights, "dagger", algorithm="lacam")
    shard = manifest["splits"]["train"]["shards"][0]
    tokens, actions = shards.open_npy_pair(tmp_path / shard["tokens"], tmp_path / shard["actions"])
    # rebuild shard 0's episodes (greedy policy: deterministic) and relabel them by hand
    insts = [expert_data.instance_for_seed(settings, s)[0] for s in range(shard["seed_start"], shard["seed_stop"])]
    pol = ddg._policy(settings)
    res = rollout_many(insts, pol, settings["episode"]["max_steps"], keep_trajectory=True, reset_policy=False)
    rows = 0
    for inst, r, seed in zip(insts, res, range(shard["seed_start"], shard["seed_stop"])):
        tok, last = Tokenizer(inst.grid), np.full(inst.num_agents, -1)
        tok.reset(inst.starts, inst.goals)
        for t in range(len(r.actions)):
            seen, last = tok.update(r.trajectory[t], inst.goals, last), r.actions[t]
            if t % 4 or (r.trajectory[t] == inst.goals).all():
                continue
            sol = solve(inst.grid, r.trajectory[t], inst.goals, time_limit=0.2, seed=seed + t, algorithm="lacam")
            want = paths_to_actions(np.asarray(sol.paths)[:2])[0]
            np.testing.assert_array_equal(actions[rows:rows + inst.num_agents], want)
            # the observation is the one the policy had there (shards keep pair order)
            np.testing.assert_array_equal(tokens[rows:rows + inst.num_agents], seen)
            rows += inst.num_agents
    assert rows == len(actions) > 0


def test_plain_mode_is_fresh_expert_data(tmp_path, weights):
    settings, manifest = _collect(tmp_path, weights, "plain", algorithm="lacam")
    shard = manifest["splits"]["train"]["shards"][0]
    assert shard["seed_start"] >= ddg.DDG_SEED_BASE  # never the BC data's or the held-out set's seeds
    tokens, actions, _ = expert_data.build_shard(settings, "train", 0)
    np.testing.assert_array_equal(loader.load_all(tmp_path)[1][:len(actions)], actions)


def test_mixed_batches_hold_the_mix_fraction_and_resume():
    a = loader.Source("a", np.zeros((300, shards.NUM_TOKENS), np.uint8), np.zeros(300, np.uint8))
    b = loader.Source("b", np.ones((100, shards.NUM_TOKENS), np.uint8), np.ones(100, np.uint8))
    mixed = loader.mixed_loader([a], [b], batch_size=16, fraction=0.25, seed=0)
    it = iter(mixed)
    for _ in range(30):  # runs past both sources' epochs
        tokens, actions = next(it)
        assert len(actions) == 16 and (actions == 1).sum() == 4
    state = mixed.state_dict()
    nxt = next(it)
    again = loader.mixed_loader([a], [b], batch_size=16, fraction=0.25, seed=0)
    again.load_state_dict(json.loads(json.dumps(state)))
    np.testing.assert_array_equal(next(iter(again))[0], nxt[0])
    with pytest.raises(ValueError, match="fraction"):
        loader.mixed_loader([a], [b], batch_size=16, fraction=1.0)


def test_loop_fine_tunes_resumes_and_extends(tmp_path, weights):
    from mapf_gpt_core.checkpoint import load_checkpoint

    bc = tmp_path / "bc"
    collection.generate(bc, gen.settings_from_args(_args(*SMALL, "--instances-per-shard", "2", "--algorithm", "lacam")),
                 shards=1, val_shards=1, workers=1, progress=False)
    common = [*SMALL, "--weights", str(weights), "--data", str(bc), "--out", str(tmp_path / "run"),
              "--instances", "2", "--instances-per-shard", "2", "--horizon", "4", "--steps", "3",
              "--batch-size", "8", "--eval-instances", "0", "--workers", "1", "--threads", "1",
              "--no-progress", "--min-delta", "0", "--algorithm", "lacam"]
    state = ddg.run(_args(*common, "--iterations", "1"))
    assert len(state["iterations"]) == 1
    first = state["iterations"][0]
    assert first["train_steps"] == 3 and first["samples"] > 0
    w1 = load_checkpoint(first["weights"])
    assert not torch.equal(next(w1.parameters()), next(load_checkpoint(weights).parameters()))
    # a finished run does nothing more; raising --iterations continues from iteration 1's weights
    assert ddg.run(_args(*common, "--iterations", "1"))["iterations"] == state["iterations"]
    state2 = ddg.run(_args(*common, "--iterations", "2"))
    assert [r["iteration"] for r in state2["iterations"]] == [0, 1]
    assert state2["iterations"][1]["collected_with"] == first["weights"]
    assert (tmp_path / "run" / "weights.pt").exists()
    m = shards.read_manifest(tmp_path / "run" / "iter_01" / "data")
    assert m["settings"]["ddg"]["weights"] == first["weights"]


def test_bad_inputs_give_clear_errors(tmp_path, weights, capsys):
    assert run_main(ddg.main, _args("--weights", str(weights), "--out", str(tmp_path / "r"))) == 2
    assert "--data" in capsys.readouterr().err
    assert run_main(ddg.main, _args("--weights", str(tmp_path / "missing.pt"), "--collect-only", "--out", str(tmp_path / "r"))) == 2
    assert "missing.pt" in capsys.readouterr().err


def test_fine_tuning_config_is_built_directly():
    args = _args("--data", "bc", "--steps", "40", "--lr", "1e-4", "--seed", "2", "--threads", "1")
    cfg = ddg._train_config(args, 3, [Path("a"), Path("b")], Path("w.pt"), Path("run"))
    assert (cfg.data, cfg.mix_data, cfg.init_from, cfg.out) == ("bc", "a,b", "w.pt", "run")
    assert (cfg.max_steps, cfg.lr, cfg.seed, cfg.eval_interval, cfg.resume, cfg.threads) == (40, 1e-4, 5, 10, "auto", 1)
    assert cfg.batch_size == 128 and cfg.warmup_steps == 50 and cfg.mix_fraction == 0.25


def test_help_groups_hold_their_options_and_bugs_surface(tmp_path, weights, monkeypatch):
    p = argparse.ArgumentParser()
    ddg.add_arguments(p)
    groups = {g.title: [a.dest for a in g._group_actions] for g in p._action_groups}
    assert all(groups[t] for t in groups if t not in ("positional arguments",)), groups  # no empty group
    assert groups["instances and the accurate expert"][:2] == ["agents", "maze_ratio"]
    assert p.get_default("time_limit") == 1.0  # ddg's own default for the accurate expert

    def broken(args):
        raise ValueError("a bug")

    monkeypatch.setattr(ddg, "run", broken)
    with pytest.raises(ValueError, match="a bug"):
        ddg.main(_args("--weights", str(weights), "--collect-only", "--out", str(tmp_path / "r")))
