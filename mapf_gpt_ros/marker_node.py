"""The marker node: NS/map and NS/fleet/state in, NS/fleet/markers (visualization_msgs/
MarkerArray: obstacles, goals, agents, per-agent labels and trails; markers.py) out, one array per fleet state, stamped
with that state's header stamp so a viewer can match them. The cell size is NS/map's
resolution (the simulator's `cell_size`), so the markers sit exactly on the grid RViz draws.
A separate process (`mapf-gpt fleet --markers`): building a marker per agent is Python work
that stays off the simulator's step.
"""
from __future__ import annotations

import sys

from rclpy.node import Node

from mapf_gpt_msgs.msg import FleetState
from mapf_gpt_ros import conversions as conv
from mapf_gpt_ros import qos
from mapf_gpt_ros.markers import FleetMarkers
from mapf_gpt_ros.nodecli import NodeCommand
from nav_msgs.msg import OccupancyGrid
from visualization_msgs.msg import MarkerArray

COMMAND = NodeCommand(prog="marker_node", description=__doc__.split("\n\n")[0])


class MarkerNode(Node):
    def __init__(self, **node_kwargs):
        super().__init__("markers", **node_kwargs)
        self.builder = None
        self.pending = None  # the latest state that came before the map
        self.published = 0
        self.pub = self.create_publisher(MarkerArray, qos.MARKERS_TOPIC, qos.MARKERS_QOS)
        self.create_subscription(OccupancyGrid, qos.MAP_TOPIC, self._on_map, qos.MAP_QOS)
        self.create_subscription(FleetState, qos.FLEET_STATE_TOPIC, self._on_state, qos.STATE_QOS)

    def _on_map(self, msg) -> None:
        try:
            grid = conv.occupancy_to_grid(msg)
        except conv.MessageError as exc:
            self.get_logger().warning(f"ignored map: {exc}")
            return
        origin = msg.info.origin.position
        self.builder = FleetMarkers(grid, msg.info.resolution, (origin.x, origin.y))
        if self.pending is not None:
            self._on_state(self.pending)

    def _on_state(self, msg) -> None:
        if self.builder is None:
            self.pending = msg
            return
        try:
            state = conv.read_fleet_state(msg)
        except conv.MessageError as exc:
            self.get_logger().warning(f"ignored fleet state: {exc}")
            return
        self.pub.publish(self.builder.array(state["positions"], state["goals"], msg.header.stamp))
        self.published += 1


def main(argv: list[str] | None = None) -> int:
    _, ros_args = COMMAND.parse(argv)
    from rclpy.executors import SingleThreadedExecutor

    from mapf_gpt_ros.signals import init_ros, shutdown_ros

    stop = init_ros("marker_node", ros_args)
    node = MarkerNode()
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while not stop.requested:
            executor.spin_once(timeout_sec=0.1)
        return 0
    finally:
        node.destroy_node()
        shutdown_ros()


if __name__ == "__main__":
    sys.exit(main())
