"""Robots in the loop over real DDS: `mapf-gpt fleet --world robots` with fake robots in
separate processes that lag, drop, repeat and stop, checked from the robots' own reports; the
docs' robot adapter; bad reports counted and survived."""
from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
MAP, SEED = "random:12x12:0.1", 0


class Reports:
    """An rclpy node in the test process that records every report of robots 0..n-1 (and, as
    robot `play`, can serve one robot itself)."""

    def __init__(self, n: int):
        import rclpy
        from geometry_msgs.msg import PoseStamped
        from rclpy.executors import SingleThreadedExecutor

        from mapf_gpt_ros.robot_interface import REPORT_QOS

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("test_report_recorder", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.records: list[tuple[int, float, float, float, int]] = []
        for k in range(n):
            self.node.create_subscription(PoseStamped, f"agent_{k}/reported_pose",
                                          lambda m, k=k: self._on(k, m), REPORT_QOS)

    def _on(self, k, msg):
        s = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        self.records.append((k, msg.pose.position.x, msg.pose.position.y, s, len(self.records)))

    def spin(self, seconds: float):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.02)

    def close(self):
        import rclpy

        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


def replay(records, n: int, cell: float = 1.0):
    """Replay reports in the order of their stamps (when the robots got there): no two robots
    ever reported in one cell, no two swapped cells. -> the last cell of each robot."""
    where = {}
    occupant = {}
    for k, x, y, _s, _order in sorted(records, key=lambda r: (r[3], r[4])):
        c = (int(np.floor(y / cell)), int(np.floor(x / cell)))
        old = where.get(k)
        if old == c:
            continue
        other = occupant.get(c)
        assert other is None, f"robots {other} and {k} both reported in cell {c}"
        if old is not None:
            del occupant[old]
        occupant[c] = k
        where[k] = c
    return where


def run_with(reports: Reports, fleet, timeout: float, during=None):
    deadline = time.monotonic() + timeout
    while fleet.proc.poll() is None and time.monotonic() < deadline:
        reports.spin(0.1)
        if during is not None:
            during()
    return fleet.wait(timeout=max(5.0, deadline - time.monotonic()))


def test_sixteen_fake_robots_that_lag_drop_repeat_and_stop(ros, helpers, tmp_path):
    n = 16
    reports = Reports(n)
    logs = tmp_path / "logs"
    try:
        # --stop-prob 0.05 over the ~185 targets of the episode: about 9 stops, so every kind of
        # misbehaviour below happens (0.02 gave about 4, and none at all in some runs)
        fleet = helpers["Fleet"](
            ["--world", "robots", "--fake-robots", "--fake-robot-processes", "4",
             "--agents", str(n), "--map", MAP, "--seed", str(SEED), "--shield", "cs-pibt",
             "--greedy", "--max-steps", "128", "--report-wait", "0.5", "--robot-timeout", "1.5",
             "--delay-prob", "0.2", "--delay-min", "0.2", "--delay-max", "1.0",
             "--drop-prob", "0.1", "--repeat-prob", "0.1", "--stop-prob", "0.05",
             "--stop-seconds", "3", "--log-dir", str(logs)],
            ros["env"], tmp_path / "out.json")
        rc, out = run_with(reports, fleet, 400)
    finally:
        reports.close()
    assert rc == 0, out[-3000:]
    result = json.loads((tmp_path / "out.json").read_text())
    assert result["world"] == "robots" and result["status"] == "success", out[-2000:]
    # checked from the robots' own reports, independently of the world node
    last = replay(reports.records, n)
    goals = [tuple(g) for g in result["goals"]]
    assert [last.get(k) for k in range(n)] == goals, "not every robot reported on its goal"
    stats = [json.loads(line) for line in (logs / "fake_robots.log").read_text().splitlines()
             if line.startswith("{")]
    assert len(stats) == 4, "four fake-robot processes"
    total = {k: sum(s[k] for s in stats) for k in ("delayed_moves", "stops", "dropped_reports",
                                                   "repeated_reports")}
    assert all(v > 0 for v in total.values()), total
    ex = result["execution"]
    assert ex["arrival_delay_s"]["count"] > 0 and ex["late_arrivals"] > 0
    assert ex["arrival_delay_s"]["max"] >= 0.2
    assert ex["lost"], "a robot that stops for 3 s with a 1.5 s timeout is lost"
    assert all(e["rejoined"] is not None for e in ex["lost"]) and not ex["lost_now"]
    assert "[fleet] robots:" in out and "lost robots [" in out


def test_the_docs_robot_adapter_drives_a_fleet_and_bad_reports_are_survived(ros, helpers,
                                                                             tmp_path):
    """Robots 1..3: docs/examples/robot_adapter.py processes. Robot 0: served from here, with
    every kind of bad report first; an intruder publishes on robot 1's topic for a while and
    a robot the fleet does not have reports too. All counted, the episode still succeeds."""
    from geometry_msgs.msg import PoseStamped

    from mapf_gpt_core.instances import make_instance
    from mapf_gpt_ros.robot_interface import REPORT_QOS, TARGET_QOS, CellGeometry, seconds_stamp

    n = 4
    instance = make_instance("random:8x8:0.15", n, 3)
    obstacle = np.argwhere(instance.grid)[0]
    geometry = CellGeometry()
    reports = Reports(n)
    node = reports.node
    now = lambda: node.get_clock().now().nanoseconds * 1e-9  # noqa: E731
    me = node.create_publisher(PoseStamped, "agent_0/reported_pose", REPORT_QOS)
    unknown = node.create_publisher(PoseStamped, "agent_9/reported_pose", REPORT_QOS)
    state = {"bad_sent": False, "intruder": None, "intruder_until": None, "pose": None}

    def send(pub, row, col, stamp, frame="map", x=None):
        msg = geometry.pose(row, col, seconds_stamp(stamp))
        msg.header.frame_id = frame
        if x is not None:
            msg.pose.position.x = x
        pub.publish(msg)

    def on_target(msg):
        row, col = geometry.cell_of(msg.pose.position.x, msg.pose.position.y)
        t = now()
        if not state["bad_sent"]:
            state["bad_sent"] = True
            send(me, row, col, t, x=-5.0)                               # outside the map
            send(me, int(obstacle[0]), int(obstacle[1]), t)            # on an obstacle
            send(me, row, col, t, frame="odom")                        # another frame
            send(me, row, col, t + 60.0)                               # from the future
            send(me, row, col, t - 600.0)                              # far in the past
        state["pose"] = (row, col)
        send(me, row, col, t)                                          # the good report
        send(me, row, col, t - 0.2)                                    # older than the last

    node.create_subscription(PoseStamped, "agent_0/target", on_target, TARGET_QOS)
    adapters = [subprocess.Popen([sys.executable, str(REPO / "docs/examples/robot_adapter.py"),
                                  "--robot", str(k)], env=ros["env"], cwd=REPO)
                for k in range(1, n)]

    def during():
        t = now()
        if state["pose"] is not None:
            send(me, *state["pose"], t)                                # robot 0's pose stream
            send(unknown, 0, 0, t)
        if state["pose"] is not None and state["intruder"] is None:
            state["intruder"] = node.create_publisher(PoseStamped, "agent_1/reported_pose",
                                                      REPORT_QOS)
            state["intruder_until"] = time.monotonic() + 2.0
        if state["intruder"] is not None and state["intruder_until"] is not None:
            if time.monotonic() < state["intruder_until"]:
                send(state["intruder"], 0, 0, t)
            else:
                node.destroy_publisher(state["intruder"])
                state["intruder_until"] = None

    try:
        fleet = helpers["Fleet"](
            ["--world", "robots", "--agents", str(n), "--map", "random:8x8:0.15", "--seed", "3",
             "--shield", "cs-pibt", "--greedy", "--max-steps", "64", "--report-wait", "1.0",
             "--robot-timeout", "5"], ros["env"], tmp_path / "out.json")
        rc, out = run_with(reports, fleet, 300, during)
    finally:
        for p in adapters:
            p.terminate()
        codes = [p.wait(timeout=20) for p in adapters]
        reports.close()
    assert rc == 0, out[-3000:]
    assert codes == [0] * (n - 1), "the adapter ends cleanly on SIGTERM"
    result = json.loads((tmp_path / "out.json").read_text())
    assert result["status"] == "success", out[-2000:]
    refused = result["execution"]["refused_reports"]
    for reason in ("outside the map", "on an obstacle", "not in frame map",
                   "stamped in the future", "stamped too far in the past",
                   "older than the robot's last report"):
        assert refused.get(reason, 0) >= 1, (reason, refused)
    intruder = (refused.get("a second publisher on the robot's topic", 0)
                + refused.get("from a publisher the graph does not show yet", 0))
    assert intruder >= 1, refused
    assert "/agent_9/reported_pose" in result["execution"]["unknown_robot_topics"]
    # the world's accepted reports: never two robots in one cell
    accepted = [(k, c + 0.5, r + 0.5, s, i) for i, (k, r, c, s) in enumerate(result["reports"])]
    replay(accepted, n)


def has_rotation(before, after):
    """A cycle of robots entering each other's cells (the robots world waits instead)."""
    where = {tuple(p): i for i, p in enumerate(before)}
    nxt = {i: where.get(tuple(after[i])) for i in range(len(before))
           if tuple(after[i]) != tuple(before[i])}
    for start in nxt:
        seen, k = set(), start
        while k is not None and k in nxt and k not in seen:
            seen.add(k)
            k = nxt[k]
        if k == start:
            return True
    return False


@pytest.mark.parametrize("shield,extra", [("none", ["--shards", "0", "--agents-per-process", "4"]),
                                          ("cs-pibt", ["--shards", "2"])])
def test_robots_on_time_follow_the_in_process_rollout(ros, helpers, tmp_path, shield, extra):
    """Robots that report at once: the policy nodes see the same observations as in the
    in-process rollout, so the same decisions and the same trajectory step for step."""
    from mapf_gpt_core.instances import make_instance
    from mapf_gpt_core.policy import Policy
    from mapf_gpt_core.rollout import rollout

    weights = helpers["random_checkpoint"](tmp_path / "random.pt", seed=1)
    n, steps, spec, seed = 8, 24, "random:10x10:0.1", 4
    rc, out, result = helpers["run_fleet"](
        ["--world", "robots", "--fake-robots", "--move-time", "0", "--map", spec,
         "--agents", str(n), "--seed", str(seed), "--max-steps", str(steps),
         "--weights", str(weights), "--greedy", "--shield", shield, *extra],
        ros["env"], tmp_path / "out.json", timeout=300)
    assert rc == 0, out
    reference = rollout(make_instance(spec, n, seed=seed), Policy(str(weights), greedy=True),
                        max_steps=steps, shield=shield)
    ref = reference.trajectory
    rotations = [t for t in range(len(ref) - 1) if has_rotation(ref[t], ref[t + 1])]
    upto = rotations[0] + 1 if rotations else len(ref)
    ours = np.asarray(result["trajectory"])
    np.testing.assert_array_equal(ours[:upto], ref[:upto])
    chosen = reference.actions if reference.policy_actions is None else reference.policy_actions
    np.testing.assert_array_equal(np.asarray(result["policy_actions"])[:upto - 1], chosen[:upto - 1])
    assert np.any(ref[-1] != ref[0]), "the random model must move robots"
    assert result["metrics"]["missed_actions"] == 0


def test_lifelong_robots_on_time_follow_the_in_process_lifelong_rollout(ros, helpers, tmp_path):
    """A lifelong robots world: the same moves, the same goals handed out at the same steps
    and the same throughput as the in-process lifelong rollout; FleetState and the record
    carry the goals reached."""
    from mapf_gpt_core.instances import make_instance
    from mapf_gpt_core.lifelong import GoalGenerator, lifelong_instance
    from mapf_gpt_core.policy import Policy
    from mapf_gpt_core.rollout import rollout

    weights = helpers["random_checkpoint"](tmp_path / "random.pt", seed=1)
    n, steps, spec, seed = 6, 30, "random:8x8:0.1", 2
    rc, out, result = helpers["run_fleet"](
        ["--world", "robots", "--fake-robots", "--move-time", "0", "--map", spec, "--lifelong",
         "--agents", str(n), "--seed", str(seed), "--max-steps", str(steps),
         "--weights", str(weights), "--greedy", "--shield", "cs-pibt"],
        ros["env"], tmp_path / "out.json", timeout=300)
    assert rc == 0, out
    inst = lifelong_instance(make_instance(spec, n, seed=seed), GoalGenerator(seed))
    reference = rollout(inst, Policy(str(weights), greedy=True), max_steps=steps, shield="cs-pibt")
    ref = reference.trajectory
    rotations = [t for t in range(len(ref) - 1) if has_rotation(ref[t], ref[t + 1])]
    upto = rotations[0] + 1 if rotations else len(ref)
    np.testing.assert_array_equal(np.asarray(result["trajectory"])[:upto], ref[:upto])
    changes = result["lifelong"]["goal_changes"]
    assert sorted(c for c in changes if c[0] < upto) == \
        sorted(c for c in reference.goal_changes if c[0] < upto)
    assert reference.metrics["goals_reached"] > n, "robots must reach goals, some more than once"
    assert result["status"] == "truncated"
    m = result["metrics"]
    assert sum(result["lifelong"]["goals_reached"]) == m["goals_reached"] == len(changes)
    assert m["avg_throughput"] == pytest.approx(m["goals_reached"] / steps)
    if not rotations:
        assert m["goals_reached"] == reference.metrics["goals_reached"]


def test_the_docs_show_the_adapter_as_it_is_in_the_example_file():
    doc = (REPO / "docs" / "ROS.md").read_text()
    section = doc.split("## Driving real robots", 1)[1]
    block = section.split("```python\n", 1)[1].split("```", 1)[0]
    assert block.startswith("class RobotAdapter(Node):")
    assert block in (REPO / "docs" / "examples" / "robot_adapter.py").read_text()


@pytest.mark.parametrize("argv,message", [
    (["fleet", "--fake-robots"], "--fake-robots needs --world robots"),
    (["fleet", "--world", "robots", "--robot-timeout", "0"], "robot_timeout must be > 0"),
    (["fake-robots", "--delay-prob", "2"], "delay_prob must be a probability"),
    (["fake-robots", "--agents", "4", "--first-id", "5"], "not within 0..3"),
    (["fleet", "--world", "robots", "--lifelong", "--max-steps", "0"],
     "--max-steps 0 (until stopped) runs with --world simulator only"),
    (["fleet", "--world", "robots", "--lifelong", "--stream", "/tmp/steps.jsonl"],
     "--stream runs with --world simulator only"),
])
def test_bad_robot_options_are_one_line_errors(argv, message):
    proc = subprocess.run([sys.executable, "-m", "mapf_gpt_core.cli", *argv], cwd=REPO,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert message in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr


def test_the_fleet_plan_starts_the_world_node_and_passes_fake_robot_options_through():
    from mapf_gpt_ros import FleetConfig
    from mapf_gpt_ros.fleet_plan import plan_fleet

    plan = plan_fleet(FleetConfig(map="random:8x8:0.1", agents=4, seed=5, world="robots",
                                  fake_robots=True, fake_robot_processes=2, delay_prob=0.25,
                                  stop_prob=0.05, robot_timeout=1.5, namespace="/bots"))
    try:
        world = next(p for p in plan.processes if p.role == "simulator").argv
        robots = next(p for p in plan.processes if p.role == "robots").argv
    finally:
        plan.discard()
    assert world[2] == "mapf_gpt_ros.world_node"
    assert world[world.index("--robot-timeout") + 1] == "1.5"
    assert robots[2] == "mapf_gpt_ros.fake_robots"
    for flag, value in (("--agents", "4"), ("--seed", "5"), ("--namespace", "/bots"),
                        ("--processes", "2"), ("--delay-prob", "0.25"), ("--stop-prob", "0.05")):
        assert robots[robots.index(flag) + 1] == value, flag
