"""One policy node process against a hand-written simulator in the test process: it answers
with the checkpoint id, ignores malformed observations, and with watch_weights picks up a
replaced weights file from its next step; a bad weights file at start is a clear error."""
from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

pytestmark = pytest.mark.ros


def test_policy_node_answers_ignores_bad_input_and_watches_its_file(ros, helpers, tmp_path):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from mapf_gpt_core.policy import Policy
    from mapf_gpt_msgs.msg import AgentAction, AgentObservation
    from mapf_gpt_ros import qos

    weights = tmp_path / "live.pt"
    helpers["biased_checkpoint"](weights, action=3)
    left_id = Policy(str(weights)).checkpoint_id
    # greedy and the watch settings come from a YAML scoped to this node's name.
    params = tmp_path / "policy.yaml"
    params.write_text("agent_2:\n  ros__parameters:\n    greedy: true\n"
                      "    watch_weights: true\n    watch_period: 0.1\n")
    proc = subprocess.Popen([sys.executable, "-m", "mapf_gpt_ros.policy_node", "--weights", str(weights),
                             "--agent-id", "2", "--num-agents", "12",
                             "--ros-args", "--params-file", str(params)],
                            env=ros["env"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("simulator", context=context)  # observations count only from it
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    answers = []
    answers_sub = node.create_subscription(AgentAction, "/agent_2/action", answers.append, qos.ACTION_QOS)
    obs_pub = node.create_publisher(AgentObservation, "/agent_2/observation", qos.STEP_QOS)

    def spin_until(predicate, timeout, what):
        deadline = time.monotonic() + timeout
        while not predicate() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert predicate(), f"timed out waiting for {what}"

    try:
        # both directions matched: its reader of our observations, our reader of its actions
        spin_until(lambda: obs_pub.get_subscription_count() > 0
                   and answers_sub.get_publisher_count() > 0, 90, "the policy node")
        tokens = np.random.default_rng(0).integers(0, 67, 256).astype(np.uint8)
        obs_pub.publish(AgentObservation(agent_id=2, step=0, tokens=tokens))
        spin_until(lambda: len(answers) == 1, 30, "the first action")
        a = answers[0]
        assert (a.agent_id, a.step, a.action, a.checkpoint_id) == (2, 0, 3, left_id)
        assert a.header.frame_id == "map" and (a.header.stamp.sec, a.header.stamp.nanosec) != (0, 0)
        assert len(a.probabilities) == 5 and abs(sum(a.probabilities) - 1) < 1e-5
        assert int(np.argmax(a.probabilities)) == 3  # greedy: the action is the mode

        bad = tokens.copy()
        bad[5] = 99  # outside the vocabulary
        obs_pub.publish(AgentObservation(agent_id=2, step=1, tokens=bad))
        obs_pub.publish(AgentObservation(agent_id=5, step=1, tokens=tokens))  # not this agent
        # Replace the file (atomically, as save_checkpoint does): the node must use it next step.
        helpers["biased_checkpoint"](weights, action=1)
        up_id = Policy(str(weights)).checkpoint_id
        end = time.monotonic() + 1.5
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        assert len(answers) == 1  # the malformed observations got no answer
        obs_pub.publish(AgentObservation(agent_id=2, step=1, tokens=tokens))
        spin_until(lambda: len(answers) == 2, 30, "the second action")
        b = answers[1]
        assert (b.step, b.action, b.checkpoint_id) == (1, 1, up_id)
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)
        proc.terminate()
        out = proc.communicate(timeout=30)[0]
    assert proc.returncode == 0, out
    assert "outside the vocabulary" in out and "changed on disk" in out


def test_bad_weights_file_is_a_clear_error(ros, helpers, tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    out = subprocess.run([sys.executable, "-m", "mapf_gpt_ros.policy_node", "--weights", str(bad),
                          "--agent-id", "0", "--num-agents", "4"], env=ros["env"], capture_output=True,
                         text=True, timeout=90)
    assert out.returncode == 2
    assert "CheckpointError" in out.stderr and str(bad) in out.stderr
    good = helpers["random_checkpoint"](tmp_path / "good.pt")
    out = subprocess.run([sys.executable, "-m", "mapf_gpt_ros.policy_node", "--weights", str(good),
                          "--agent-id", "5", "--num-agents", "4"], env=ros["env"], capture_output=True,
                         text=True, timeout=90)
    assert out.returncode == 2 and "agent_id 5 is not in 0..num_agents-1" in out.stderr
