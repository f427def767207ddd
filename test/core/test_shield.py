"""Collision shields: every shielded joint move is conflict-free and never enters an obstacle;
an agent nobody else can reach gets its top choice; cs-pibt with the distance ranking is the
expert's PIBT; bad names and bad probabilities are refused with precise errors."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mapf_gpt_core import ACTION_MOVES
from mapf_gpt_core.expert import solve
from mapf_gpt_core.expert.grid import goal_distance_table, to_cells
from mapf_gpt_core.expert.pibt import initial_priorities
from mapf_gpt_core.instances import Instance, generate_instance, make_instance
from mapf_gpt_core.shield import (CSPIBTShield, NaiveShield, ShieldConfig, check_probabilities,
                                  make_shield, one_hot, shield_config)
from mapf_gpt_core.simulator import Simulator
from mapf_gpt_core.tokenizer import Tokenizer

CS_PIBT_VARIANTS = [ShieldConfig("cs-pibt", ranking, 1.0, order, distances, seed)
                    for ranking in ("blend", "policy", "distance")
                    for order in ("greedy", "sampled")
                    for distances in ("table", "window")
                    for seed in (0,)] + [
    ShieldConfig("cs-pibt", ranking, 1.0, "greedy", "table", 0, shield_patience=patience)
    for ranking in ("blend", "distance") for patience in (1, 4)]


def grid_from(rows):
    return np.array([[c == "#" for c in r] for r in rows], dtype=bool)


def assert_conflict_free(grid, before, actions):
    """The joint move of `actions` from `before`: on the map, off obstacles, no two agents on
    one cell, no two agents swapping cells."""
    after = before + ACTION_MOVES[actions]
    h, w = grid.shape
    assert ((after >= 0) & (after < (h, w))).all(), "a move leaves the map"
    assert not grid[after[:, 0], after[:, 1]].any(), "a move enters an obstacle"
    cells_after = after[:, 0] * w + after[:, 1]
    assert len(np.unique(cells_after)) == len(after), "vertex conflict"
    cells_before = before[:, 0] * w + before[:, 1]
    where_before = {c: i for i, c in enumerate(cells_before.tolist())}
    for i, c in enumerate(cells_after.tolist()):
        j = where_before.get(c)
        if j is not None and j != i:
            assert cells_after[j] != cells_before[i], f"agents {i} and {j} swap"
    return after


@st.composite
def episodes(draw):
    """A small random map, a valid instance on it, and per-step random policy outputs."""
    h = draw(st.integers(2, 10))
    w = draw(st.integers(2, 10))
    seed = draw(st.integers(0, 100_000))
    rng = np.random.default_rng(seed)
    grid = rng.random((h, w)) < draw(st.sampled_from([0.0, 0.1, 0.2, 0.35]))
    free = int((~grid).sum())
    if free < 2:
        grid[:] = False
        free = h * w
    n = draw(st.integers(1, max(1, min(24, free // 2))))
    try:
        inst = generate_instance(grid, n, seed=seed)
    except ValueError:  # too few cells in one component for n pairs: fewer agents
        inst = generate_instance(np.zeros((h, w), bool), 1, seed=seed)
    # probabilities with exact zeros, ties and near-certainty, as a trained policy gives
    kind = draw(st.sampled_from(["dirichlet", "peaked", "ties", "one-hot"]))
    steps = 4
    shape = (steps, inst.num_agents, 5)
    if kind == "dirichlet":
        p = rng.dirichlet(np.ones(5), size=shape[:2])
    elif kind == "peaked":
        p = rng.dirichlet(np.full(5, 0.1), size=shape[:2])
    elif kind == "ties":
        p = rng.integers(0, 3, size=shape).astype(float) + 1e-12
        p /= p.sum(axis=2, keepdims=True)
    else:
        p = one_hot(rng.integers(0, 5, size=steps * inst.num_agents)).reshape(shape)
    chosen = np.array([[rng.choice(5, p=row) for row in step] for step in p])
    return inst, p, chosen


def run_shield(shield, inst, probabilities, chosen, check):
    """Drive the shield through the simulator; `check(before, top, executed)` each step."""
    sim = Simulator(inst.grid, inst.starts, inst.goals, max_episode_steps=len(chosen))
    tok = Tokenizer(inst.grid)
    tok.reset(inst.starts, inst.goals)
    last = np.full(inst.num_agents, -1, dtype=np.int64)
    for p, a in zip(probabilities, chosen):
        if sim.done:
            break
        before = sim.positions.copy()
        tokens = tok.update(before, inst.goals, last)
        executed = shield.step(before, a, p, tokens=tokens)
        assert executed.dtype == np.int64 and executed.shape == (inst.num_agents,)
        after = assert_conflict_free(inst.grid, before, executed)
        check(before, p, a, executed)
        sim.step(executed)
        # a conflict-free joint move passes POGEMA's soft rules untouched
        assert np.array_equal(sim.executed_actions, executed)
        assert np.array_equal(sim.positions, after)
        last = a


def isolated_top_choices(grid, before, top):
    """Agents whose top choice (an action; -1 = unknown) is a free cell next to which no
    other agent stands, and next to whom no other agent stands: nobody else can want that
    cell, push them, or ask them for a swap."""
    h, w = grid.shape
    occupied = np.zeros((h, w), bool)
    occupied[before[:, 0], before[:, 1]] = True
    near = np.zeros((h + 2, w + 2), np.int64)  # agents at Manhattan distance <= 1, padded
    for dr, dc in ((0, 0), (-1, 0), (1, 0), (0, -1), (0, 1)):
        np.add.at(near, (before[:, 0] + 1 + dr, before[:, 1] + 1 + dc), 1)
    out = []
    for i, (pos, a) in enumerate(zip(before, top)):
        if a < 0:
            continue
        t = pos + ACTION_MOVES[a]
        if not (0 <= t[0] < h and 0 <= t[1] < w) or grid[t[0], t[1]]:
            continue
        if a != 0 and occupied[t[0], t[1]]:
            continue
        # the agent itself is within distance 1 of its own cell and of its target
        if near[pos[0] + 1, pos[1] + 1] == 1 and near[t[0] + 1, t[1] + 1] == 1:
            out.append(i)
    return out


PROPERTY = settings(max_examples=150, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


@PROPERTY
@given(episodes(), st.sampled_from(CS_PIBT_VARIANTS + [ShieldConfig("naive")]))
def test_every_shielded_joint_move_is_conflict_free(episode, config):
    inst, probabilities, chosen = episode
    shield = make_shield(config, inst)
    run_shield(shield, inst, probabilities, chosen, lambda *args: None)


def valid_actions(grid, pos):
    h, w = grid.shape
    ok = []
    for a in range(5):
        t = pos + ACTION_MOVES[a]
        ok.append(0 <= t[0] < h and 0 <= t[1] < w and not grid[t[0], t[1]])
    return np.array(ok)


@PROPERTY
@given(episodes(), st.sampled_from(["greedy", "sampled"]), st.sampled_from(["table", "window"]))
def test_an_agent_nobody_else_can_reach_gets_its_top_choice(episode, order, distances):
    inst, probabilities, chosen = episode
    shield = CSPIBTShield(inst.grid, inst.starts, inst.goals,
                          ShieldConfig("cs-pibt", "policy", 1.0, order, distances, 3))

    def check(before, p, a, executed):
        top = np.empty(len(before), np.int64)
        for i, pos in enumerate(before):
            ok = valid_actions(inst.grid, pos)
            if order == "sampled" and ok[a[i]]:
                top[i] = a[i]  # the policy's own choice comes first
            elif order == "sampled":
                top[i] = -1  # its first choice is a wall: the rest of the order is random
            else:
                # the most likely possible move; equal probabilities keep action order
                top[i] = int(np.argmax(np.where(ok, p[i], -1.0)))
        for i in isolated_top_choices(inst.grid, before, top):
            assert executed[i] == top[i], i

    run_shield(shield, inst, probabilities, chosen, check)


@PROPERTY
@given(episodes())
def test_naive_shield_lets_uncontested_moves_through(episode):
    inst, probabilities, chosen = episode

    def check(before, p, a, executed):
        h, w = inst.grid.shape
        targets = before + ACTION_MOVES[a]
        for i in range(len(before)):
            t = targets[i]
            if a[i] == 0:
                assert executed[i] == 0
                continue
            if not (0 <= t[0] < h and 0 <= t[1] < w) or inst.grid[t[0], t[1]]:
                assert executed[i] == 0
                continue
            others = np.delete(before, i, axis=0)
            if (np.abs(others - t).sum(axis=1) <= 1).any():
                continue  # someone stands on it or next to it
            assert executed[i] == a[i]
        # everything the naive shield changes becomes a wait
        changed = executed != a
        assert (executed[changed] == 0).all()

    run_shield(NaiveShield(inst.grid), inst, probabilities, chosen, check)


def test_wait_is_always_a_candidate():
    # agent 0 wants to go right into agent 1, whose only way out is agent 0's cell: with
    # every neighbour an obstacle, both must wait, and no shield may push anyone anywhere
    grid = grid_from(["###", "#..", "###"])
    inst = Instance(grid, [[1, 1], [1, 2]], [[1, 2], [1, 1]])
    for config in CS_PIBT_VARIANTS + [ShieldConfig("naive")]:
        shield = make_shield(config, inst)
        executed = shield.step(inst.starts, np.array([4, 3]), one_hot([4, 3]),
                               tokens=tokens_of(inst))
        assert executed.tolist() == [0, 0], config


def tokens_of(inst):
    tok = Tokenizer(inst.grid)
    tok.reset(inst.starts, inst.goals)
    return tok.update(inst.starts, inst.goals, np.full(inst.num_agents, -1))


@pytest.mark.parametrize("spec,n", [("maze:21x21", 32), ("random:20x20:0.2", 48),
                                    ("warehouse", 64)])
def test_distance_ranking_is_the_experts_pibt(spec, n):
    """cs-pibt ranked by distance, with table distances, is solve(algorithm="pibt") step for
    step: the same kernel, priorities and random stream."""
    for seed in range(4):
        inst = make_instance(spec, n, seed)
        plan = solve(inst.grid, inst.starts, inst.goals, algorithm="pibt", seed=seed,
                     max_steps=256).paths
        shield = CSPIBTShield(inst.grid, inst.starts, inst.goals,
                              ShieldConfig("cs-pibt", "distance", shield_seed=seed,
                                           shield_distances="table"))
        sim = Simulator(inst.grid, inst.starts, inst.goals, max_episode_steps=256)
        while not sim.done:
            # what the policy wants does not matter to the distance ranking
            sim.step(shield.step(sim.positions, np.full(n, 2), one_hot(np.full(n, 2))))
        assert np.array_equal(sim.history, plan)


def test_window_distances_match_the_table_where_the_window_covers_the_map():
    """On a map no wider than the 11 x 11 window, every distance the swap rule asks for is in
    the window, so window distances give the table's joint moves (same initial priorities)."""
    compared = 0
    for seed in range(12):
        inst = make_instance("random:6x6:0.15", 8, seed)
        table = CSPIBTShield(inst.grid, inst.starts, inst.goals,
                             ShieldConfig("cs-pibt", "distance", shield_distances="table"))
        window = CSPIBTShield(inst.grid, inst.starts, inst.goals,
                              ShieldConfig("cs-pibt", "distance", shield_distances="window"))
        window.priorities[:] = table.priorities
        sim = Simulator(inst.grid, inst.starts, inst.goals, max_episode_steps=64)
        tok = Tokenizer(inst.grid)
        tok.reset(inst.starts, inst.goals)
        last = np.full(8, -1)
        while not sim.done:
            tokens = tok.update(sim.positions, inst.goals, last)
            a = table.step(sim.positions, last.clip(0))
            assert np.array_equal(window.step(sim.positions, last.clip(0), tokens=tokens), a)
            sim.step(a)
            last = a
            compared += 1
    assert compared > 50


def test_naive_shield_rules():
    grid = grid_from([".....", ".....", "....."])
    # 0 and 1 want the same cell: both wait; 2 follows 3, which moves: both move; 4 and 5
    # swap: both wait; 6 wants the cell of 4 (who waits): it waits too
    starts = [[0, 0], [0, 2], [2, 0], [2, 1], [1, 2], [1, 3], [1, 1]]
    inst = Instance(grid, starts, [[2, 4], [2, 3], [0, 4], [0, 3], [0, 1], [1, 4], [1, 0]])
    actions = np.array([4, 3, 4, 4, 4, 3, 4])
    executed = NaiveShield(grid).step(inst.starts, actions)
    assert executed.tolist() == [0, 0, 4, 4, 0, 0, 0]
    # a rotation of four agents is conflict-free and goes through
    rot = Instance(grid, [[0, 0], [0, 1], [1, 1], [1, 0]], [[0, 1], [1, 1], [1, 0], [0, 0]])
    assert NaiveShield(grid).step(rot.starts, np.array([4, 2, 3, 1])).tolist() == [4, 2, 3, 1]


def test_shield_is_seeded():
    inst = make_instance("maze:21x21", 32, 5)
    rng = np.random.default_rng(0)
    p = rng.dirichlet(np.ones(5), size=32)
    a = p.argmax(axis=1)
    for order in ("greedy", "sampled"):
        runs = []
        for seed in (1, 1, 2):
            shield = CSPIBTShield(inst.grid, inst.starts, inst.goals,
                                  ShieldConfig("cs-pibt", "policy", 1.0, order, "table", seed))
            runs.append(shield.step(inst.starts, a, p))
        assert np.array_equal(runs[0], runs[1])


def test_unknown_names_are_refused_with_the_choices():
    with pytest.raises(ValueError, match="unknown shield 'pibt'; choose one of none, naive, "
                                         "cs-pibt"):
        shield_config("pibt")
    with pytest.raises(ValueError, match="unknown shield ranking 'learnt'"):
        ShieldConfig("cs-pibt", shield_ranking="learnt")
    with pytest.raises(ValueError, match="unknown shield order"):
        ShieldConfig("cs-pibt", shield_order="random")
    with pytest.raises(ValueError, match="weight"):
        ShieldConfig("cs-pibt", shield_weight=float("nan"))
    assert make_shield("none", make_instance("random:8x8:0.1", 2, 0)) is None
    assert ShieldConfig("cs-pibt").describe() == \
        "cs-pibt (blend, weight 1, greedy order, auto distances)"


@pytest.mark.parametrize("bad,match", [
    (np.full((2, 5), np.nan), "agent 0: .* not all finite"),
    (np.array([[1.0, 0, 0, 0, 0], [1.2, -0.2, 0, 0, 0]]), "agent 1: .* negative"),
    (np.ones((2, 4)) / 4, r"shape \(2, 5\)"),
    (np.ones((3, 5)) / 5, r"shape \(2, 5\)"),
    (np.array([[0.5, 0, 0, 0, 0], [1.0, 0, 0, 0, 0]]), "agent 0: .* sum to 0.5"),
    (np.array([["a"] * 5] * 2), "numbers"),
])
def test_probabilities_that_are_not_distributions_are_refused(bad, match):
    with pytest.raises(ValueError, match=match):
        check_probabilities(bad, 2)
    inst = make_instance("random:8x8:0.1", 2, 0)
    shield = make_shield("cs-pibt", inst)
    with pytest.raises(ValueError, match=match):
        shield.step(inst.starts, np.zeros(2, np.int64), bad)


def test_float32_probabilities_from_a_softmax_are_accepted():
    logits = np.random.default_rng(0).normal(size=(100, 5)).astype(np.float32)
    p = np.exp(logits) / np.exp(logits).sum(axis=1, keepdims=True)
    assert check_probabilities(p, 100).dtype == np.float64


def test_a_blocked_agent_yields_after_the_patience_runs_out():
    """A 1 x 3 corridor: agent 0 wants the far end, agent 1 was pushed there off its own goal.
    PIBT keeps agent 0 first for ever (both frozen); with patience 3 both stop improving, draw
    fresh priorities below 1, and the order changes until agent 1 gets home."""
    grid = np.zeros((1, 3), bool)
    starts, goals = np.array([[0, 0], [0, 1]]), np.array([[0, 2], [0, 1]])

    def play(patience):
        shield = CSPIBTShield(grid, starts, goals, ShieldConfig(
            "cs-pibt", "distance", shield_distances="table", shield_patience=patience))
        sim = Simulator(grid, starts, goals, max_episode_steps=16)
        prios = []
        while not sim.done:
            sim.step(shield.step(sim.positions, np.zeros(2, np.int64), one_hot(np.zeros(2, np.int64))))
            prios.append(shield.priorities.copy())
        return sim.history, np.array(prios)

    history, prios = play(0)
    assert (history[2:] == history[1]).all() and (prios[:, 0] > prios[:, 1]).all()
    history, prios = play(3)
    assert (prios[3] < 1).all()                      # redrawn after 3 steps without progress
    assert (prios[:, 1] > prios[:, 0]).any()         # agent 1 got ahead at some step ...
    assert (history[2:, 1] == goals[1]).all(-1).any()  # ... and went back to its goal


def test_patience_needs_distance_tables_and_a_count(monkeypatch):
    from mapf_gpt_core import shield as shield_module

    inst = make_instance("random:8x8:0.1", 2, 0)
    with pytest.raises(ValueError, match="patience .* tables and window distances have none"):
        make_shield(ShieldConfig("cs-pibt", shield_distances="window", shield_patience=4), inst)
    monkeypatch.setattr(shield_module, "TABLE_BUDGET_BYTES", 4 * 2 * 64 - 1)  # auto falls back
    with pytest.raises(ValueError, match="more than the 0 MiB budget"):
        make_shield(ShieldConfig("cs-pibt", shield_patience=4), inst)
    for bad in (-1, 2.5, True):
        with pytest.raises(ValueError, match="patience must be an integer >= 0"):
            ShieldConfig("cs-pibt", shield_patience=bad)
    assert ShieldConfig("cs-pibt", shield_patience=4).describe().endswith("patience 4)")


def test_window_distances_need_tokens():
    inst = make_instance("random:8x8:0.1", 2, 0)
    shield = make_shield(ShieldConfig("cs-pibt", shield_distances="window"), inst)
    with pytest.raises(ValueError, match="tokens"):
        shield.step(inst.starts, np.zeros(2, np.int64))


def test_auto_distances_fall_back_to_windows_on_big_instances(monkeypatch):
    from mapf_gpt_core import shield as shield_module

    inst = make_instance("random:16x16:0.1", 8, 0)
    assert make_shield("cs-pibt", inst).distances == "table"
    monkeypatch.setattr(shield_module, "TABLE_BUDGET_BYTES", 4 * 8 * 256 - 1)
    assert make_shield("cs-pibt", inst).distances == "window"


def test_initial_priorities_follow_pibt():
    inst = make_instance("maze:21x21", 16, 3)
    shield = CSPIBTShield(inst.grid, inst.starts, inst.goals, ShieldConfig("cs-pibt"))
    expected = np.empty(16)
    initial_priorities(to_cells(inst.starts, 21), goal_distance_table(inst.grid, inst.goals),
                       expected)
    assert np.array_equal(shield.priorities, expected)


def test_evaluate_takes_a_shield_name_and_refuses_unknown_ones(tmp_path, capsys):
    import json

    from mapf_gpt_core import cli
    from mapf_gpt_core.checkpoint import save_checkpoint
    from mapf_gpt_core.model import random_model

    weights = str(save_checkpoint(tmp_path / "w.pt", random_model("tiny", 0)))
    common = ["evaluate", "--weights", weights, "--maps", "random:8x8:0.1", "--agents", "6",
              "--instances", "2", "--max-steps", "8"]
    assert cli.main(common + ["--shield", "cs-pibt", "--json", str(tmp_path / "e.json")]) == 0
    assert "shield cs-pibt (blend" in capsys.readouterr().out
    assert json.loads((tmp_path / "e.json").read_text())["shield"].startswith("cs-pibt")
    assert cli.main(common + ["--shield", "soft"]) == 2
    assert capsys.readouterr().err == ("error: unknown shield 'soft'; choose one of none, "
                                       "naive, cs-pibt\n")


def test_dagger_collection_through_a_shield_observes_what_the_policy_saw(tmp_path):
    import argparse

    import torch

    from mapf_gpt_core.checkpoint import save_checkpoint
    from mapf_gpt_core.model import GPT, PRESETS
    from mapf_gpt_core.rollout import rollout
    from training import ddg, shards
    from training import expert_data
    from mapf_gpt_core.errors import OptionError

    torch.manual_seed(0)
    weights = save_checkpoint(tmp_path / "w.pt", GPT(PRESETS["tiny"]))
    p = argparse.ArgumentParser()
    ddg.add_arguments(p)
    argv = ["--agents", "6", "--sizes", "8", "--maze-ratio", "0.5", "--time-limit", "0.2",
            "--max-steps", "16", "--dedupe", "none", "--max-wait-fraction", "1", "--mode",
            "dagger", "--instances", "2", "--instances-per-shard", "2", "--stride", "4",
            "--greedy", "--fast-algorithm", "lacam"]
    assert "shield" not in ddg.collect_settings(p.parse_args(argv), weights, 0)["ddg"]
    with pytest.raises(OptionError, match="unknown shield 'soft'"):
        ddg.collect_settings(p.parse_args(argv + ["--shield", "soft"]), weights, 0)
    settings = ddg.collect_settings(p.parse_args(argv + ["--shield", "cs-pibt"]), weights, 0)
    assert settings["ddg"]["shield"] == "cs-pibt"
    manifest = ddg.collect(tmp_path / "data", settings, 2, workers=1, progress=False)
    shard = manifest["splits"]["train"]["shards"][0]
    tokens, _ = shards.open_npy_pair(tmp_path / "data" / shard["tokens"],
                                     tmp_path / "data" / shard["actions"])
    # the same episodes, watched: every stored observation is one the policy was shown
    seen = []
    policy = ddg._policy(settings)
    for s in range(shard["seed_start"], shard["seed_stop"]):
        inst = expert_data.instance_for_seed(settings, s)[0]
        rollout(inst, policy, 16, shield="cs-pibt", reset_policy=False,
                callback=lambda t, tok, a: seen.append(tok.copy()))
    seen = {row.tobytes() for step in seen for row in step}
    assert len(tokens) > 0 and all(row.tobytes() in seen for row in tokens)
