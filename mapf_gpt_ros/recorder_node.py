"""The recorder node: turns /map and /fleet/state into a headless Rerun recording (.rrd).

It keeps every step's positions (deduplicated by step number) and, when the simulator
publishes the final state (or on SIGINT/SIGTERM), writes the map, the agents, their goals,
their trajectories and the per-step counters with mapf_gpt_core.recording, then exits. Steps
that never arrived are filled with the last known positions and reported.
"""
from __future__ import annotations

import inspect
import signal
import sys
import time

import numpy as np

from mapf_gpt_ros.nodecli import NodeCommand, Param

COMMAND = NodeCommand(
    prog="mapf-gpt-recorder-node",
    description=__doc__.split("\n\n")[0],
    params=[
        Param("output", "fleet.rrd", "the Rerun recording to write"),
        Param("app_id", "mapf_gpt_fleet", "Rerun application id of the recording"),
        Param("exit_on_episode_end", True, "write and exit once the final /fleet/state arrives"),
        Param("map_timeout", 30.0, "seconds to wait for /map after the final state before giving up"),
    ],
)


class FleetLog:
    """Per-step fleet states, ROS-free, so it is testable on its own."""

    def __init__(self):
        self.states: dict[int, dict] = {}
        self.final_status = None

    def add(self, state: dict) -> None:
        self.states[state["step"]] = state
        if state["status"] != 0:
            self.final_status = state["status"]

    def arrays(self) -> dict:
        """trajectory (T+1, N, 2), goals (N, 2), counters per step, and the gaps filled."""
        if not self.states:
            raise ValueError("no fleet state was received")
        steps = sorted(self.states)
        last = steps[-1]
        n = self.states[steps[0]]["positions"].shape[0]
        trajectory = np.zeros((last + 1, n, 2), dtype=np.int64)
        counters = {k: np.zeros(last + 1) for k in
                    ("on_goal", "missed_actions", "rejected_messages", "late_messages", "step_latency_ms")}
        missing = []
        current = self.states[steps[0]]
        for t in range(last + 1):
            if t in self.states:
                current = self.states[t]
            else:
                missing.append(t)
            trajectory[t] = current["positions"]
            counters["on_goal"][t] = int(current["on_goal"].sum())
            for k in ("missed_actions", "rejected_messages", "late_messages", "step_latency_ms"):
                counters[k][t] = current[k]
        return {"trajectory": trajectory, "goals": self.states[last]["goals"],
                "counters": counters, "missing_steps": missing}


def write(path: str, grid: np.ndarray, log: FleetLog, app_id: str) -> list[int]:
    from mapf_gpt_core.recording import write_recording

    data = log.arrays()
    kwargs = {}
    params = inspect.signature(write_recording).parameters
    # Pass the per-step counters where the core writer takes them (name varies by version).
    for name in ("scalars", "counters", "per_step"):
        if name in params:
            kwargs[name] = data["counters"]
            break
    write_recording(path, grid, data["trajectory"], data["goals"], app_id=app_id, **kwargs)
    return data["missing_steps"]


def main(argv: list[str] | None = None) -> int:
    overrides, ros_args = COMMAND.parse(argv)
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.signals import SignalHandlerOptions

    from mapf_gpt_msgs.msg import FleetState
    from nav_msgs.msg import OccupancyGrid

    from mapf_gpt_ros import conversions as conv
    from mapf_gpt_ros import qos

    rclpy.init(args=["mapf-gpt-recorder-node", *ros_args], signal_handler_options=SignalHandlerOptions.NO)
    stop = {"flag": False}

    def on_signal(signum, _frame):
        stop["flag"] = True
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    node = Node("mapf_gpt_recorder")
    try:
        p = COMMAND.declare(node, overrides)
        log = FleetLog()
        grid = {"value": None}

        def on_map(msg):
            grid["value"] = conv.occupancy_to_grid(msg)

        def on_state(msg):
            try:
                log.add(conv.read_fleet_state(msg))
            except conv.MessageError as exc:
                node.get_logger().warning(f"ignored fleet state: {exc}")

        node.create_subscription(OccupancyGrid, qos.MAP_TOPIC, on_map, qos.MAP_QOS)
        node.create_subscription(FleetState, qos.FLEET_STATE_TOPIC, on_state, qos.STATE_QOS)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while not stop["flag"]:
            executor.spin_once(timeout_sec=0.1)
            if p["exit_on_episode_end"] and log.final_status is not None:
                break
        deadline = time.monotonic() + float(p["map_timeout"])
        while grid["value"] is None and time.monotonic() < deadline and log.states:
            executor.spin_once(timeout_sec=0.1)
        if not log.states:
            node.get_logger().error("no /fleet/state received: nothing to record")
            return 1
        if grid["value"] is None:
            node.get_logger().error("no /map received: cannot write the recording")
            return 1
        missing = write(p["output"], grid["value"], log, p["app_id"])
        if missing:
            node.get_logger().warning(f"{len(missing)} steps never arrived (filled with the last "
                                      f"positions), e.g. {missing[:5]}")
        node.get_logger().info(f"wrote {p['output']} ({len(log.states)} steps)")
        return 0
    except Exception as exc:
        print(f"mapf-gpt-recorder-node: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    finally:
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


if __name__ == "__main__":
    sys.exit(main())
