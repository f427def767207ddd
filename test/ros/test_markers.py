"""Stamped messages and RViz markers: every FleetState carries a std_msgs/Header in the map
frame, and NS/fleet/markers shows, for each state, the agents where FleetState says they are,
their goals and the map's obstacles, at the simulator's cell size."""
from __future__ import annotations

import time

import numpy as np
import pytest

pytestmark = pytest.mark.ros


def test_markers_match_the_fleet_state(ros, helpers, tmp_path):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from mapf_gpt_msgs.msg import FleetState
    from mapf_gpt_ros import conversions as conv
    from mapf_gpt_ros import qos
    from mapf_gpt_ros.markers import cell_centres, marker_points
    from nav_msgs.msg import OccupancyGrid
    from visualization_msgs.msg import MarkerArray

    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("marker_watcher", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    states, arrays, maps = {}, [], []
    node.create_subscription(FleetState, "/viz/fleet/state",
                             lambda m: states.setdefault((m.header.stamp.sec, m.header.stamp.nanosec), m),
                             qos.STATE_QOS)
    node.create_subscription(MarkerArray, "/viz/fleet/markers", arrays.append, qos.MARKERS_QOS)
    node.create_subscription(OccupancyGrid, "/viz/map", maps.append, qos.MAP_QOS)
    weights = helpers["random_checkpoint"](tmp_path / "random.pt", seed=1)
    fleet = helpers["Fleet"](["--map", "random:8x8:0.2", "--agents", "5", "--max-steps", "25",
                              "--step-period", "0.15", "--weights", str(weights), "--greedy",
                              "--markers", "--cell-size", "0.5", "--namespace", "viz",
                              "--domain-id", str(ros["domain"])], ros["env"], tmp_path / "out.json")
    try:
        deadline = time.monotonic() + 180
        while fleet.proc.poll() is None and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        rc, out = fleet.wait()
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)
    assert rc == 0, out
    (grid_msg,) = maps
    assert grid_msg.info.resolution == 0.5 and grid_msg.header.frame_id == "map"
    grid = conv.occupancy_to_grid(grid_msg)
    trajectory = np.asarray(fleet.result()["trajectory"])
    assert len(arrays) >= 10, len(arrays)
    matched = 0
    for array in arrays:
        by_ns = {m.ns: m for m in array.markers}
        assert set(by_ns) == {"agents", "goals", "obstacles", "labels", "paths"}
        labels = [m for m in array.markers if m.ns == "labels"]
        paths = [m for m in array.markers if m.ns == "paths"]
        assert [(m.id, m.text) for m in labels] == [(k, f"agent_{k}") for k in range(5)]
        assert [m.id for m in paths] == list(range(5))
        assert {m.header.frame_id for m in array.markers} == {"map"}
        stamp = by_ns["agents"].header.stamp
        state = states.get((stamp.sec, stamp.nanosec))
        if state is None:
            continue  # a state this watcher joined too late for
        matched += 1
        s = conv.read_fleet_state(state)
        assert s["frame_id"] == "map" and s["stamp"] != (0, 0)
        np.testing.assert_allclose(marker_points(by_ns["agents"]), cell_centres(s["positions"], 0.5))
        np.testing.assert_allclose(marker_points(by_ns["goals"]), cell_centres(s["goals"], 0.5))
        np.testing.assert_allclose(marker_points(by_ns["obstacles"]), cell_centres(np.argwhere(grid), 0.5))
        np.testing.assert_array_equal(s["positions"], trajectory[s["step"]])
        np.testing.assert_allclose(np.array([[m.pose.position.x, m.pose.position.y] for m in labels]),
                                   cell_centres(s["positions"], 0.5))
        for k, m in enumerate(paths):  # the trail ends where the agent is
            np.testing.assert_allclose(marker_points(m)[-1], cell_centres(s["positions"][k], 0.5)[0])
    assert matched >= 10
    stamps = sorted(states)
    assert stamps == sorted(set(stamps)) and len(stamps) >= 10  # one distinct stamp per state
