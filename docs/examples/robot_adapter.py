# docs/examples/robot_adapter.py
"""A minimal robot adapter for a robots-world fleet (docs/ROS.md, "Driving real robots").

    python docs/examples/robot_adapter.py --robot 3 [--namespace NS] [--domain-id D]

Serves robot 3 of `mapf-gpt fleet --world robots`: takes each target from agent_3/target and
reports the robot's pose on agent_3/reported_pose, stamped when the robot got there. Here the
"robot" reaches a target at once; put your driver's motion command in `drive_to` and call
`arrived` from its feedback. It also reports where it is twice a second (a robot that falls
silent is marked lost by the world), and ends cleanly on Ctrl-C or SIGTERM (exit 0).
"""
import argparse

import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from mapf_gpt_ros.environment import apply_fleet_environment
from mapf_gpt_ros.naming import fleet_namespace
from mapf_gpt_ros.signals import init_ros, shutdown_ros

# The fleet's QoS for the two topics (mapf_gpt_ros.robot_interface): reports reliable with a
# deep history, targets reliable and transient local (a robot that connects late gets its
# current target at once).
REPORTS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50,
                     reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
TARGETS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)


class RobotAdapter(Node):
    def __init__(self, robot: int):
        super().__init__(f"robot_adapter_{robot}")     # in the fleet's namespace: see main()
        self.pose = None                                # where the robot is (frame map)
        self.stamp = None                               # when it got there
        self.report = self.create_publisher(PoseStamped, f"agent_{robot}/reported_pose", REPORTS)
        self.create_subscription(PoseStamped, f"agent_{robot}/target", self.drive_to, TARGETS)
        self.create_timer(0.5, self.heartbeat)

    def drive_to(self, target: PoseStamped):
        """Your robot's motion command goes here. This one is there at once."""
        self.arrived(target)

    def arrived(self, pose: PoseStamped):
        self.pose = pose.pose
        self.stamp = self.get_clock().now().to_msg()   # the moment it got there
        self.send()

    def heartbeat(self):
        """Still here, now: a pose stream keeps the robot from being marked lost."""
        if self.pose is not None:                      # nowhere yet: the first target places it
            self.stamp = self.get_clock().now().to_msg()
            self.send()

    def send(self):
        msg = PoseStamped()
        msg.header.frame_id = "map"
        msg.header.stamp = self.stamp
        msg.pose = self.pose
        self.report.publish(msg)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--robot", type=int, required=True, help="the robot's id in the fleet")
    parser.add_argument("--namespace", default="/", help="the fleet's --namespace")
    parser.add_argument("--domain-id", type=int, default=None)
    args = parser.parse_args()
    apply_fleet_environment(domain_id=args.domain_id)   # same domain and loopback profile
    # Ctrl-C and SIGTERM set a flag the loop polls: see follow_actions.py
    stop = init_ros("robot_adapter", ["--ros-args", "-r", f"__ns:={fleet_namespace(args.namespace)}"])
    node = RobotAdapter(args.robot)
    try:
        while not stop.requested:
            rclpy.spin_once(node, timeout_sec=0.5)
    finally:
        node.destroy_node()
        shutdown_ros()


if __name__ == "__main__":
    main()
