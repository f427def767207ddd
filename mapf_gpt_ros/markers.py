"""The fleet as a visualization_msgs/MarkerArray (NS/fleet/markers), for RViz and Foxglove.

All in the fleet's frame ("map", as NS/map) with the grid's cell size and origin: `obstacles`
(CUBE_LIST, built once per map), `goals` (flat CUBE_LIST) and `agents` (SPHERE_LIST), goals
and agents in the agents' colours of the Rerun recordings; then per agent k a text label
`agent_<k>` above it (ns `labels`, id k, TEXT_VIEW_FACING) and its trail so far (ns `paths`,
id k, LINE_STRIP, the agent's colour). A cell (row, col) is drawn at its centre,
x = origin_x + (col + 0.5) * cell, y = origin_y + (row + 0.5) * cell (geometry.py).
"""
from __future__ import annotations

import numpy as np

from mapf_gpt_ros.conversions import FRAME_ID

from mapf_gpt_ros.geometry import cell_centres
from mapf_gpt_ros.naming import agent_name

OBSTACLES_NS, GOALS_NS, AGENTS_NS = "obstacles", "goals", "agents"
LABELS_NS, PATHS_NS = "labels", "paths"


def _points(xy: np.ndarray, z: float) -> list:
    from geometry_msgs.msg import Point

    # rosidl has no bulk path for Point[]: one small object per point, in one comprehension.
    return [Point(x=x, y=y, z=z) for x, y in xy.tolist()]


def _colors(n: int, alpha: float) -> list:
    from std_msgs.msg import ColorRGBA

    from mapf_gpt_core.recording import agent_colors

    rgb = agent_colors(n)[:, :3] / 255.0
    return [ColorRGBA(r=r, g=g, b=b, a=alpha) for r, g, b in rgb.tolist()]


class FleetMarkers:
    """`FleetMarkers(grid, cell_size, origin)`; `array(positions, goals, stamp)` ->
    MarkerArray (each call adds the positions to the agents' trails)."""

    def __init__(self, grid: np.ndarray, cell_size: float, origin=(0.0, 0.0)):
        self.cell = float(cell_size)
        self.origin = tuple(float(v) for v in origin)
        self.trails: list[list] = []
        self.obstacles = self._marker(OBSTACLES_NS, "CUBE_LIST", (self.cell, self.cell, self.cell))
        self.obstacles.color.r = self.obstacles.color.g = self.obstacles.color.b = 0.3
        self.obstacles.color.a = 1.0
        self.obstacles.points = _points(self.centres(np.argwhere(np.asarray(grid, bool))),
                                        self.cell / 2)
        self._agent_colors: dict = {}

    def centres(self, cells) -> np.ndarray:
        return cell_centres(cells, self.cell, self.origin)

    def _marker(self, ns: str, kind: str, scale):
        from visualization_msgs.msg import Marker

        m = Marker()
        m.header.frame_id = FRAME_ID
        m.ns, m.id = ns, 0
        m.type, m.action = getattr(Marker, kind), Marker.ADD
        m.pose.orientation.w = 1.0
        m.scale.x, m.scale.y, m.scale.z = scale
        return m

    def array(self, positions: np.ndarray, goals: np.ndarray, stamp=None):
        from visualization_msgs.msg import MarkerArray

        n = len(positions)
        if n not in self._agent_colors:
            self._agent_colors = {n: (_colors(n, 0.45), _colors(n, 1.0))}
        goal_colors, agent_colors = self._agent_colors[n]
        c = self.cell
        goals_m = self._marker(GOALS_NS, "CUBE_LIST", (0.7 * c, 0.7 * c, 0.05 * c))
        goals_m.points, goals_m.colors = _points(self.centres(goals), 0.025 * c), goal_colors
        agents_m = self._marker(AGENTS_NS, "SPHERE_LIST", (0.8 * c, 0.8 * c, 0.8 * c))
        xy = self.centres(positions)
        agents_m.points, agents_m.colors = _points(xy, 0.4 * c), agent_colors
        if len(self.trails) != n:
            self.trails = [[] for _ in range(n)]
        labels, paths = [], []
        from geometry_msgs.msg import Point
        for k, (x, y) in enumerate(xy.tolist()):
            label = self._marker(LABELS_NS, "TEXT_VIEW_FACING", (0.0, 0.0, 0.5 * c))
            label.id, label.text = k, agent_name(k)
            label.pose.position.x, label.pose.position.y, label.pose.position.z = x, y, 1.1 * c
            label.color.r = label.color.g = label.color.b = label.color.a = 1.0
            labels.append(label)
            self.trails[k].append(Point(x=x, y=y, z=0.1 * c))
            path = self._marker(PATHS_NS, "LINE_STRIP", (0.1 * c, 0.0, 0.0))
            path.id, path.points, path.color = k, list(self.trails[k]), agent_colors[k]
            paths.append(path)
        out = MarkerArray()
        out.markers = [self.obstacles, goals_m, agents_m, *labels, *paths]
        for m in out.markers:
            if stamp is not None:
                m.header.stamp = stamp
        return out


def marker_points(marker) -> np.ndarray:
    """(N, 2) (x, y) of a marker's points (tests, your own tools)."""
    return np.array([[p.x, p.y] for p in marker.points], dtype=np.float64).reshape(-1, 2)
