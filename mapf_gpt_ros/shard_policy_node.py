"""The shard policy node: one ObservationArray of a contiguous shard of agents in, one
ActionArray out, decided in one batched model call per step.

Named after its shard (shard_1) inside the fleet namespace, with private topics
~/observation -> ~/action, the reload entry points of weights_reloader.py and every parameter
of policy_params.py declared on the node itself. With `agent_topics` (the default) it also
publishes each of its agents' decisions on agent_<k>/action (AgentAction, relative to the
fleet namespace: the name a per-agent node would serve), so a follower of agent k subscribes
to the same name in every mode; made before step 0 when `num_agents` is known, else at the
first observation.
"""
from __future__ import annotations

import time

import numpy as np
from rclpy.node import Node

from mapf_gpt_core.policy import PolicyOutputError

from mapf_gpt_msgs.msg import ActionArray, AgentAction, ObservationArray

from mapf_gpt_ros import conversions as conv
from mapf_gpt_ros import qos
from mapf_gpt_ros.clock_watch import ClockWatch
from mapf_gpt_ros.name_guard import refuse_taken_name
from mapf_gpt_ros.naming import agent_topic, shard_bounds, shard_name
from mapf_gpt_ros.policy_params import COMMAND, read_config
from mapf_gpt_ros.publisher_registry import MatchCounter, SenderGate
from mapf_gpt_ros.weights_reloader import WeightsReloader

NAME_TOPIC = "~/action"  # the name check also looks for another publisher of this topic


MAX_SHARD_AGENTS = 1 << 20  # a shard of a fleet whose size the node was not told


def shard_size_refusal(msg, expected_ids) -> str | None:
    """Why an ObservationArray is larger than the shard (its agent ids, or tokens for more
    agents than that), checked on the message's lengths before anything is converted."""
    most = MAX_SHARD_AGENTS if expected_ids is None else int(expected_ids.size)
    n, tokens = len(msg.agent_ids), len(msg.tokens)
    if n > most or tokens > most * conv.NUM_TOKENS:
        return (f"step {msg.step}: {n:,} agent ids and {tokens:,} tokens, more than the shard's "
                f"{most:,} agents")
    return None


class ShardPolicyNode(Node):
    """`ShardPolicyNode(shard, flags)`: as AgentPolicyNode, for shard `shard`."""

    def __init__(self, shard: int, flags: dict, open_topics: bool = True, **node_kwargs):
        own = {**flags, "shard_id": int(shard)}
        self.created = time.monotonic()
        super().__init__(shard_name(shard), parameter_overrides=COMMAND.overrides_for(own),
                         **node_kwargs)
        self.config = read_config(COMMAND.declare(self))
        self.config.serving.check()
        self.shard = int(shard)
        serving = self.config.serving
        self.expected_ids = None  # checked only when the node knows the fleet size
        if serving.num_agents > 0:
            bounds = shard_bounds(serving.num_agents, serving.num_shards)
            self.expected_ids = np.arange(bounds[shard], bounds[shard + 1])
        self.reloader = WeightsReloader(self, self.config.policy, self.shard, self.config.reload)
        self.obs_sub = None
        if open_topics:
            refuse_taken_name(self, self.created, NAME_TOPIC)  # before any topic exists
            self.open()

    def open(self) -> None:
        """Create the topics and the reload entry points (after the name check)."""
        serving = self.config.serving
        self.matches = MatchCounter()
        self.act_pub = self.create_publisher(ActionArray, "~/action", qos.ACTION_QOS)
        self.agent_pubs: dict[int, object] = {}  # agent id -> its agent_<k>/action publisher
        if serving.agent_topics and self.expected_ids is not None:
            self._agent_publishers(self.expected_ids)
        self.obs_sub = self.create_subscription(ObservationArray, "~/observation",
                                                self._on_observation, qos.STEP_QOS,
                                                event_callbacks=self.matches.callbacks(0))
        self.sender = SenderGate(self, self.obs_sub, matches=self.matches)  # observations count only from the simulator
        self.reloader.attach()
        self.clock_watch = ClockWatch(self)  # a /clock jumping back: one log line
        self.get_logger().info(f"serving shard {self.shard} with {self.reloader.weights_path} "
                               f"(checkpoint {self.policy.checkpoint_id})")

    @property
    def policy(self):
        return self.reloader.policy

    def _on_observation(self, msg) -> None:
        why = self.sender.refusal() or shard_size_refusal(msg, self.expected_ids)
        if why is not None:  # before the message is converted or its step used
            self.get_logger().warning(f"ignored observation: {why}", throttle_duration_sec=5.0)
            return
        try:
            ids, tokens = conv.read_observation_array(msg)
        except conv.MessageError as exc:
            self.get_logger().warning(f"ignored observation: {exc}")
            return
        if self.expected_ids is not None and not np.array_equal(ids, self.expected_ids):
            self.get_logger().warning(f"step {msg.step}: shard {self.shard} got agent ids "
                                      f"{ids[:4].tolist()}..., not its own; ignored")
            return
        self.reloader.apply(msg.step)
        t0 = time.perf_counter()
        try:
            actions, probabilities = self.policy.decide(tokens)  # (a shield ranks by probabilities)
        except PolicyOutputError as exc:  # the shard's agents wait; the simulator counts them
            self.get_logger().error(f"step {msg.step}: no actions: {exc}", throttle_duration_sec=5.0)
            return
        decision_ms = (time.perf_counter() - t0) * 1e3
        self.reloader.served(msg.step)
        stamp = self.get_clock().now().to_msg()
        self.act_pub.publish(conv.make_action_array(
            self.shard, msg.step, ids, actions, self.policy.checkpoint_id, decision_ms,
            probabilities, stamp=stamp))
        if self.config.serving.agent_topics:
            self._publish_agent_actions(int(msg.step), ids, actions, decision_ms, probabilities, stamp)

    def _agent_publishers(self, ids) -> list:
        """agent_<k>/action publishers of `ids`, made on first use."""
        for a in map(int, ids):
            if a not in self.agent_pubs:
                self.agent_pubs[a] = self.create_publisher(AgentAction, agent_topic(a, kind="action"),
                                                           qos.ACTION_QOS)
        return [self.agent_pubs[int(a)] for a in ids]

    def _publish_agent_actions(self, step, ids, actions, decision_ms, probabilities, stamp) -> None:
        """What a per-agent node of each agent would publish (one message per topic)."""
        checkpoint = self.policy.checkpoint_id
        for pub, a, action, p in zip(self._agent_publishers(ids), ids, actions, probabilities):
            pub.publish(conv.make_action(int(a), step, int(action), checkpoint, decision_ms, p,
                                         stamp=stamp))
