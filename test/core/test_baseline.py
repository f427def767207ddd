"""The shortest-path-and-wait baseline against a slow rule-by-rule reference, and the
`mapf-gpt simulate` command."""
import json

import numpy as np
import pytest

from mapf_gpt_core.cli import run_main
from mapf_gpt_core import ACTION_MOVES
from mapf_gpt_core.baseline import ShortestPathPolicy
from mapf_gpt_core.commands import simulate
from mapf_gpt_core.commands.options import format_metrics
from mapf_gpt_core.distances import UNREACHABLE, bfs_distance
from mapf_gpt_core.instances import make_instance
from mapf_gpt_core.simulator import Simulator


def reference_actions(grid, positions, goals):
    """First of up, down, left, right that lowers the BFS distance; wait if that cell is taken."""
    h, w = grid.shape
    occupied = {tuple(p) for p in positions.tolist()}
    out = []
    for p, g in zip(positions.tolist(), goals.tolist()):
        dist = bfs_distance(grid, g)
        action = 0
        if p != g and dist[p[0], p[1]] != UNREACHABLE:
            for a in range(1, 5):
                r, c = p[0] + ACTION_MOVES[a][0], p[1] + ACTION_MOVES[a][1]
                if 0 <= r < h and 0 <= c < w and dist[r, c] == dist[p[0], p[1]] - 1:
                    action = a
                    break
            r, c = p[0] + ACTION_MOVES[action][0], p[1] + ACTION_MOVES[action][1]
            if (r, c) in occupied:
                action = 0
        out.append(action)
    return np.array(out)


@pytest.mark.parametrize("spec, seed", [("random:20x20:0.3", 0), ("maze:15x21", 1), ("warehouse", 2),
                                        ("random:12x30:0.1", 3)])
def test_matches_reference_along_an_episode(spec, seed):
    inst = make_instance(spec, 30, seed)
    policy = ShortestPathPolicy(inst.grid, inst.goals)
    sim = Simulator(inst.grid, inst.starts, inst.goals, max_episode_steps=40)
    while not sim.done:
        actions = policy.act_from_positions(sim.positions)
        np.testing.assert_array_equal(actions, reference_actions(inst.grid, sim.positions, inst.goals))
        sim.step(actions)


def test_replans_when_moved_off_its_path_and_waits_when_unreachable():
    grid = np.zeros((5, 5), bool)
    grid[1:4, 2] = True
    policy = ShortestPathPolicy(grid, [[2, 4]])
    for pos in ([[2, 0]], [[0, 0]], [[4, 1]], [[2, 0]], [[3, 1]]):
        pos = np.array(pos)
        np.testing.assert_array_equal(policy.act_from_positions(pos), reference_actions(grid, pos, np.array([[2, 4]])))
    walled = np.zeros((3, 3), bool)
    walled[:, 1] = True
    policy = ShortestPathPolicy(walled, [[0, 2]])
    assert policy.act_from_positions([[0, 0]]).tolist() == [0]
    assert policy.act_from_positions([[2, 0]]).tolist() == [0]


def test_single_agent_reaches_goal_in_shortest_time():
    inst = make_instance("maze:21x21", 1, 4)
    sim = Simulator(inst.grid, inst.starts, inst.goals, max_episode_steps=400)
    policy = ShortestPathPolicy(inst.grid, inst.goals)
    while not sim.done:
        sim.step(policy.act_from_positions(sim.positions))
    optimal = bfs_distance(inst.grid, inst.goals[0])[tuple(inst.starts[0])]
    assert sim.terminated and sim.step_count == optimal


def test_bad_inputs():
    grid = np.zeros((3, 3), bool)
    grid[1, 1] = True
    with pytest.raises(ValueError, match=r"agent 0: goal \(1, 1\) is an obstacle"):
        ShortestPathPolicy(grid, [[1, 1]])
    with pytest.raises(ValueError, match="off the 3x3 map"):
        ShortestPathPolicy(grid, [[0, 3]])
    with pytest.raises(ValueError, match=r"positions must have shape \(1, 2\)"):
        ShortestPathPolicy(grid, [[0, 0]]).act_from_positions([[0, 0], [2, 2]])


def test_simulate_command(tmp_path, capsys):
    import argparse
    parser = argparse.ArgumentParser()
    simulate.add_arguments(parser)
    out = tmp_path / "run.json"
    args = parser.parse_args(["--map", "random:16x16:0.2", "--agents", "12", "--seed", "3",
                              "--max-steps", "50", "--output", str(out)])
    assert run_main(simulate.main, args) == 0
    text = capsys.readouterr().out
    record = json.loads(out.read_text())
    m = record["metrics"]
    assert set(m) == {"ISR", "CSR", "SoC", "makespan", "ep_length"}
    assert format_metrics(m) in text
    traj = np.array(record["trajectory"])
    assert traj.shape == (m["ep_length"] + 1, 12, 2)
    # Replaying the same instance and policy gives the same numbers.
    inst = make_instance("random:16x16:0.2", 12, 3)
    sim = Simulator(inst.grid, inst.starts, inst.goals, 50)
    policy = ShortestPathPolicy(inst.grid, inst.goals)
    while not sim.done:
        sim.step(policy.act_from_positions(sim.positions))
    assert sim.metrics() == m
    np.testing.assert_array_equal(sim.history, traj)
    bad = parser.parse_args(["--map", "random:16x16:oops"])
    assert run_main(simulate.main, bad) == 2
    assert "bad density 'oops'" in capsys.readouterr().err
