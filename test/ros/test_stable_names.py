"""Names that never move: a follower subscribes to `agent_<k>/action` and `fleet/actions` by
name, before the fleet starts, and receives every step, whatever the fleet's size and mode.

Agent k's namespace is `agent_<k>` without padding in every fleet (agent_3 of 8 and of 64);
in shard mode the shard nodes publish the same AgentAction topics; `fleet/actions` carries
every agent's executed action once per step in every mode.
"""
from __future__ import annotations

import time

import numpy as np
import pytest

from mapf_gpt_ros.naming import agent_name, agent_topic, shard_name

pytestmark = pytest.mark.ros

MOVES = np.array([[0, 0], [-1, 0], [1, 0], [0, -1], [0, 1]])  # POGEMA order


def test_names_are_never_padded():
    assert agent_name(3) == agent_name(3, 8) == agent_name(3, 1000) == "agent_3"
    assert agent_topic(12, 1000, "action") == "agent_12/action" == agent_topic(12, kind="action")
    assert shard_name(1, 12) == "shard_1"
    with pytest.raises(ValueError, match="start at 0"):
        agent_name(-1)


class Follower:
    """A user's node: one AgentAction subscription per agent by its documented name, and
    fleet/actions; counts what arrives per (agent, step)."""

    def __init__(self, num_agents: int):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        from mapf_gpt_msgs.msg import ActionArray, AgentAction
        from mapf_gpt_ros import qos

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("test_follower", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.per_agent: dict[int, dict[int, int]] = {k: {} for k in range(num_agents)}
        self.fleet: dict[int, tuple] = {}
        for k in range(num_agents):
            self.node.create_subscription(AgentAction, agent_topic(k, kind="action"),
                                          lambda m, k=k: self._on_action(k, m), qos.ACTION_QOS)
        self.node.create_subscription(ActionArray, qos.FLEET_ACTIONS_TOPIC, self._on_fleet,
                                      qos.FLEET_ACTIONS_QOS)

    def _on_action(self, k, msg):
        assert msg.agent_id == k and msg.header.frame_id == "map"
        self.per_agent[k][int(msg.step)] = int(msg.action)

    def _on_fleet(self, msg):
        self.fleet[int(msg.step)] = (np.asarray(msg.agent_ids), np.asarray(msg.actions),
                                     np.asarray(msg.probabilities), msg.header.frame_id,
                                     msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9)

    def spin_while(self, proc) -> None:
        while proc.poll() is None:
            self.executor.spin_once(timeout_sec=0.05)

    def drain(self, until) -> None:
        """Spin until `until()` holds or 20 s pass (messages still in flight)."""
        deadline = time.monotonic() + 20.0
        while not until() and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)

    def close(self):
        import rclpy

        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


@pytest.mark.parametrize("agents,shards", [(8, 0), (12, 0), (64, 0), (8, 2), (12, 3), (64, 2)],
                         ids=lambda v: str(v))
def test_a_follower_receives_every_step_by_name(ros, helpers, tmp_path, agents, shards):
    from mapf_gpt_ros import qos

    weights = helpers["random_checkpoint"](tmp_path / "w.pt")
    follower = Follower(agents)
    # at most ACTION_QOS's depth (4) steps: a follower whose match with a policy process comes
    # late (discovery under load) still gets every step from the transient-local history
    steps_limit = qos.ACTION_QOS.depth
    try:
        fleet = helpers["Fleet"](
            ["--map", "random:16x16:0.1", "--agents", str(agents), "--seed", "3",
             "--max-steps", str(steps_limit),
             "--weights", str(weights), "--greedy", "--shards", str(shards),
             "--domain-id", str(ros["domain"]), "--action-timeout", "30"],
            ros["env"], tmp_path / "out.json")
        follower.spin_while(fleet.proc)
        rc, out = fleet.wait(30)
        assert rc == 0, out
        result = fleet.result()
        steps = len(result["actions"])
        assert steps >= 1 and result["metrics"]["missed_actions"] == 0, out
        mode = "per-agent" if shards == 0 else "sharded"
        assert f"mode {mode}" in out and "agent_<k>/action" in out
        follower.drain(lambda: len(follower.fleet) == steps and all(
            len(v) == steps for v in follower.per_agent.values()))

        intended = np.asarray(result["actions"])  # no shield: what each policy chose
        for k in range(agents):
            got = follower.per_agent[k]
            assert sorted(got) == list(range(steps)), f"{agent_name(k)}: steps {sorted(got)}"
            assert [got[s] for s in range(steps)] == intended[:, k].tolist()

        assert sorted(follower.fleet) == list(range(steps))
        trajectory = np.asarray(result["trajectory"])
        stamps = []
        for s in range(steps):
            ids, executed, probabilities, frame, stamp = follower.fleet[s]
            assert ids.tolist() == list(range(agents)) and frame == "map"
            # executed actions: exactly the moves the trajectory shows
            np.testing.assert_array_equal(trajectory[s] + MOVES[executed], trajectory[s + 1])
            p = probabilities.reshape(agents, 5)
            np.testing.assert_allclose(p.sum(axis=1), 1.0, atol=1e-3)
            stamps.append(stamp)
        assert stamps == sorted(stamps) and stamps[0] > 0
    finally:
        follower.close()


def test_agent_topics_off_is_said_in_one_line(ros, helpers, tmp_path):
    weights = helpers["random_checkpoint"](tmp_path / "w.pt")
    follower = Follower(4)
    try:
        fleet = helpers["Fleet"](
            ["--map", "random:12x12:0.1", "--agents", "4", "--seed", "1", "--max-steps", "3",
             "--weights", str(weights), "--greedy", "--shards", "1", "--agent-topics", "off",
             "--domain-id", str(ros["domain"])],
            ros["env"], tmp_path / "out.json")
        follower.spin_while(fleet.proc)
        rc, out = fleet.wait(30)
        assert rc == 0, out
        steps = len(fleet.result()["actions"])
        follower.drain(lambda: len(follower.fleet) == steps)
        lines = [line for line in out.splitlines() if "NO agent_<k>/action" in line]
        assert len(lines) == 1 and "--agent-topics off" in lines[0] and "fleet/actions" in lines[0]
        assert sorted(follower.fleet) == list(range(steps))
        assert all(not v for v in follower.per_agent.values())  # nobody publishes them
    finally:
        follower.close()
