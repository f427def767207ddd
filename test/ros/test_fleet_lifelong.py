"""Lifelong fleets through `mapf-gpt fleet --lifelong`: parity with the in-process lifelong
rollout (positions, actions, goals at every step, throughput), goals sent over ROS (taken in
order, bad ones counted and skipped, the fleet running on), FleetState's goal counters, and a
run without a step limit ended by Ctrl-C."""
from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest

from mapf_gpt_core.instances import Instance, make_instance, write_scen
from mapf_gpt_core.lifelong import GoalGenerator, lifelong_instance
from mapf_gpt_core.maps import empty_grid, write_movingai_map
from mapf_gpt_core.policy import Policy
from mapf_gpt_core.rollout import rollout
from mapf_gpt_core.step_stream import read_steps

pytestmark = pytest.mark.ros


@pytest.mark.parametrize("mode", ["per-agent", "shards"])
def test_lifelong_fleet_matches_the_in_process_rollout(ros, helpers, tmp_path, mode):
    weights = helpers["random_checkpoint"](tmp_path / "random.pt", seed=1)
    n, steps, spec, seed = 10, 40, "empty:6x6", 2
    extra = ["--shards", "0", "--agents-per-process", "5"] if mode == "per-agent" else ["--shards", "2"]
    stream = tmp_path / "steps.jsonl"
    rc, out, result = helpers["run_fleet"](
        ["--map", spec, "--agents", str(n), "--seed", str(seed), "--max-steps", str(steps),
         "--weights", str(weights), "--greedy", "--lifelong", "--stream", str(stream),
         "--domain-id", str(ros["domain"]), *extra], ros["env"], tmp_path / "out.json")
    assert rc == 0, out
    inst = lifelong_instance(make_instance(spec, n, seed=seed), GoalGenerator(seed))
    reference = rollout(inst, Policy(str(weights), greedy=True), max_steps=steps)
    got = read_steps(stream)
    assert result["metrics"]["missed_actions"] == 0
    np.testing.assert_array_equal(got["actions"], reference.actions)
    np.testing.assert_array_equal(got["positions"], reference.trajectory)
    goals = np.repeat(inst.goals[None], steps + 1, axis=0)
    for t, agent, r, c in reference.goal_changes:
        goals[t:, agent] = (r, c)
    np.testing.assert_array_equal(got["goal_history"], goals)
    m = result["metrics"]
    assert m["goals_reached"] == reference.metrics["goals_reached"] > 0
    assert m["avg_throughput"] == reference.metrics["avg_throughput"]
    assert "| throughput" in out and result["status"] == "truncated"
    assert "trajectory" not in result    # a lifelong fleet keeps none: the stream has it


def test_goals_sent_over_ros_are_taken_in_order_and_bad_ones_counted(ros, helpers, watcher,
                                                                     tmp_path):
    from mapf_gpt_msgs.msg import AgentGoals, FleetState
    from mapf_gpt_ros import qos

    # Agents in separate rows of an empty map, first goals 3 cells right, weights that always
    # say "right": agent 0 reaches (0, 3) at step 3, then the two goals sent to it.
    grid = empty_grid(8, 8)
    starts = np.array([[r, 0] for r in range(8)])
    write_movingai_map(tmp_path / "easy.map", grid)
    write_scen(tmp_path / "easy.scen", Instance(grid, starts, starts + [0, 3]), "easy.map")
    weights = helpers["biased_checkpoint"](tmp_path / "right.pt", action=4)
    stream = tmp_path / "steps.jsonl"
    states = []
    watcher.node.create_subscription(FleetState, qos.FLEET_STATE_TOPIC, states.append, qos.STATE_QOS)
    agent0 = watcher.node.create_publisher(AgentGoals, "agent_0/goals", qos.ACTION_QOS)
    agent1 = watcher.node.create_publisher(AgentGoals, "agent_1/goals", qos.ACTION_QOS)
    anyone = watcher.node.create_publisher(AgentGoals, "fleet/goals", qos.ACTION_QOS)
    fleet = helpers["Fleet"](
        ["--map", str(tmp_path / "easy.map"), "--scen", str(tmp_path / "easy.scen"), "--agents", "8",
         "--weights", str(weights), "--greedy", "--shards", "1", "--max-steps", "12",
         "--step-period", "0.25", "--lifelong", "--stream", str(stream),
         "--domain-id", str(ros["domain"])], ros["env"], tmp_path / "out.json")

    def connected():
        watcher.executor.spin_once(timeout_sec=0.05)
        return all(p.get_subscription_count() > 0 for p in (agent0, agent1, anyone))
    helpers["wait_for"](connected, 120, "the simulator's goal topics")
    agent0.publish(AgentGoals(agent_id=0, cells=[0, 5, 0, 7]))
    agent1.publish(AgentGoals(agent_id=0, cells=[1, 5]))      # not the topic's agent
    anyone.publish(AgentGoals(agent_id=99, cells=[1, 5]))     # no such agent
    anyone.publish(AgentGoals(agent_id=2, cells=[2, 50]))     # off the map
    anyone.publish(AgentGoals(agent_id=3, cells=[3]))         # not a (row, col) pair
    watcher.wait_step(12, timeout=150)
    rc, out = fleet.wait()
    assert rc == 0, out
    result = fleet.result()
    goals = read_steps(stream)["goal_history"]
    assert goals[3][0].tolist() == [0, 5] and goals[5][0].tolist() == [0, 7]
    assert result["metrics"]["rejected_messages"] == 4
    assert result["lifelong"]["goals_reached"][0] >= 3
    last = max(states, key=lambda m: m.step)
    assert last.total_goals_reached == result["metrics"]["goals_reached"]
    assert list(last.goals_reached) == result["lifelong"]["goals_reached"]
    assert list(last.goals[:2]) == result["lifelong"]["final_goals"][0]


def test_a_fleet_without_a_step_limit_runs_until_stopped(ros, helpers, watcher, tmp_path):
    weights = helpers["random_checkpoint"](tmp_path / "random.pt", seed=1)
    fleet = helpers["Fleet"](
        ["--map", "empty:6x6", "--agents", "6", "--max-steps", "0", "--lifelong",
         "--weights", str(weights), "--greedy", "--shards", "1",
         "--domain-id", str(ros["domain"])], ros["env"], tmp_path / "out.json")
    watcher.wait_step(30, timeout=150)
    os.killpg(fleet.proc.pid, signal.SIGINT)
    rc, out = fleet.wait()
    result = fleet.result()
    m = result["metrics"]
    assert result["status"] == "truncated", out
    assert m["ep_length"] >= 30
    assert m["avg_throughput"] == m["goals_reached"] / m["ep_length"]


@pytest.mark.parametrize("argv, problem", [
    (["--goals", "GOALS"], "agent 1 has no goal sequence"),
    (["--max-steps", "0"], "--max-steps must be >= 1"),   # 0 only with --lifelong
    (["--stream", "x.jsonl"], "--stream needs --lifelong"),
])
def test_bad_lifelong_fleet_options_are_one_line_and_exit_2(tmp_path, capsys, argv, problem):
    import json

    from mapf_gpt_core import cli

    goals = tmp_path / "goals.json"
    goals.write_text(json.dumps({"goals": {"0": [[0, 0]]}}))
    argv = [str(goals) if a == "GOALS" else a for a in argv]
    lifelong = ["--lifelong"] if "--goals" in argv else []
    assert cli.main(["fleet", "--map", "empty:6x6", "--agents", "2", *lifelong, *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and problem in err
