"""The per-agent policy node: one agent's observation in, that agent's action out.

Topics /agent_<id>/observation -> /agent_<id>/action, the reload entry points of
weights_reloader.py, and every parameter of policy_params.py declared on the node itself.
Several of these nodes may share one process (policy_node.py, `agent_ids`); an AgentBatcher
then decides their step in one model call.
"""
from __future__ import annotations

import time

from rclpy.node import Node

from mapf_gpt_msgs.msg import AgentAction, AgentObservation

from mapf_gpt_ros import conversions as conv
from mapf_gpt_ros import qos
from mapf_gpt_ros.naming import agent_topic
from mapf_gpt_ros.policy_params import COMMAND, read_config
from mapf_gpt_ros.weights_reloader import WeightsReloader


def node_name(agent: int) -> str:
    return f"mapf_gpt_policy_agent_{agent}"


class AgentPolicyNode(Node):
    """`AgentPolicyNode(agent, flags)`: `flags` are the process's flag values (they beat
    --ros-args); ParameterError / CheckpointError / OptionError when it cannot serve."""

    def __init__(self, agent: int, flags: dict, **node_kwargs):
        own = {**flags, "agent_id": int(agent), "agent_ids": [int(agent)]}
        super().__init__(node_name(agent), parameter_overrides=COMMAND.overrides_for(own),
                         **node_kwargs)
        self.config = read_config(COMMAND.declare(self))
        self.config.serving.check()
        self.agent = int(agent)
        self.batcher = None  # an AgentBatcher when several per-agent nodes share the process
        self.reloader = WeightsReloader(self, self.config.policy, self.agent, self.config.reload)
        n = self.config.serving.num_agents
        self.act_pub = self.create_publisher(AgentAction, agent_topic(agent, n, "action"),
                                             qos.ACTION_QOS)
        self.obs_sub = self.create_subscription(AgentObservation, agent_topic(agent, n, "observation"),
                                                self._on_observation, qos.STEP_QOS)
        self.reloader.attach()
        self.get_logger().info(f"serving agent {agent} with {self.reloader.weights_path} "
                               f"(checkpoint {self.policy.checkpoint_id})")

    @property
    def policy(self):
        return self.reloader.policy

    def _on_observation(self, msg) -> None:
        if msg.agent_id != self.agent:
            self.get_logger().warning(f"ignored observation for agent {msg.agent_id} on agent "
                                      f"{self.agent}'s topic")
            return
        try:
            tokens = conv.read_observation(msg)
        except conv.MessageError as exc:
            self.get_logger().warning(f"ignored observation: {exc}")
            return
        self.reloader.apply(msg.step)
        if self.reloader.last_step < 0:
            self.get_logger().info(f"first observation (step {msg.step})")
        self.reloader.served(msg.step)
        if self.batcher is not None:  # decided together with this process's other agents
            self.batcher.add(self, int(msg.step), tokens)
            return
        t0 = time.perf_counter()
        action = int(self.policy.act(tokens[None, :])[0])
        self.publish_action(int(msg.step), action, (time.perf_counter() - t0) * 1e3)

    def publish_action(self, step: int, action: int, decision_ms: float) -> None:
        self.act_pub.publish(conv.make_action(self.agent, step, action,
                                              self.policy.checkpoint_id, decision_ms))
