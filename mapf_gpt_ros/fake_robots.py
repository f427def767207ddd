"""`mapf-gpt fake-robots`: processes that behave like real robots for a robots-world fleet.

Serves robots 0..N-1 of the fleet in namespace NS over DDS, the way a robot adapter would
(docs/ROS.md, "Driving real robots"): each robot takes its targets from `agent_<k>/target`
and reports on `agent_<k>/reported_pose` (PoseStamped in frame map, stamped at the moment it
got there), with the behaviour of mapf_gpt_core.fake_robots.FakeRobots: moves after a random
delay (--delay-prob), drops (--drop-prob) or repeats (--repeat-prob) reports, sometimes stops
(--stop-prob), and reports where it is every --heartbeat seconds. A robot stands nowhere until
its first target (the world sends each robot its start cell first); the cell geometry
(resolution and origin) comes from NS/map. With --processes P the robots are served by P
processes (contiguous ranges of ids). It ends on Ctrl-C / SIGTERM, or a few seconds after the
fleet's NS/fleet/result, printing what it did (delayed moves, stops, dropped and repeated
reports).
"""
from __future__ import annotations

import dataclasses
import json
import signal
import subprocess
import sys
import time
from dataclasses import dataclass

import numpy as np

from mapf_gpt_core.errors import OptionError
from mapf_gpt_core.config import add_options, from_args, option
from mapf_gpt_core.fake_robots import FakeRobotOptions

DESCRIPTION = __doc__


@dataclass
class FakeRobotServing:
    """Which robots, on which fleet (`mapf-gpt fake-robots` options besides the behaviour)."""

    agents: int = option(16, "number of robots of the fleet (robot ids 0..N-1)")
    seed: int = option(0, "seed of the robots' delays, drops, repeats and stops")
    namespace: str | None = option(None, "the fleet's ROS namespace (default: /)")
    domain_id: int | None = option(None, "ROS_DOMAIN_ID of the fleet (default: $ROS_DOMAIN_ID or 0)")
    allow_network: bool = option(False, "let DDS use real network interfaces (default: loopback only)")
    processes: int = option(1, "serve the robots from this many processes")
    first_id: int = option(0, "serve robots first_id.. only (with --last-id; what --processes uses)")
    last_id: int | None = option(None, "last robot id served (default: agents - 1)")
    linger: float = option(3.0, "seconds to keep serving after the fleet's result arrives")

    def __post_init__(self):
        if self.agents < 1:
            raise OptionError(f"--agents must be >= 1, got {self.agents}")
        if self.processes < 1:
            raise OptionError(f"--processes must be >= 1, got {self.processes}")
        last = self.agents - 1 if self.last_id is None else self.last_id
        if not 0 <= self.first_id <= last < self.agents:
            raise OptionError(f"robot ids {self.first_id}..{last} are not within 0..{self.agents - 1}")


def add_arguments(parser) -> None:
    add_options(parser, FakeRobotServing)
    g = parser.add_argument_group("behaviour")
    add_options(g, FakeRobotOptions)


def _serve(serving: FakeRobotServing, behaviour: FakeRobotOptions) -> int:
    import rclpy
    from nav_msgs.msg import OccupancyGrid
    from geometry_msgs.msg import PoseStamped
    from rclpy.node import Node

    from mapf_gpt_core.fake_robots import FakeRobots
    from mapf_gpt_msgs.msg import EpisodeResult
    from mapf_gpt_ros import qos
    from mapf_gpt_ros.environment import apply_fleet_environment
    from mapf_gpt_ros.naming import agent_topic, fleet_namespace
    from mapf_gpt_ros.robot_interface import (FRAME_ID, REPORT_QOS, REPORT_TOPIC, TARGET_QOS,
                                              TARGET_TOPIC, CellGeometry, seconds_stamp)
    from mapf_gpt_ros.signals import init_ros, shutdown_ros

    apply_fleet_environment(domain_id=serving.domain_id, allow_network=serving.allow_network)
    namespace = fleet_namespace(serving.namespace)
    lo = serving.first_id
    hi = (serving.agents - 1 if serving.last_id is None else serving.last_id) + 1
    ids = np.arange(lo, hi)
    stop = init_ros("fake_robots", ["--ros-args", "-r", f"__ns:={namespace}"])
    node = Node(f"fake_robots_{lo}")
    robots = FakeRobots(np.full((len(ids), 2), -1), behaviour, seed=serving.seed + lo)
    state = {"geometry": None, "result_at": None}
    inbox: list[tuple[int, float, float]] = []

    def on_map(msg):
        o = msg.info.origin.position
        state["geometry"] = CellGeometry(float(msg.info.resolution), float(o.x), float(o.y))

    def on_result(_msg):
        if state["result_at"] is None:
            state["result_at"] = time.monotonic()

    node.create_subscription(OccupancyGrid, qos.MAP_TOPIC, on_map, qos.MAP_QOS)
    node.create_subscription(EpisodeResult, qos.RESULT_TOPIC, on_result, qos.RESULT_QOS)
    pubs = [node.create_publisher(PoseStamped, agent_topic(int(k), None, REPORT_TOPIC), REPORT_QOS)
            for k in ids]
    for j, k in enumerate(ids):
        node.create_subscription(
            PoseStamped, agent_topic(int(k), None, TARGET_TOPIC),
            lambda msg, j=j: inbox.append((j, msg.pose.position.x, msg.pose.position.y)), TARGET_QOS)
    clock = node.get_clock()
    try:
        while not stop.requested:
            rclpy.spin_once(node, timeout_sec=0.01)
            geometry = state["geometry"]
            if geometry is None:
                continue
            now = clock.now().nanoseconds * 1e-9
            if inbox:
                batch, inbox[:] = list(inbox), []
                js = np.array([b[0] for b in batch], dtype=np.int64)
                cells = np.array([geometry.cell_of(b[1], b[2]) for b in batch], dtype=np.int64)
                robots.command(js, cells, now)
            js, cells, stamps = robots.poll(now)
            for j, (r, c), s in zip(js.tolist(), cells.tolist(), stamps.tolist()):
                msg = geometry.pose(r, c, seconds_stamp(s))
                msg.header.frame_id = FRAME_ID
                pubs[j].publish(msg)
            if state["result_at"] is not None and time.monotonic() - state["result_at"] > serving.linger:
                break
    finally:
        print(json.dumps({"robots": [int(lo), int(hi - 1)], **robots.stats()}), flush=True)
        node.destroy_node()
        shutdown_ros()
    return 0


def main(args) -> int:
    try:
        serving = from_args(FakeRobotServing, args)
        behaviour = from_args(FakeRobotOptions, args)
    except OptionError as exc:
        print(f"mapf-gpt fake-robots: {exc}", file=sys.stderr)
        return 2
    if serving.processes == 1:
        try:
            return _serve(serving, behaviour)
        except ValueError as exc:  # a domain id or namespace that ROS refuses
            print(f"mapf-gpt fake-robots: {exc}", file=sys.stderr)
            return 2
    bounds = np.linspace(0, serving.agents, min(serving.processes, serving.agents) + 1).round()
    children = []
    for a, b in zip(bounds[:-1].astype(int), bounds[1:].astype(int)):
        if b <= a:
            continue
        part = dataclasses.replace(serving, processes=1, first_id=int(a), last_id=int(b - 1))
        children.append(subprocess.Popen([sys.executable, "-m", "mapf_gpt_ros.fake_robots",
                                          *flags_of(part), *flags_of(behaviour)]))
    stopping = {"sig": None}

    def forward(signum, _frame):
        stopping["sig"] = signum
        for c in children:
            if c.poll() is None:
                c.send_signal(signal.SIGTERM)
    old = {s: signal.signal(s, forward) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        codes = [c.wait() for c in children]
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    return 0 if all(c == 0 for c in codes) else 1


def flags_of(obj) -> list[str]:
    out = []
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        flag = "--" + f.name.replace("_", "-")
        if isinstance(v, bool):
            out += [flag] if v else []
        elif v is not None:
            out += [flag, str(v)]
    return out


def _standalone(argv=None) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="fake_robots", description=DESCRIPTION,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(parser)
    return main(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(_standalone())
