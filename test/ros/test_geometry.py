"""Poses and paths in the map frame, and simulated time.

With --cell-size and --origin the simulator publishes every robot's pose (agent_<k>/pose,
PoseStamped at the cell's centre), the fleet's (fleet/poses, PoseArray in agent order), the
executed trail (agent_<k>/path) and the policy's one-step plan (agent_<k>/plan), all in frame
map; NS/map states the same origin and resolution. With --use-sim-time the simulator
publishes NS/clock and every stamp of the fleet is simulated time (sim_step per step).
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from mapf_gpt_core import ACTION_MOVES
from mapf_gpt_ros.geometry import cell_centres, centre_cells, parse_origin, read_pose_array

pytestmark = pytest.mark.ros


def test_cells_and_centres_are_inverse():
    cells = np.array([[0, 0], [3, 7], [12, 1]])
    xy = cell_centres(cells, 0.5, (2.0, -1.0))
    np.testing.assert_allclose(xy[1], [2.0 + 7.5 * 0.5, -1.0 + 3.5 * 0.5])
    np.testing.assert_array_equal(centre_cells(xy, 0.5, (2.0, -1.0)), cells)
    assert parse_origin("2,-1") == (2.0, -1.0) == parse_origin("2 -1")
    with pytest.raises(ValueError, match="two numbers"):
        parse_origin("2")


def test_poses_paths_plans_and_sim_time(ros, helpers, tmp_path):
    import rclpy
    from geometry_msgs.msg import PoseArray, PoseStamped
    from rclpy.executors import SingleThreadedExecutor
    from rosgraph_msgs.msg import Clock

    from mapf_gpt_msgs.msg import AgentAction, FleetState
    from mapf_gpt_ros import qos
    from nav_msgs.msg import OccupancyGrid, Path

    n, cell, origin = 4, 0.5, (2.0, -1.0)
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("geometry_watcher", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    got = {"poses": {}, "pose": {}, "path": {}, "plan": {}, "clock": [], "state": {}, "action": {}, "map": []}

    def key(m):
        return m.header.stamp.sec * 10**9 + m.header.stamp.nanosec

    node.create_subscription(PoseArray, "/geo/fleet/poses", lambda m: got["poses"].setdefault(key(m), m),
                             qos.GEOMETRY_QOS)
    node.create_subscription(FleetState, "/geo/fleet/state", lambda m: got["state"].setdefault(key(m), m),
                             qos.STATE_QOS)
    node.create_subscription(Clock, "/geo/clock", lambda m: got["clock"].append(m), qos.STATE_QOS)
    node.create_subscription(OccupancyGrid, "/geo/map", got["map"].append, qos.MAP_QOS)
    for k in range(n):
        node.create_subscription(PoseStamped, f"/geo/agent_{k}/pose",
                                 lambda m, k=k: got["pose"].setdefault((k, key(m)), m), qos.GEOMETRY_QOS)
        node.create_subscription(Path, f"/geo/agent_{k}/path",
                                 lambda m, k=k: got["path"].__setitem__(k, m), qos.PATH_QOS)
        node.create_subscription(Path, f"/geo/agent_{k}/plan",
                                 lambda m, k=k: got["plan"].setdefault((k, key(m)), m), qos.PATH_QOS)
        node.create_subscription(AgentAction, f"/geo/agent_{k}/action",
                                 lambda m, k=k: got["action"].setdefault((k, m.step), m), qos.ACTION_QOS)
    weights = helpers["random_checkpoint"](tmp_path / "w.pt", seed=3)
    fleet = helpers["Fleet"](["--map", "random:10x10:0.1", "--agents", str(n), "--seed", "4",
                              "--max-steps", "8", "--weights", str(weights), "--greedy",
                              "--cell-size", str(cell), "--origin", "2,-1", "--use-sim-time",
                              "--sim-step", "0.25", "--namespace", "geo",
                              "--domain-id", str(ros["domain"])], ros["env"], tmp_path / "out.json")
    try:
        deadline = time.monotonic() + 240
        while fleet.proc.poll() is None and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        rc, out = fleet.wait()
        result = fleet.result()
        steps = len(result["actions"])
        end = time.monotonic() + 20
        while time.monotonic() < end and (len(got["poses"]) < steps + 1 or len(got["path"]) < n
                                          or len(got["path"][0].poses) < steps + 1):
            executor.spin_once(timeout_sec=0.05)
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)
    assert rc == 0, out
    trajectory = np.asarray(result["trajectory"])
    intended = np.asarray(result["actions"])

    (grid,) = got["map"]
    assert grid.info.resolution == cell and (grid.info.origin.position.x, grid.info.origin.position.y) == origin

    # simulated time: step s is stamped s * 0.25 s, on every message of the fleet
    sim = {round(s * 0.25 * 1e9): s for s in range(steps + 1)}
    assert set(got["state"]) == set(sim)
    assert [c.clock.sec * 10**9 + c.clock.nanosec for c in got["clock"]] == sorted(sim)
    assert set(got["poses"]) == set(sim)
    for stamp, msg in got["poses"].items():
        np.testing.assert_allclose(read_pose_array(msg), cell_centres(trajectory[sim[stamp]], cell, origin))
    for (k, stamp), msg in got["pose"].items():
        assert msg.header.frame_id == "map"
        np.testing.assert_allclose([msg.pose.position.x, msg.pose.position.y],
                                   cell_centres(trajectory[sim[stamp], k], cell, origin)[0])
    assert len(got["pose"]) == n * (steps + 1)
    for k in range(n):  # the whole trail, one pose per step
        np.testing.assert_allclose(read_pose_array(got["path"][k]),
                                   cell_centres(trajectory[:, k], cell, origin))
    for (k, stamp), plan in got["plan"].items():
        s = sim[stamp]
        here, there = read_pose_array(plan)
        np.testing.assert_allclose(here, cell_centres(trajectory[s, k], cell, origin)[0])
        np.testing.assert_allclose(there, cell_centres(trajectory[s, k] + ACTION_MOVES[intended[s, k]],
                                                       cell, origin)[0])
    assert len(got["plan"]) == n * steps
    # the policy nodes run on simulated time too: an action is stamped with the step it answers
    # (its /clock for step s may arrive just after step s's observation: s or s - 1)
    for (k, step), action in got["action"].items():
        assert key(action) in (round(step * 0.25e9), round(max(0, step - 1) * 0.25e9)), (k, step)


def test_the_rviz_config_shows_map_robots_goals_and_paths(monkeypatch):
    import sys

    import yaml
    from ament_index_python.packages import get_package_share_directory

    from mapf_gpt_ros import qos

    monkeypatch.setenv("AMENT_PREFIX_PATH", sys.prefix)  # what the venv's activate sets
    path = Path(get_package_share_directory("mapf_gpt_ros")) / "rviz" / "mapf_gpt_fleet.rviz"
    config = yaml.safe_load(path.read_text())["Visualization Manager"]
    assert config["Global Options"]["Fixed Frame"] == "map"
    shown = {(d["Class"].split("/")[1], d["Topic"]["Value"]) for d in config["Displays"] if "Topic" in d}
    assert {("Map", "/" + qos.MAP_TOPIC), ("MarkerArray", "/" + qos.MARKERS_TOPIC),
            ("PoseArray", "/" + qos.FLEET_POSES_TOPIC), ("Path", "/agent_0/path"),
            ("Path", "/agent_0/plan")} <= shown
    markers = next(d for d in config["Displays"] if d["Class"].endswith("MarkerArray"))
    from mapf_gpt_ros.markers import AGENTS_NS, GOALS_NS, LABELS_NS, PATHS_NS
    assert all(markers["Namespaces"][ns] for ns in (AGENTS_NS, GOALS_NS, LABELS_NS, PATHS_NS))
