"""The per-agent policy node: one agent's observation in, that agent's action out.

The node is named after its agent (agent_3, never zero-padded) inside the
fleet namespace, and its topics are private: ~/observation -> ~/action (NS/agent_3/...),
with the reload entry points of weights_reloader.py (~/reload_weights) and every parameter
of policy_params.py declared on the node itself.
Several of these nodes may share one process (policy_node.py, `agent_ids`); an AgentBatcher
then decides their step in one model call.
"""
from __future__ import annotations

import time

from rclpy.node import Node

from mapf_gpt_core.policy import PolicyOutputError

from mapf_gpt_msgs.msg import AgentAction, AgentObservation

from mapf_gpt_ros import conversions as conv
from mapf_gpt_ros import qos
from mapf_gpt_ros.clock_watch import ClockWatch
from mapf_gpt_ros.name_guard import refuse_taken_name
from mapf_gpt_ros.naming import agent_name
from mapf_gpt_ros.policy_params import COMMAND, read_config
from mapf_gpt_ros.publisher_registry import MatchCounter, SenderGate
from mapf_gpt_ros.weights_reloader import WeightsReloader

NAME_TOPIC = "~/action"  # the name check also looks for another publisher of this topic


class AgentPolicyNode(Node):
    """`AgentPolicyNode(agent, flags)`: `flags` are the process's flag values (they beat
    --ros-args, and must hold num_agents: it fixes the node's name). OptionError /
    CheckpointError when it cannot serve, NameTakenError when another fleet
    already serves this agent in this namespace."""

    def __init__(self, agent: int, flags: dict, open_topics: bool = True, share_with=None,
                 **node_kwargs):
        own = {**flags, "agent_id": int(agent), "agent_ids": [int(agent)]}
        self.created = time.monotonic()
        super().__init__(agent_name(agent), parameter_overrides=COMMAND.overrides_for(own),
                         **node_kwargs)
        self.config = read_config(COMMAND.declare(self))
        self.config.serving.check()
        self.agent = int(agent)
        self.batcher = None  # an AgentBatcher when several per-agent nodes share the process
        # `share_with`: a node of this process with the same policy options, whose model this
        # one shares (its own sampler seed; a reload swaps only its own): 0.4 s less per node.
        if share_with is not None and share_with.config.policy != self.config.policy:
            share_with = None
        self.reloader = WeightsReloader(self, self.config.policy, self.agent, self.config.reload,
                                        share_with=None if share_with is None else share_with.reloader)
        self.obs_sub = None
        if open_topics:
            refuse_taken_name(self, self.created, NAME_TOPIC)  # before any topic exists
            self.open()

    def open(self) -> None:
        """Create the topics and the reload entry points (after the name check)."""
        self.matches = MatchCounter()
        self.act_pub = self.create_publisher(AgentAction, "~/action", qos.ACTION_QOS)
        self.obs_sub = self.create_subscription(AgentObservation, "~/observation",
                                                self._on_observation, qos.STEP_QOS,
                                                event_callbacks=self.matches.callbacks(0))
        self.sender = SenderGate(self, self.obs_sub, matches=self.matches)  # observations count only from the simulator
        self.reloader.attach()
        self.clock_watch = ClockWatch(self)  # a /clock jumping back: one log line
        self.get_logger().info(f"serving agent {self.agent} with {self.reloader.weights_path} "
                               f"(checkpoint {self.policy.checkpoint_id})")

    @property
    def policy(self):
        return self.reloader.policy

    def _on_observation(self, msg) -> None:
        tokens = observation_tokens(self, msg)
        if tokens is None:
            return
        if self.reloader.last_step < 0:
            self.get_logger().info(f"first observation (step {msg.step})")
        self.reloader.served(msg.step)
        if self.batcher is not None:  # decided together with this process's other agents
            self.batcher.add(self, int(msg.step), tokens)
            return
        decide_alone(self, int(msg.step), tokens)

    def publish_action(self, step: int, action: int, decision_ms: float, probabilities) -> None:
        """The action with the distribution it was drawn from (a shield ranks by it)."""
        self.act_pub.publish(conv.make_action(self.agent, step, action, self.policy.checkpoint_id,
                                              decision_ms, probabilities,
                                              stamp=self.get_clock().now().to_msg()))


def observation_tokens(node, msg):
    """The tokens of an observation a per-agent node (plain or managed) answers, with its
    reload applied from this step on; None (and a warning) when the sender is not the
    simulator, the agent is another, or the message is malformed."""
    why = node.sender.refusal()
    if why is not None:  # before its step is used for anything
        node.get_logger().warning(f"ignored observation: {why}", throttle_duration_sec=5.0)
        return None
    if msg.agent_id != node.agent:
        node.get_logger().warning(f"ignored observation for agent {msg.agent_id} on agent "
                                  f"{node.agent}'s topic")
        return None
    try:
        tokens = conv.read_observation(msg)
    except conv.MessageError as exc:
        node.get_logger().warning(f"ignored observation: {exc}")
        return None
    node.reloader.apply(msg.step)
    return tokens


def decide_alone(node, step: int, tokens) -> None:
    """One agent's decision and its action; a model that gives no usable action makes the
    agent wait (the simulator counts the action missed)."""
    t0 = time.perf_counter()
    try:
        actions, probabilities = node.policy.decide(tokens[None, :])
    except PolicyOutputError as exc:
        node.get_logger().error(f"step {step}: no action: {exc}", throttle_duration_sec=5.0)
        return
    node.publish_action(step, int(actions[0]), (time.perf_counter() - t0) * 1e3, probabilities[0])
