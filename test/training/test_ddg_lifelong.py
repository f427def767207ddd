"""`mapf-gpt ddg --lifelong`: collection from lifelong episodes, its window rises, and its
DAgger labels towards every agent's current goal."""
import argparse

import numpy as np
import pytest
import torch

from mapf_gpt_core.instances import Instance
from training import ddg, ddg_lifelong, shards
from training import expert_data as gen

SMALL = ["--agents", "4", "--sizes", "8", "--maze-ratio", "0.5", "--time-limit", "0.2",
         "--max-steps", "24", "--dedupe", "none", "--max-wait-fraction", "1"]


def _args(*argv):
    p = argparse.ArgumentParser()
    ddg.add_arguments(p)
    return p.parse_args(list(argv))


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    from mapf_gpt_core.checkpoint import save_checkpoint
    from mapf_gpt_core.model import GPT, PRESETS

    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("w") / "w.pt"
    save_checkpoint(path, GPT(PRESETS["tiny"]))
    return path


def test_goals_per_step_follow_the_goal_changes():
    inst = Instance(np.zeros((3, 3), bool), [[0, 0], [2, 2]], [[0, 1], [2, 1]])
    goals = ddg_lifelong.goals_per_step(inst, [[1, 0, 1, 1], [3, 1, 0, 2]], 4)
    assert goals[0].tolist() == [[0, 1], [2, 1]]
    assert goals[1].tolist() == goals[2].tolist() == [[1, 1], [2, 1]]
    assert goals[4].tolist() == [[1, 1], [0, 2]]


def test_a_window_where_the_policy_waits_rises_and_one_where_it_follows_the_expert_does_not():
    from mapf_gpt_core.expert import solve

    grid = np.zeros((1, 7), bool)
    inst = Instance(grid, [[0, 0]], [[0, 6]])
    fast = {"algorithm": "lacam", "time_limit": 0.5}
    plan = np.asarray(solve(grid, inst.starts, inst.goals, algorithm="lacam").paths)
    goals = np.repeat(inst.goals[None], len(plan), axis=0)
    _, rises = ddg_lifelong.window_rises(inst, plan, goals, 2, fast, 0)
    assert np.allclose(rises, 0)
    waiting = np.concatenate([plan[:1]] * 3 + [plan[1:]])  # two waits first
    goals = np.repeat(inst.goals[None], len(waiting), axis=0)
    ts, rises = ddg_lifelong.window_rises(inst, waiting, goals, 2, fast, 0)
    assert rises[0] == 2 and ts[0] == 0


def test_lifelong_collection_writes_pairs_and_the_throughput(tmp_path, weights):
    for mode in ("dagger", "ddg"):
        argv = [*SMALL, "--mode", mode, "--instances", "2", "--instances-per-shard", "2",
                "--stride", "4", "--horizon", "4", "--greedy", "--lifelong", "--algorithm", "lacam",
                "--min-delta", "0"]
        args = _args(*argv)
        settings = ddg.collect_settings(args, weights, 0)
        assert settings["ddg"]["lifelong"] is True
        out = tmp_path / mode
        manifest = ddg.collect(out, settings, args.instances, workers=1, progress=False)
        shard = manifest["splits"]["train"]["shards"][0]
        assert "policy_throughput" in shard
        tokens, actions = shards.open_npy_pair(out / shard["tokens"], out / shard["actions"])
        assert len(actions) > 0 and tokens.shape == (len(actions), 256)


def test_lifelong_dagger_labels_are_the_expert_first_moves_towards_current_goals(weights):
    from mapf_gpt_core.expert import paths_to_actions, solve
    from mapf_gpt_core.rollout import rollout_many

    args = _args(*SMALL, "--mode", "dagger", "--stride", "4", "--greedy", "--lifelong",
                 "--algorithm", "lacam")
    settings = ddg.collect_settings(args, weights, 0)
    seed = settings["seeds"]["train_base"]
    inst = ddg_lifelong.lifelong_of(gen.instance_for_seed(settings, seed)[0], seed)
    pol = ddg._policy(settings)
    res = rollout_many([inst], pol, 24, keep_trajectory=True)[0]
    goals = ddg_lifelong.goals_per_step(inst, res.goal_changes, len(res.actions))
    assert res.metrics["goals_reached"] == len(res.goal_changes)
    tokens, actions, info = ddg_lifelong.dagger_pairs(inst, res.trajectory, res.actions, goals,
                                                      settings, seed)
    rows = 0
    for t in range(0, len(res.actions), 4):
        if len(np.unique(goals[t], axis=0)) < len(goals[t]):
            continue
        sol = solve(inst.grid, res.trajectory[t], goals[t], time_limit=0.2, seed=seed + t,
                    algorithm="lacam")
        want = paths_to_actions(np.asarray(sol.paths)[:2])[0]
        np.testing.assert_array_equal(actions[rows:rows + inst.num_agents], want)
        rows += inst.num_agents
    assert rows == len(actions) > 0


def test_a_lifelong_run_keeps_the_iteration_with_the_best_throughput():
    more_csr = {"CSR_maze32": 0.5, "CSR_random16": 1.0, "ISR_maze32": 0.9, "ISR_random16": 1.0,
                "throughput_maze32": 1.0, "throughput_random16": 0.8}
    more_goals = dict(more_csr, CSR_maze32=0.25, throughput_maze32=1.2)
    assert max([more_csr, more_goals], key=lambda r: ddg.selection_key(r, True)) is more_goals
    assert max([more_csr, more_goals], key=lambda r: ddg.selection_key(r, False)) is more_csr
