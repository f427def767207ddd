"""The fleet as a visualization_msgs/MarkerArray (NS/fleet/markers), for RViz and Foxglove.

Three markers per array, all in the fleet's frame ("map", as NS/map) with the grid's cell
size: `obstacles` (CUBE_LIST, built once per map), `goals` (flat CUBE_LIST) and `agents`
(SPHERE_LIST), goals and agents in the agents' colours of the Rerun recordings. A cell
(row, col) is drawn at x = (col + 0.5) * cell, y = (row + 0.5) * cell, the centre of that
cell of NS/map's OccupancyGrid (origin at the map's corner, +x along columns, +y along rows).
"""
from __future__ import annotations

import numpy as np

from mapf_gpt_ros.conversions import FRAME_ID

OBSTACLES_NS, GOALS_NS, AGENTS_NS = "obstacles", "goals", "agents"


def cell_centres(cells: np.ndarray, cell_size: float) -> np.ndarray:
    """(N, 2) (row, col) cells -> (N, 2) float64 (x, y) centres in metres."""
    cells = np.asarray(cells, dtype=np.float64).reshape(-1, 2)
    return (cells[:, ::-1] + 0.5) * float(cell_size)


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
    """`FleetMarkers(grid, cell_size)`; `array(positions, goals, stamp)` -> MarkerArray."""

    def __init__(self, grid: np.ndarray, cell_size: float):
        self.cell = float(cell_size)
        self.obstacles = self._marker(OBSTACLES_NS, "CUBE_LIST", (self.cell, self.cell, self.cell))
        self.obstacles.color.r = self.obstacles.color.g = self.obstacles.color.b = 0.3
        self.obstacles.color.a = 1.0
        self.obstacles.points = _points(cell_centres(np.argwhere(np.asarray(grid, bool)), self.cell),
                                        self.cell / 2)
        self._agent_colors: dict = {}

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
        goals_m.points, goals_m.colors = _points(cell_centres(goals, c), 0.025 * c), goal_colors
        agents_m = self._marker(AGENTS_NS, "SPHERE_LIST", (0.8 * c, 0.8 * c, 0.8 * c))
        agents_m.points, agents_m.colors = _points(cell_centres(positions, c), 0.4 * c), agent_colors
        out = MarkerArray()
        out.markers = [self.obstacles, goals_m, agents_m]
        for m in out.markers:
            if stamp is not None:
                m.header.stamp = stamp
        return out


def marker_points(marker) -> np.ndarray:
    """(N, 2) (x, y) of a marker's points (tests, your own tools)."""
    return np.array([[p.x, p.y] for p in marker.points], dtype=np.float64).reshape(-1, 2)
