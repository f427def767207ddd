"""What a robot serves to drive a robots-world fleet: two topics, one frame, cell geometry.

Robot k, under the fleet's namespace NS (names never padded):

    NS/agent_<k>/reported_pose   geometry_msgs/PoseStamped   robot -> world   REPORT_QOS
    NS/agent_<k>/target          geometry_msgs/PoseStamped   world -> robot   TARGET_QOS

Both in frame `map`, the frame of NS/map. A cell (row, col) covers x in [ox + col * s, ox +
(col + 1) * s) and y in [oy + row * s, oy + (row + 1) * s), with s the map's resolution
(`--cell-size`) and (ox, oy) its origin; a target is the cell's centre, and a reported pose is
snapped to the cell it lies in. The report's stamp is when the robot got there (not when it
sent the message). Reports are reliable with a deep history, so a burst is not lost; targets
are reliable and transient local with depth 1, so a robot that (re)connects gets its current
target at once. No ROS imports at module level except the QoS profiles.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

REPORT_TOPIC = "reported_pose"
TARGET_TOPIC = "target"
FRAME_ID = "map"

REPORT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.VOLATILE)
TARGET_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                        reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)


@dataclass(frozen=True)
class CellGeometry:
    """Cells <-> poses in frame map: `cell_of(x, y) -> (row, col)` (may lie off the map: the
    caller checks), `centre(row, col) -> (x, y)`, `pose(row, col, stamp) -> PoseStamped`."""

    resolution: float = 1.0
    origin_x: float = 0.0
    origin_y: float = 0.0

    def cell_of(self, x: float, y: float) -> tuple[int, int]:
        if not (math.isfinite(x) and math.isfinite(y)):
            return -1, -1
        col = math.floor((x - self.origin_x) / self.resolution)
        row = math.floor((y - self.origin_y) / self.resolution)
        return int(row), int(col)

    def centre(self, row: int, col: int) -> tuple[float, float]:
        return (self.origin_x + (col + 0.5) * self.resolution,
                self.origin_y + (row + 0.5) * self.resolution)

    def pose(self, row: int, col: int, stamp=None):
        from geometry_msgs.msg import PoseStamped

        msg = PoseStamped()
        msg.header.frame_id = FRAME_ID
        if stamp is not None:
            msg.header.stamp = stamp
        msg.pose.position.x, msg.pose.position.y = self.centre(row, col)
        msg.pose.orientation.w = 1.0
        return msg


def stamp_seconds(stamp) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def seconds_stamp(t: float):
    """A message stamp (builtin_interfaces/Time) of `t` seconds."""
    from rclpy.time import Time

    return Time(nanoseconds=int(round(t * 1e9))).to_msg()
