"""Namespaces: two fleets side by side on one ROS domain never see each other's messages,
every name of a fleet lives under its --namespace, and a second fleet on a namespace that is
taken is refused while the first runs on undisturbed."""
from __future__ import annotations

import os
import signal
import time

import numpy as np
import pytest

pytestmark = pytest.mark.ros


class TwoFleetWatcher:
    """Follows NS/fleet/state of several namespaces from the test process."""

    def __init__(self, namespaces):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        from mapf_gpt_msgs.msg import FleetState
        from mapf_gpt_ros import qos

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("test_namespace_watcher", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.seen = {ns: [] for ns in namespaces}  # (monotonic time, step)
        for ns in namespaces:
            self.node.create_subscription(
                FleetState, f"{ns}/{qos.FLEET_STATE_TOPIC}",
                lambda msg, ns=ns: self.seen[ns].append((time.monotonic(), msg.step)), qos.STATE_QOS)

    def spin_until(self, predicate, timeout):
        deadline = time.monotonic() + timeout
        while not predicate() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)
        return predicate()

    def close(self):
        import rclpy

        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


def test_two_fleets_side_by_side_without_crosstalk(ros, helpers, tmp_path):
    right = helpers["biased_checkpoint"](tmp_path / "right.pt", action=4)
    down = helpers["biased_checkpoint"](tmp_path / "down.pt", action=2)
    common = ["--map", "empty:8x8", "--agents", "4", "--max-steps", "40", "--step-period", "0.1",
              "--greedy", "--domain-id", str(ros["domain"])]
    watcher = TwoFleetWatcher(["/fleet_a", "/fleet_b"])
    try:
        a = helpers["Fleet"]([*common, "--weights", str(right), "--shards", "0", "--namespace", "fleet_a"],
                             ros["env"], tmp_path / "a.json")
        b = helpers["Fleet"]([*common, "--weights", str(down), "--shards", "1", "--namespace", "/fleet_b"],
                             ros["env"], tmp_path / "b.json")
        assert watcher.spin_until(lambda: all(len(v) > 5 for v in watcher.seen.values()), 150), watcher.seen
        topics = {name for name, _ in watcher.node.get_topic_names_and_types()}
        fleet_topics = topics - {"/rosout", "/parameter_events"}
        assert {"/fleet_a/fleet/state", "/fleet_a/agent_3/action", "/fleet_a/map",
                "/fleet_b/fleet/state", "/fleet_b/shard_0/observation"} <= fleet_topics
        assert all(t.startswith(("/fleet_a/", "/fleet_b/")) for t in fleet_topics), fleet_topics
        nodes = {(ns, name) for name, ns in watcher.node.get_node_names_and_namespaces()}
        assert {("/fleet_a", "simulator"), ("/fleet_a", "agent_0"), ("/fleet_b", "shard_0")} <= nodes
        (rc_a, out_a), (rc_b, out_b) = a.wait(), b.wait()
        watcher.spin_until(lambda: False, 0.2)
    finally:
        watcher.close()
    assert rc_a == 0, out_a
    assert rc_b == 0, out_b
    # They ran at the same time: each saw states of the other's episode in between its own.
    (a0, _), (a1, _) = watcher.seen["/fleet_a"][0], watcher.seen["/fleet_a"][-1]
    assert any(a0 < t < a1 for t, _ in watcher.seen["/fleet_b"])
    for result, action in ((a.result(), 4), (b.result(), 2)):
        m = result["metrics"]
        assert (m["missed_actions"], m["rejected_messages"], m["late_messages"]) == (0, 0, 0), m
        assert set(np.asarray(result["actions"]).ravel()) == {action}


def test_a_second_fleet_on_a_taken_namespace_is_refused(ros, helpers, tmp_path):
    right = helpers["biased_checkpoint"](tmp_path / "right.pt", action=4)
    down = helpers["biased_checkpoint"](tmp_path / "down.pt", action=2)
    common = ["--map", "empty:8x8", "--shards", "0", "--greedy", "--domain-id", str(ros["domain"]),
              "--namespace", "shared"]
    watcher = TwoFleetWatcher(["/shared"])
    try:
        # The first fleet runs (much) longer than the second needs to start; it is stopped
        # with Ctrl-C once the second has been refused.
        first = helpers["Fleet"]([*common, "--agents", "4", "--max-steps", "2000", "--step-period", "0.1",
                                  "--weights", str(right)], ros["env"], tmp_path / "first.json")
        assert watcher.spin_until(lambda: len(watcher.seen["/shared"]) > 3, 150)
        rc, out, _ = helpers["run_fleet"]([*common, "--agents", "2", "--max-steps", "10",
                                           "--weights", str(down)], ros["env"], tmp_path / "second.json")
        running = first.proc.poll() is None
        os.killpg(first.proc.pid, signal.SIGINT)
        rc_first, out_first = first.wait()
    finally:
        watcher.close()
    assert running, out_first  # the second fleet met a running first one
    assert rc != 0 and "another fleet already" in out, out
    assert rc_first == 130, out_first
    result = first.result()
    assert result["status"] == "aborted" and result["metrics"]["ep_length"] > 10
    # Never mixed: every action the first fleet applied came from its own nodes ("right").
    # (A node of the second fleet that slips past its start-up look is rejected as an
    # unregistered publisher: its agent waits, counted, until that node is stopped.)
    actions = np.asarray(result["actions"])
    answered = np.asarray(result["action_checkpoints"]) >= 0
    assert (actions[answered] == 4).all() and (actions[~answered] == 0).all()
    assert len(result["checkpoint_ids"]) == 1
