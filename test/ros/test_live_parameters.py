"""Parameters the ROS way, on the real node objects: start-up parameters are read-only and a
set is refused with the reason; step_period is live and checked; setting a policy node's
`weights` reloads exactly as the reload service does (same check, same message on a bad
file, the old weights stay); a remote `set_parameters` (what `ros2 param set` sends) gets the
same answers, and the node keeps running."""
from __future__ import annotations

import os
import time

import numpy as np
import pytest

pytestmark = pytest.mark.ros


@pytest.fixture
def context(ros):
    import rclpy

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.shutdown(context=ctx)


def set_param(node, name, value):
    from rclpy.parameter import Parameter

    (result,) = node.set_parameters([Parameter(name, value=value)])
    return result


def test_simulator_step_period_is_live_and_the_rest_read_only(context):
    from mapf_gpt_ros.simulator_node import SimulatorNode

    node = SimulatorNode({"map": "empty:5x5", "agents": 2, "step_period": 0.0}, context=context)
    try:
        assert set_param(node, "step_period", 0.25).successful
        assert node.options.step_period == 0.25 and node.get_parameter("step_period").value == 0.25
        refused = set_param(node, "step_period", -1.0)
        assert not refused.successful and ">= 0" in refused.reason
        assert node.options.step_period == 0.25
        refused = set_param(node, "step_period", "fast")  # wrong type
        assert not refused.successful
        for name, value in (("agents", 5), ("map", "empty:9x9"), ("action_timeout", 1.0)):
            refused = set_param(node, name, value)
            assert not refused.successful and "read-only" in refused.reason, (name, refused.reason)
        assert node.num_agents == 2 and node.get_parameter("agents").value == 2
        descriptor = node.describe_parameter("agents")
        assert descriptor.read_only and "start-up only" in descriptor.additional_constraints
    finally:
        node.destroy_node()


def test_setting_weights_reloads_like_the_service(context, helpers, tmp_path):
    from mapf_gpt_core.policy import Policy
    from mapf_gpt_msgs.msg import AgentObservation
    from mapf_gpt_ros.agent_policy_node import AgentPolicyNode

    left = helpers["biased_checkpoint"](tmp_path / "left.pt", action=3)
    up = helpers["biased_checkpoint"](tmp_path / "up.pt", action=1)
    down = helpers["biased_checkpoint"](tmp_path / "down.pt", action=2)
    broken = tmp_path / "broken.pt"
    broken.write_bytes(up.read_bytes()[:1000])
    ids = {p: Policy(str(p)).checkpoint_id for p in (left, up, down)}
    node = AgentPolicyNode(0, {"weights": str(left), "num_agents": 1, "greedy": True}, context=context)
    sent = []
    node.act_pub.publish = sent.append  # in-process: look at what the node would publish
    node.sender.refusal = lambda: None  # in-process: no simulator publishes (test_hostile_ros checks the gate)
    tokens = np.zeros(256, np.uint8)
    try:
        refused = set_param(node, "weights", str(broken))
        service_answer = node.reloader.reload(str(broken), 0)
        assert not refused.successful and not service_answer[0]
        assert refused.reason == service_answer[1] and "cannot load" in refused.reason
        assert node.get_parameter("weights").value == str(left)  # a refused set changes nothing
        node._on_observation(AgentObservation(agent_id=0, step=0, tokens=tokens))
        assert (sent[-1].action, sent[-1].checkpoint_id) == (3, ids[left])

        assert set_param(node, "weights", str(up)).successful
        assert node.policy.checkpoint_id == ids[left]  # staged: swapped at the next step
        node._on_observation(AgentObservation(agent_id=0, step=1, tokens=tokens))
        assert (sent[-1].action, sent[-1].checkpoint_id) == (1, ids[up])

        # A reload through the service names the new file in the parameter too.
        ok, _, checkpoint_id, effective = node.reloader.reload(str(down), 0)
        assert ok and checkpoint_id == ids[down] and effective == 2
        assert node.get_parameter("weights").value == os.path.abspath(down)
        node._on_observation(AgentObservation(agent_id=0, step=2, tokens=tokens))
        assert (sent[-1].action, sent[-1].checkpoint_id) == (2, ids[down])
        # Only files inside the weights folder (here: the start-up weights' folder) load.
        elsewhere = tmp_path.parent / f"{tmp_path.name}_other"  # beside it, not inside
        elsewhere.mkdir()
        outside = helpers["biased_checkpoint"](elsewhere / "right.pt", action=4)
        (tmp_path / "link.pt").symlink_to(outside)
        for path in (outside, tmp_path / "link.pt", tmp_path / ".." / elsewhere.name / "right.pt"):
            refused = set_param(node, "weights", str(path))
            assert not refused.successful and "outside the weights folder" in refused.reason, path
            assert not node.reloader.reload(str(path), 0)[0]
        refused = set_param(node, "greedy", False)
        assert not refused.successful and "read-only" in refused.reason
    finally:
        node.destroy_node()


def test_remote_parameter_set_gets_the_reason_and_the_node_keeps_running(context):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    from mapf_gpt_ros.simulator_node import SimulatorNode

    node = SimulatorNode({"map": "empty:5x5", "agents": 2}, context=context)
    import rclpy

    client_node = rclpy.create_node("param_setter", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    executor.add_node(client_node)
    try:
        client = AsyncParameterClient(client_node, "simulator")
        deadline = time.monotonic() + 30
        while not client.services_are_ready() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        assert client.services_are_ready()

        def remote_set(name, value):
            future = client.set_parameters([Parameter(name, value=value)])
            executor.spin_until_future_complete(future, timeout_sec=30)
            return future.result().results[0]

        refused = remote_set("max_steps", 9)
        assert not refused.successful and "read-only" in refused.reason
        refused = remote_set("step_period", -2.0)
        assert not refused.successful and ">= 0" in refused.reason
        assert remote_set("step_period", 0.5).successful and node.options.step_period == 0.5
    finally:
        client_node.destroy_node()
        node.destroy_node()
