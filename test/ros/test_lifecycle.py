"""Managed policy nodes (`--lifecycle`): the launcher configures (loads the weights) and
activates every agent_<k>; deactivate pauses one robot the standard way (its actions go
missing, it waits), activate resumes it, cleanup frees its model."""
from __future__ import annotations

import time

import numpy as np
import pytest

from mapf_gpt_core.errors import OptionError
from mapf_gpt_ros import Fleet, FleetConfig

pytestmark = pytest.mark.ros


def test_lifecycle_needs_per_agent_mode():
    with pytest.raises(OptionError, match="--lifecycle manages per-agent nodes"):
        Fleet(FleetConfig(map="empty:6x6", agents=4, shards=1, lifecycle=True))


def test_managed_nodes_pause_and_resume(ros, helpers, tmp_path):
    import rclpy
    from lifecycle_msgs.srv import GetState
    from rclpy.executors import SingleThreadedExecutor

    from mapf_gpt_msgs.msg import FleetState
    from mapf_gpt_ros import qos

    weights = helpers["random_checkpoint"](tmp_path / "w.pt")
    config = FleetConfig(map="empty:8x8", agents=3, seed=1, max_steps=40, weights=str(weights),
                         greedy=True, shards=0, lifecycle=True, step_period=0.1, action_timeout=0.5,
                         domain_id=ros["domain"])
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("lifecycle_watcher", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    steps = []
    node.create_subscription(FleetState, "/fleet/state", lambda m: steps.append(m.step), qos.STATE_QOS)
    get_state = node.create_client(GetState, "/agent_1/get_state")

    def state_of() -> str:
        deadline = time.monotonic() + 60
        while not get_state.service_is_ready() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)  # (a request sent before the match is lost)
        future = get_state.call_async(GetState.Request())
        while not future.done() and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert future.done(), "agent_1/get_state did not answer in 60 s"
        return future.result().current_state.label

    def wait_steps(k: int) -> int:
        start = max(steps, default=-1)
        deadline = time.monotonic() + 120
        while max(steps, default=-1) < start + k and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        return max(steps, default=-1)

    try:
        with Fleet(config) as fleet:  # start() configured and activated all three
            assert state_of() == "active"
            wait_steps(2)
            assert fleet.transition([1], "deactivate") == {1: (True, "")}
            assert state_of() == "inactive"
            paused_from = wait_steps(1) + 1
            paused_to = wait_steps(3)
            assert fleet.transition([1], "activate") == {1: (True, "")}
            resumed = wait_steps(1) + 1
            result = fleet.run()
            assert fleet.transition([2], "deactivate")[2][0] is False  # (the episode is over)
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)
    assert result.ok and result.metrics["missed_actions"] >= 2
    missed = np.asarray(result.record["missed_per_step"])
    # (the watcher's step numbers lag the fleet's on a loaded machine: the record decides)
    assert set(missed.tolist()) <= {0, 1}             # only the paused agent ever missed
    paused = np.flatnonzero(missed == 1)
    assert paused.size >= 2 and paused[0] >= 1        # all three decided before the pause
    assert (np.diff(paused) == 1).all()               # one pause, one block of steps
    assert paused[-1] < len(missed) - 1               # and it decided again once reactivated
    assert paused_from <= paused_to < resumed
