"""`mapf-gpt run --lifelong`: the planners run lifelong episodes, goal files are read, and a bad
goal file is one line naming the problem with exit status 2."""
import json

import numpy as np
import pytest

from mapf_gpt_core import cli
from mapf_gpt_core.instances import make_instance
from mapf_gpt_core.maps import write_movingai_map

AGENTS = 4


@pytest.fixture
def walled(tmp_path):
    """A 6x9 map cut by a wall at column 4 into two components; the instance of --seed 1."""
    grid = np.zeros((6, 9), dtype=bool)
    grid[:, 4] = True
    path = tmp_path / "walled.map"
    write_movingai_map(path, grid)
    inst = make_instance(str(path), AGENTS, 1)
    return path, grid, inst


def _same_side(inst, k, col_left, col_right):
    return col_left if inst.starts[k, 1] < 4 else col_right


def _good_sequences(inst):
    return [[[1, _same_side(inst, k, 0, 8)], [4, _same_side(inst, k, 2, 6)]]
            for k in range(AGENTS)]


def _run(*argv):
    return cli.main(["run", *map(str, argv), "--quiet"])


def test_pibt_with_goal_sequences_follows_them_and_reports_throughput(walled, tmp_path, capsys):
    path, grid, inst = walled
    goals = tmp_path / "goals.json"
    seqs = _good_sequences(inst)
    goals.write_text(json.dumps({"goals": {str(k): s for k, s in enumerate(seqs)}}))
    out = tmp_path / "out.json"
    assert _run("--map", path, "--agents", AGENTS, "--seed", 1, "--max-steps", 60, "--lifelong",
                "--goals", goals, "--planner", "pibt", "--output", out) == 0
    text = capsys.readouterr().out
    record = json.loads(out.read_text())
    reached = record["metrics"]["goals_reached"]
    assert reached >= 2 * AGENTS
    assert f"throughput {reached / 60:.4f} goals per step" in text
    assert record["goals"] == [s[0] for s in seqs]
    # every goal handed out is the next entry of that agent's sequence, cycling
    index = [0] * AGENTS
    for step, agent, r, c in record["lifelong"]["goal_changes"]:
        index[agent] = (index[agent] + 1) % 2
        assert [r, c] == seqs[agent][index[agent]]
        assert record["trajectory"][step][agent] == seqs[agent][index[agent] - 1]


def test_policy_planner_with_the_generator(tmp_path, capsys, monkeypatch):
    from mapf_gpt_core.commands import run as run_command
    monkeypatch.setattr(run_command, "DEFAULT_WEIGHTS", tmp_path / "absent.pt")
    out = tmp_path / "out.json"
    assert _run("--map", "empty:8x8", "--agents", 3, "--max-steps", 12, "--lifelong",
                "--shield", "cs-pibt", "--preset", "tiny", "--output", out) == 0
    record = json.loads(out.read_text())
    assert record["planner"] == "policy" and "avg_throughput" in record["metrics"]
    assert record["lifelong"]["goal_source"] == "goal generator (seed 0)"


@pytest.mark.parametrize("content, problem", [
    ("not json", "not JSON"),
    ({"goals": {"0": [], "1": [], "2": [], "3": []}}, "agent 0: its goal sequence is empty"),
    ("unknown", "agent id '7' does not exist (agents are 0..3)"),
    ("obstacle", "goal 1 of its sequence (2, 4) is an obstacle"),
    ("outside", "goal 0 of its sequence (6, 0) is off the 6x9 map"),
    ("other", "is not reachable from the agent's start (another connected component)"),
    ({"goals": {"0": [[0, 0]]}}, "agent 1 has no goal sequence"),
    ([[[0, 0]], [[0, 0]], [[0, 0]], [[0, 0]], [[0, 0]]], "goal sequence for agent 4, which does not exist"),
])
def test_bad_goal_files_are_one_line_and_exit_2(walled, tmp_path, capsys, content, problem):
    path, grid, inst = walled
    seqs = _good_sequences(inst)
    if content == "unknown":
        content = {"goals": {**{str(k): s for k, s in enumerate(seqs)}, "7": [[0, 0]]}}
    elif content == "obstacle":
        seqs[2][1] = [2, 4]
        content = seqs
    elif content == "outside":
        seqs[1][0] = [6, 0]
        content = seqs
    elif content == "other":
        seqs[3][1] = [0, _same_side(inst, 3, 8, 0)]
        content = seqs
    goals = tmp_path / "goals.json"
    goals.write_text(content if isinstance(content, str) else json.dumps(content))
    assert _run("--map", path, "--agents", AGENTS, "--seed", 1, "--lifelong", "--goals", goals,
                "--planner", "pibt") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("error: ")
    assert problem in err and str(goals) in err


def test_goals_without_lifelong_and_a_shield_with_pibt_are_usage_errors(capsys):
    assert _run("--goals", "x.json") == 2
    assert "--goals needs --lifelong" in capsys.readouterr().err
    assert _run("--lifelong", "--planner", "pibt", "--shield", "naive") == 2
    assert "--shield applies to the policy planner" in capsys.readouterr().err


def test_the_pibt_planner_takes_the_stall_rule_from_the_shield_options():
    from mapf_gpt_core.episode import Episode
    from mapf_gpt_core.planners import pibt_config, run_planner
    from mapf_gpt_core.shield import ShieldConfig
    from training.evaluate import held_out_lifelong

    [inst] = held_out_lifelong("maze:21x21", 32, 1, seed=3)
    runs = {k: run_planner("pibt", inst, 96, shield=ShieldConfig(shield_patience=k), seed=1).trajectory
            for k in (0, 4)}
    episode = Episode(inst, 96, True, shield=pibt_config(1, patience=4))
    while not episode.done:
        episode.step(np.zeros(inst.num_agents, np.int64))
    assert np.array_equal(episode.result().trajectory, runs[4])
    assert not np.array_equal(runs[0], runs[4])   # the rule changed who yields in the crowd
