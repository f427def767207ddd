"""Evaluation on the seeded held-out set."""
import argparse
import json

import numpy as np
import pytest

from mapf_gpt_core.cli import run_main
from training import evaluate as ev


def test_held_out_set_is_fixed_and_separate_from_training_seeds():
    a = ev.held_out_instances("random:12x12:0.2", 6, 3)
    b = ev.held_out_instances("random:12x12:0.2", 6, 3)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.grid, y.grid)
        np.testing.assert_array_equal(x.starts, y.starts)
        np.testing.assert_array_equal(x.goals, y.goals)
    assert len({x.grid.tobytes() for x in a}) == 3  # one map per instance
    seeds = [int(x.name.split("#")[1]) for x in a]
    assert min(seeds) >= ev.EVAL_SEED_BASE  # generate.py uses seeds below 2e9


def test_weight_selection_never_sees_the_reported_set(monkeypatch):
    # the in-training / DDG-loop check chooses best.pt: it must draw from --seed 1, not seed 0
    seen = []

    def fake_evaluate_policy(policy, specs, counts, instances, max_steps=128, seed=0, **kw):
        seen.append(seed)
        for spec in specs:
            for n in counts:
                reported = {r.name for r in ev.held_out_instances(spec, n, 16, seed=0)}
                assert not reported & {i.name for i in ev.held_out_instances(spec, n, instances, seed)}
        return [{"model": {"CSR": 0.0, "ISR": 0.0}}]

    from mapf_gpt_core.model import random_model

    monkeypatch.setattr(ev, "evaluate_policy", fake_evaluate_policy)
    out = ev.evaluate_model_quick(random_model("tiny", seed=0), "cpu", instances=2)
    assert seen == [ev.SELECTION_SEED, ev.SELECTION_SEED] and ev.SELECTION_SEED != 0
    assert set(out) == {"CSR_maze32", "ISR_maze32", "CSR_random16", "ISR_random16"}


def _weights_and_parser(tmp_path):
    """A random tiny checkpoint in tmp_path and evaluate's argument parser."""
    from mapf_gpt_core.checkpoint import save_checkpoint
    from mapf_gpt_core.model import random_model

    weights = tmp_path / "w.pt"
    save_checkpoint(weights, random_model("tiny", seed=0))
    p = argparse.ArgumentParser()
    ev.add_arguments(p)
    return weights, p


def test_evaluate_scores_policy_and_expert(tmp_path, capsys):
    from mapf_gpt_core.expert import solve
    from mapf_gpt_core.policy import Policy
    from mapf_gpt_core.rollout import rollout

    weights, p = _weights_and_parser(tmp_path)
    out = tmp_path / "r.json"
    args = p.parse_args(["--weights", str(weights), "--maps", "random:10x10:0.1", "--agents", "2,4",
                         "--instances", "2", "--max-steps", "24", "--expert", "--expert-time-limit", "0.2",
                         "--expert-algorithm", "lacam",
                         "--greedy", "--json", str(out)])
    assert run_main(ev.main, args) == 0
    rows = json.loads(out.read_text())["rows"]
    assert [r["agents"] for r in rows] == [2, 4]
    policy = Policy(str(weights), greedy=True, seed=0)
    for r in rows:
        # the rows are the means over the held-out instances, each episode played on its own
        insts = ev.held_out_instances("random:10x10:0.1", r["agents"], 2)
        episodes = [rollout(inst, policy, max_steps=24, keep_trajectory=False).metrics for inst in insts]
        plans = [solve(i.grid, i.starts, i.goals, time_limit=0.2, seed=k, algorithm="lacam")
                 for k, i in enumerate(insts)]
        for key in ("CSR", "ISR", "SoC", "makespan"):
            assert r["model"][key] == pytest.approx(np.mean([m[key] for m in episodes]), abs=1e-12), key
        assert 0.0 <= r["model"]["CSR"] <= r["model"]["ISR"] <= 1.0
        assert r["expert"]["CSR"] == 1.0 and r["expert"]["ISR"] == 1.0  # easy instances
        assert r["expert"]["SoC"] == np.mean([p.pogema_soc for p in plans])  # lacam: deterministic
    table = capsys.readouterr().out
    assert "| random:10x10:0.1 | 4 | 2 |" in table


def test_missing_weights_is_a_clear_error(tmp_path, capsys):
    p = argparse.ArgumentParser()
    ev.add_arguments(p)
    assert run_main(ev.main, p.parse_args(["--weights", str(tmp_path / "none.pt"), "--instances", "1"])) == 2
    assert "none.pt" in capsys.readouterr().err


def test_bad_options_are_one_line_and_bugs_surface(tmp_path, capsys, monkeypatch):
    p = argparse.ArgumentParser()
    ev.add_arguments(p)
    assert run_main(ev.main, p.parse_args(["--maps", "nonsense:3", "--instances", "1"])) == 2
    assert "nonsense:3" in capsys.readouterr().err
    assert run_main(ev.main, p.parse_args(["--seed", "100", "--instances", "1"])) == 2
    assert "--seed must be in 0..99" in capsys.readouterr().err

    def broken(*a, **k):
        raise ValueError("a bug")

    monkeypatch.setattr(ev, "evaluate_policy", broken)
    with pytest.raises(ValueError, match="a bug"):
        ev.main(p.parse_args(["--maps", "random:10x10:0.1", "--agents", "2", "--instances", "1"]))


def test_lifelong_evaluation_scores_throughput_of_each_instance_played_alone(tmp_path, capsys):
    from mapf_gpt_core.policy import Policy
    from mapf_gpt_core.rollout import rollout

    weights, p = _weights_and_parser(tmp_path)
    out = tmp_path / "r.json"
    args = p.parse_args(["--weights", str(weights), "--maps", "random:10x10:0.1", "--agents", "3",
                         "--instances", "2", "--max-steps", "20", "--greedy", "--lifelong",
                         "--shield", "cs-pibt", "--json", str(out)])
    assert run_main(ev.main, args) == 0
    row = json.loads(out.read_text())["rows"][0]
    draw = ev.held_out_draw("random:10x10:0.1", 3, 2)
    lifelong = ev.held_out_lifelong("random:10x10:0.1", 3, 2)
    assert [i.source.seed for i in lifelong] == [s for _, s in draw]  # each instance its own generator
    for (inst, _), life in zip(draw, lifelong):
        np.testing.assert_array_equal(life.goals, inst.goals)  # the one-shot goals come first
    policy = Policy(str(weights), greedy=True, seed=0)
    episodes = [rollout(i, policy, max_steps=20, keep_trajectory=False, shield="cs-pibt").metrics
                for i in lifelong]
    assert row["model"]["throughput"] == pytest.approx(np.mean([m["avg_throughput"] for m in episodes]))
    assert row["model"]["goals"] == pytest.approx(np.mean([m["goals_reached"] for m in episodes]))
    assert row["model"]["throughput"] == pytest.approx(row["model"]["goals"] / 20)
    assert row["model"]["goals"] > 0  # cs-pibt on an open 10x10 map reaches goals in 20 steps
    assert "| random:10x10:0.1 | 3 | 2 |" in capsys.readouterr().out
    args = p.parse_args(["--weights", str(weights), "--instances", "1", "--lifelong", "--expert"])
    assert run_main(ev.main, args) == 2
    assert "--expert" in capsys.readouterr().err


def test_lifelong_quick_check_adds_throughput():
    from mapf_gpt_core.model import random_model

    out = ev.evaluate_model_quick(random_model("tiny", seed=0), "cpu", instances=1, max_steps=8,
                                  lifelong=True)
    assert {"throughput_maze32", "throughput_random16"} <= set(out)
    assert all(v >= 0 for v in out.values())
