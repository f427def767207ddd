"""Grid cells as poses in the map frame, and the simulator's geometry topics.

A cell (row, col) of the grid is the square of NS/map's OccupancyGrid that starts at
origin + (col, row) * cell_size; a robot on it stands at its centre:

    x = origin_x + (col + 0.5) * cell_size        y = origin_y + (row + 0.5) * cell_size

(+x along columns, +y along rows, orientation identity), all in frame `map`. GeometryPublisher
publishes, per step, `fleet/poses` (geometry_msgs/PoseArray, agent order) and, where the fleet
has per-agent topics, `agent_<k>/pose` (geometry_msgs/PoseStamped), `agent_<k>/path` (nav_msgs/
Path: the executed trail so far, one pose per step) and `agent_<k>/plan` (nav_msgs/Path: the
policy's plan, which for MAPF-GPT is one step long: the cell now and the cell its chosen
action leads to). The trails grow by one pose per step (the message is kept and appended to),
so a step costs O(agents), not O(agents x steps) message building.
"""
from __future__ import annotations

import numpy as np

from mapf_gpt_ros.conversions import FRAME_ID, MessageError


def parse_origin(text) -> tuple[float, float]:
    """"x,y" (metres) -> (x, y); MessageError for anything else."""
    if isinstance(text, (tuple, list)):
        parts = list(text)
    else:
        parts = [p for p in str(text).replace(" ", ",").split(",") if p]
    try:
        x, y = (float(p) for p in parts)
    except (TypeError, ValueError):
        raise MessageError(f"origin must be two numbers 'x,y' (metres), got {text!r}") from None
    if not (np.isfinite(x) and np.isfinite(y)):
        raise MessageError(f"origin must be finite, got {text!r}")
    return x, y


def cell_centres(cells, cell_size: float, origin=(0.0, 0.0)) -> np.ndarray:
    """(N, 2) (row, col) cells -> (N, 2) float64 (x, y) centres in metres."""
    cells = np.asarray(cells, dtype=np.float64).reshape(-1, 2)
    return (cells[:, ::-1] + 0.5) * float(cell_size) + np.asarray(origin, dtype=np.float64)


def centre_cells(xy, cell_size: float, origin=(0.0, 0.0)) -> np.ndarray:
    """The inverse: (N, 2) (x, y) in metres -> (N, 2) int64 (row, col) of the cells they are in."""
    xy = (np.asarray(xy, dtype=np.float64).reshape(-1, 2) - np.asarray(origin)) / float(cell_size)
    return np.floor(xy[:, ::-1]).astype(np.int64)


def _pose(x: float, y: float):
    from geometry_msgs.msg import Pose

    p = Pose()
    p.position.x, p.position.y = x, y
    p.orientation.w = 1.0
    return p


def pose_array(xy: np.ndarray, stamp):
    from geometry_msgs.msg import PoseArray

    msg = PoseArray()
    msg.header.frame_id, msg.header.stamp = FRAME_ID, stamp
    msg.poses = [_pose(x, y) for x, y in xy.tolist()]
    return msg


def pose_stamped(x: float, y: float, stamp):
    from geometry_msgs.msg import PoseStamped

    msg = PoseStamped()
    msg.header.frame_id, msg.header.stamp = FRAME_ID, stamp
    msg.pose = _pose(x, y)
    return msg


def read_pose_array(msg) -> np.ndarray:
    """(N, 2) (x, y) of a PoseArray or Path (tests, your own tools); MessageError for a frame
    other than `map`."""
    if msg.header.frame_id != FRAME_ID:
        raise MessageError(f"pose message in frame {msg.header.frame_id!r}, expected {FRAME_ID!r}")
    poses = [p.pose if hasattr(p, "pose") else p for p in msg.poses]
    return np.array([[p.position.x, p.position.y] for p in poses], dtype=np.float64).reshape(-1, 2)


class GeometryPublisher:
    """`GeometryPublisher(node, num_agents, cell_size, origin, per_agent)`; `publish(positions,
    stamp)` once per state, `publish_plans(positions, actions, stamp)` once the step's actions
    are in."""

    def __init__(self, node, num_agents: int, cell_size: float, origin, per_agent: bool):
        from geometry_msgs.msg import PoseArray, PoseStamped
        from nav_msgs.msg import Path

        from mapf_gpt_ros import qos
        from mapf_gpt_ros.naming import agent_topic

        self.n, self.cell, self.origin = int(num_agents), float(cell_size), parse_origin(origin)
        self.poses_pub = node.create_publisher(PoseArray, qos.FLEET_POSES_TOPIC, qos.GEOMETRY_QOS)
        self.per_agent = bool(per_agent)
        self.max_trail = None   # None: the whole trail; a lifelong simulator sets a bound
        self.pose_pubs, self.path_pubs, self.plan_pubs, self.paths = [], [], [], []
        if self.per_agent:
            for k in range(self.n):
                self.pose_pubs.append(node.create_publisher(PoseStamped, agent_topic(k, kind="pose"),
                                                            qos.GEOMETRY_QOS))
                self.path_pubs.append(node.create_publisher(Path, agent_topic(k, kind="path"),
                                                            qos.PATH_QOS))
                self.plan_pubs.append(node.create_publisher(Path, agent_topic(k, kind="plan"),
                                                            qos.PATH_QOS))
                path = Path()
                path.header.frame_id = FRAME_ID
                self.paths.append(path)

    def centres(self, cells) -> np.ndarray:
        return cell_centres(cells, self.cell, self.origin)

    def publish(self, positions, stamp) -> None:
        xy = self.centres(positions)
        self.poses_pub.publish(pose_array(xy, stamp))
        if not self.per_agent:
            return
        for k, (x, y) in enumerate(xy.tolist()):
            pose = pose_stamped(x, y, stamp)
            self.pose_pubs[k].publish(pose)
            path = self.paths[k]
            path.header.stamp = stamp
            path.poses.append(pose)
            if self.max_trail is not None and len(path.poses) > self.max_trail:
                del path.poses[0]   # lifelong fleets: the last max_trail poses (flat memory)
            self.path_pubs[k].publish(path)

    def publish_plans(self, positions, actions, stamp) -> None:
        """agent_<k>/plan: [the cell now, the cell the chosen action leads to] (the policy
        decides one step at a time; a blocked move still shows where it wanted to go)."""
        if not self.per_agent:
            return
        from nav_msgs.msg import Path

        from mapf_gpt_core import ACTION_MOVES

        positions = np.asarray(positions, dtype=np.int64).reshape(-1, 2)
        now = self.centres(positions)
        wanted = self.centres(positions + np.asarray(ACTION_MOVES)[np.asarray(actions, dtype=np.int64)])
        for k in range(self.n):
            plan = Path()
            plan.header.frame_id, plan.header.stamp = FRAME_ID, stamp
            plan.poses = [pose_stamped(*now[k].tolist(), stamp), pose_stamped(*wanted[k].tolist(), stamp)]
            self.plan_pubs[k].publish(plan)
