"""Follow one agent's actions from your own node (docs/ROS.md, "Your own node").

    python docs/examples/follow_actions.py --agents 12 --agent 3 [--namespace NS] [--domain-id D]

Prints every action of the agent once, from the first step on, and ends cleanly on Ctrl-C
or SIGTERM (exit 0, no traceback).
"""
import argparse

import rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile

from mapf_gpt_msgs.msg import AgentAction
from mapf_gpt_ros import qos                       # the fleet's QoS profiles and names
from mapf_gpt_ros.environment import apply_fleet_environment
from mapf_gpt_ros.naming import agent_topic, fleet_namespace
from mapf_gpt_ros.signals import init_ros, shutdown_ros

# The fleet's action QoS, but volatile: only actions published from now on, no old history
# (a volatile reader matches the fleet's transient-local writers).
LIVE_ACTIONS = QoSProfile(history=qos.ACTION_QOS.history, depth=qos.ACTION_QOS.depth,
                          reliability=qos.ACTION_QOS.reliability,
                          durability=DurabilityPolicy.VOLATILE)


class Follower(Node):
    def __init__(self, num_agents: int, agent: int):
        super().__init__("action_follower")   # in the fleet's namespace: see main()
        self.last_step = -1                   # steps start at 0: the first batch is kept
        self.create_subscription(AgentAction, agent_topic(agent, num_agents, "action"),
                                 self.on_action, LIVE_ACTIONS)

    def on_action(self, msg):
        if msg.step <= self.last_step:        # a repeat (reliable re-send): already shown
            return
        self.last_step = msg.step
        print(f"step {msg.step}: agent {msg.agent_id} -> action {msg.action} "
              f"(weights {msg.checkpoint_id}, {msg.decision_ms:.1f} ms)", flush=True)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--agents", type=int, required=True, help="the fleet's size")
    parser.add_argument("--agent", type=int, required=True)
    parser.add_argument("--namespace", default="/", help="the fleet's --namespace")
    parser.add_argument("--domain-id", type=int, default=None)
    args = parser.parse_args()
    apply_fleet_environment(domain_id=args.domain_id)   # same domain and loopback profile
    namespace = fleet_namespace(args.namespace)         # "docs" -> "/docs"
    # Ctrl-C and SIGTERM set a flag instead of rclpy's default (a context shutdown from inside
    # the signal, which a spin in progress can meet as an RCLError): see mapf_gpt_ros/signals.py.
    stop = init_ros("follow_actions", ["--ros-args", "-r", f"__ns:={namespace}"])
    node = Follower(args.agents, args.agent)
    try:
        while not stop.requested:                       # bounded waits: the flag is seen
            rclpy.spin_once(node, timeout_sec=0.5)
    finally:
        node.destroy_node()
        shutdown_ros()


if __name__ == "__main__":
    main()
