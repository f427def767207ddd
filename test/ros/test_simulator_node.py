"""The simulator node on its own, against a hand-written peer in the test process: late,
duplicate, mismatched and out-of-range actions are counted and never applied, a silent agent
waits, and nothing blocks when no policy node ever shows up."""
from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np
import pytest

pytestmark = pytest.mark.ros


def start_simulator(env, tmp_path, *args):
    out = tmp_path / "sim.json"
    proc = subprocess.Popen([sys.executable, "-m", "mapf_gpt_ros.simulator_node",
                             "--output", str(out), *args], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    return proc, out


def test_bad_actions_are_counted_and_dropped(ros, tmp_path):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from mapf_gpt_msgs.msg import AgentAction, AgentObservation
    from mapf_gpt_ros import qos

    proc, out = start_simulator(ros["env"], tmp_path, "--map", "empty:6x6", "--agents", "2",
                                "--seed", "0", "--max-steps", "4", "--action-timeout", "0.6",
                                "--startup-timeout", "60")
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("fake_policy", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    pubs = [node.create_publisher(AgentAction, f"/agent_{i}/action", qos.ACTION_QOS) for i in range(2)]
    seen = []

    def on_obs(msg):
        s = msg.step
        seen.append((msg.agent_id, s, len(msg.tokens)))
        assert msg.header.frame_id == "map" and msg.header.stamp.sec > 0
        if msg.agent_id == 0:
            pubs[0].publish(AgentAction(agent_id=0, step=s, action=4, checkpoint_id="ok"))
            pubs[0].publish(AgentAction(agent_id=0, step=s, action=2, checkpoint_id="dup"))  # duplicate
        else:
            pubs[1].publish(AgentAction(agent_id=0, step=s, action=1, checkpoint_id="x"))   # wrong id
            pubs[1].publish(AgentAction(agent_id=1, step=s, action=7, checkpoint_id="x"))   # not 0..4
            if s > 0:
                pubs[1].publish(AgentAction(agent_id=1, step=s - 1, action=1, checkpoint_id="x"))  # late

    for i in range(2):
        node.create_subscription(AgentObservation, f"/agent_{i}/observation", on_obs, qos.STEP_QOS)
    try:
        deadline = time.monotonic() + 90
        while proc.poll() is None and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        stdout = proc.communicate(timeout=30)[0]
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stdout
    result = json.loads(out.read_text())
    m = result["metrics"]
    assert (m["ep_length"], m["missed_actions"], m["rejected_messages"], m["late_messages"]) == (4, 4, 12, 3)
    assert "rejected action message: agent id 0 on the topic of agent 1" in stdout
    assert "action 7 is not in 0..4" in stdout
    actions = np.asarray(result["actions"])
    np.testing.assert_array_equal(actions[:, 0], 4)  # the first answer, not the duplicate
    np.testing.assert_array_equal(actions[:, 1], 0)  # nothing valid: waits
    assert result["checkpoint_ids"] == ["ok"]
    assert sorted(seen) == sorted((a, s, 256) for a in range(2) for s in range(4))


def test_no_policy_nodes_never_blocks(ros, tmp_path):
    # Parameters three ways: flags, a node-scoped --params-file and --ros-args -p (flags win).
    params = tmp_path / "sim.yaml"
    params.write_text("simulator:\n  ros__parameters:\n    agents: 3\n"
                      "    max_steps: 3\n    action_timeout: 0.2\n"
                      "other_node:\n  ros__parameters:\n    agents: 7\n")
    proc, out = start_simulator(ros["env"], tmp_path, "--map", "empty:5x5", "--shards", "1",
                                "--startup-timeout", "1", "--ros-args", "--params-file", str(params),
                                "-p", "startup_timeout:=60.0", "-p", "shards:=0")
    started = time.monotonic()
    stdout = proc.communicate(timeout=90)[0]
    assert proc.returncode == 0, stdout
    assert "start-up timeout" in stdout
    assert time.monotonic() - started < 50  # the flag's 1 s, not the -p 60 s
    result = json.loads(out.read_text())
    assert (result["mode"], result["num_agents"]) == ("1 shards", 3)
    m = result["metrics"]
    assert (m["ep_length"], m["missed_actions"]) == (3, 9)


def test_bad_parameters_are_refused(ros, tmp_path):
    proc, _ = start_simulator(ros["env"], tmp_path, "--map", "empty:5x5", "--agents", "3", "--shards", "-3")
    stdout = proc.communicate(timeout=60)[0]
    assert proc.returncode == 2 and "shards must be >= 0" in stdout
    proc, _ = start_simulator(ros["env"], tmp_path, "--map", "empty:5x5", "--ros-args", "-p", "agents:=many")
    stdout = proc.communicate(timeout=60)[0]
    assert proc.returncode == 2 and "parameter agents" in stdout, stdout
    help_text = subprocess.run([sys.executable, "-m", "mapf_gpt_ros.simulator_node", "--help"],
                               capture_output=True, text=True, timeout=30).stdout
    for option in ("--map", "--scen", "--agents", "--shards", "--action-timeout", "--output"):
        assert option in help_text


def test_bad_probabilities_under_a_shield_are_counted_never_a_crash(ros, tmp_path):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from mapf_gpt_msgs.msg import AgentAction, AgentObservation
    from mapf_gpt_ros import qos

    proc, out = start_simulator(ros["env"], tmp_path, "--map", "empty:6x6", "--agents", "2",
                                "--max-steps", "3", "--action-timeout", "0.6", "--startup-timeout", "60",
                                "--shield", "cs-pibt")
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("fake_policy", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    pubs = [node.create_publisher(AgentAction, f"/agent_{i}/action", qos.ACTION_QOS) for i in range(2)]

    def on_obs(msg):
        bad = [float("nan"), 0.25, 0.25, 0.25, 0.25] if msg.agent_id == 0 else [0.2, 0.2, 0.2, 0.2, 0.3]
        pubs[msg.agent_id].publish(AgentAction(agent_id=msg.agent_id, step=msg.step, action=0,
                                               checkpoint_id="x", probabilities=bad))

    for i in range(2):
        node.create_subscription(AgentObservation, f"/agent_{i}/observation", on_obs, qos.STEP_QOS)
    try:
        deadline = time.monotonic() + 90
        while proc.poll() is None and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        stdout = proc.communicate(timeout=30)[0]
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stdout
    result = json.loads(out.read_text())
    m = result["metrics"]
    assert (m["ep_length"], m["rejected_messages"], m["missed_actions"]) == (3, 6, 6), m
    assert "not all finite" in stdout and "sum to" in stdout
    assert result["shield"].startswith("cs-pibt")


def test_actions_from_an_unregistered_publisher_are_never_obeyed(ros, tmp_path):
    # The real policy of agent 0 answers "right" from the start; from step 2 an intruder (its
    # own node, not there at start-up) answers "up" on the same topic, first.
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from mapf_gpt_msgs.msg import AgentAction, AgentObservation
    from mapf_gpt_ros import qos

    proc, out = start_simulator(ros["env"], tmp_path, "--map", "empty:8x8", "--agents", "1",
                                "--max-steps", "8", "--action-timeout", "0.5", "--startup-timeout", "60",
                                "--step-period", "0.3")
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("policy_agent_0", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    genuine = node.create_publisher(AgentAction, "/agent_0/action", qos.ACTION_QOS)
    state = {"intruder": None}

    def on_obs(msg):
        if msg.step >= 2 and state["intruder"] is None:
            intruder = rclpy.create_node("intruder", context=context)
            state["intruder"] = intruder.create_publisher(AgentAction, "/agent_0/action", qos.ACTION_QOS)
            matched_by = time.monotonic() + 5.0  # until it matches the simulator's reader
            while state["intruder"].get_subscription_count() == 0 and time.monotonic() < matched_by:
                time.sleep(0.01)
        if state["intruder"] is not None:
            state["intruder"].publish(AgentAction(agent_id=0, step=msg.step, action=1, checkpoint_id="evil"))
        genuine.publish(AgentAction(agent_id=0, step=msg.step, action=4, checkpoint_id="ok"))

    node.create_subscription(AgentObservation, "/agent_0/observation", on_obs, qos.STEP_QOS)
    try:
        deadline = time.monotonic() + 90
        while proc.poll() is None and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        stdout = proc.communicate(timeout=30)[0]
    finally:
        rclpy.shutdown(context=context)
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stdout
    result = json.loads(out.read_text())
    actions = np.asarray(result["actions"])[:, 0]
    assert 1 not in actions.tolist() and "evil" not in result["checkpoint_ids"]
    assert actions[:2].tolist() == [4, 4]  # before the intruder: the registered policy
    assert result["metrics"]["rejected_messages"] >= 6  # both answers of each later step
    assert "unregistered publisher on /agent_0/action (/intruder)" in stdout
