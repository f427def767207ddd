"""Bad input from the ROS graph is a clear line or a counted rejection, never a stalled fleet:
a subscriber with an incompatible QoS, a remap that makes two topics one, a pose in another
frame. (A /clock that jumps back: clock_watch.py, one warning per jump.)"""
from __future__ import annotations

import subprocess
import sys
import time

import pytest

pytestmark = pytest.mark.ros


def test_a_remap_that_makes_two_topics_one_is_refused(ros):
    out = subprocess.run([sys.executable, "-m", "mapf_gpt_ros.simulator_node", "--map", "empty:4x4",
                          "--agents", "2", "--ros-args", "-r", "fleet/actions:=fleet/state"],
                         env=ros["env"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2, out.stdout + out.stderr
    assert "remapping makes fleet/state and fleet/actions the same topic /fleet/state" in out.stderr


def test_a_pose_in_another_frame_is_refused():
    from geometry_msgs.msg import PoseArray

    from mapf_gpt_ros.conversions import MessageError
    from mapf_gpt_ros.geometry import read_pose_array

    msg = PoseArray()
    msg.header.frame_id = "odom"
    with pytest.raises(MessageError, match="frame 'odom', expected 'map'"):
        read_pose_array(msg)


def test_an_incompatible_subscriber_is_named_and_the_fleet_runs_on(ros, helpers, tmp_path):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from mapf_gpt_msgs.msg import FleetState

    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("demanding_subscriber", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    # fleet/state is volatile: a transient-local reader can never match it
    wants_history = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                               durability=DurabilityPolicy.TRANSIENT_LOCAL)
    received = []
    node.create_subscription(FleetState, "/fleet/state", received.append, wants_history)
    weights = helpers["random_checkpoint"](tmp_path / "w.pt")
    try:
        fleet = helpers["Fleet"](["--map", "empty:6x6", "--agents", "2", "--max-steps", "12",
                                  "--step-period", "0.25", "--weights", str(weights),
                                  "--log-dir", str(tmp_path / "logs"), "--domain-id", str(ros["domain"])],
                                 ros["env"], tmp_path / "out.json")
        deadline = time.monotonic() + 240
        while fleet.proc.poll() is None and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)  # (our node is alive and discoverable)
        rc, out = fleet.wait()
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)
    assert rc == 0, out
    result = fleet.result()
    assert result["metrics"]["missed_actions"] == 0 and received == []
    assert result["incompatible_qos_subscribers"].get("fleet/state", 0) >= 1
    log = (tmp_path / "logs" / "simulator.log").read_text()
    assert "/fleet/state: a subscriber asks for a QoS this publisher cannot give (DURABILITY)" in log


def test_a_clock_that_jumps_back_is_counted_and_said(ros):
    import rclpy
    from builtin_interfaces.msg import Time
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rosgraph_msgs.msg import Clock

    from mapf_gpt_ros import qos
    from mapf_gpt_ros.clock_watch import ClockWatch

    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("sim_time_user", context=context,
                             parameter_overrides=[Parameter("use_sim_time", value=True)])
    source = rclpy.create_node("clock_source", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    executor.add_node(source)
    watch = ClockWatch(node)
    pub = source.create_publisher(Clock, qos.CLOCK_TOPIC, qos.CLOCK_QOS)
    try:
        def clock_is(sec: int) -> bool:
            return node.get_clock().now().nanoseconds == sec * 10**9

        for sec in (10, 4):  # forward, then back
            deadline = time.monotonic() + 30
            while not clock_is(sec) and time.monotonic() < deadline:
                pub.publish(Clock(clock=Time(sec=sec)))
                executor.spin_once(timeout_sec=0.05)
            assert clock_is(sec), f"the sim-time clock never showed {sec} s"
        assert watch.jumps_back == 1
    finally:
        node.destroy_node()
        source.destroy_node()
        rclpy.shutdown(context=context)
