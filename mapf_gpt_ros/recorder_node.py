"""The recorder node: turns /map and /fleet/state into a headless Rerun recording (.rrd).

It streams every step into the file as it arrives (mapf_gpt_core.recording.EpisodeRecorder:
map, goals, agents per step, per-step counters), so an interrupted fleet still leaves a
readable recording; when the simulator publishes the final state it adds the trajectories and
the episode's metrics (from /fleet/result) and exits. SIGINT/SIGTERM close the file cleanly.
Steps that arrive before /map are held back until it comes.
"""
from __future__ import annotations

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
        Param("exit_on_episode_end", True, "close the file and exit once the final /fleet/state arrives"),
        Param("result_timeout", 3.0, "seconds to wait for /fleet/result after the final state"),
    ],
)

ROS_COUNTERS = ("missed_actions", "rejected_messages", "late_messages", "step_latency_ms")


class StreamingRecording:
    """Fleet states -> EpisodeRecorder, in step order, ROS-free (testable on its own)."""

    def __init__(self, path: str, app_id: str):
        self.path, self.app_id = path, app_id
        self.grid = None
        self.recorder = None
        self.pending: list[dict] = []
        self.last_step = -1
        self.steps = 0
        self.final_status = None
        self.duplicates = 0

    def set_map(self, grid: np.ndarray) -> None:
        if self.grid is None:
            self.grid = grid
            pending, self.pending = self.pending, []
            for state in pending:
                self.add(state)

    def add(self, state: dict) -> None:
        if self.grid is None:
            self.pending.append(state)
            return
        if state["step"] <= self.last_step:
            self.duplicates += 1  # the final state repeats the last step
            if state["status"] != 0:
                self.final_status = state["status"]
            return
        from mapf_gpt_core.recording import EpisodeRecorder

        if self.recorder is None:
            self.recorder = EpisodeRecorder(self.path, self.grid, state["goals"], app_id=self.app_id)
        self.recorder.log_step(state["step"], state["positions"], state["goals"],
                               scalars={k: float(state[k]) for k in ROS_COUNTERS})
        self.last_step = state["step"]
        self.steps += 1
        if state["status"] != 0:
            self.final_status = state["status"]

    def close(self, metrics: dict | None = None) -> bool:
        if self.recorder is None:
            return False
        self.recorder.close(metrics)
        return True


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
    recording = None
    try:
        from mapf_gpt_msgs.msg import EpisodeResult

        p = COMMAND.declare(node, overrides)
        recording = StreamingRecording(p["output"], p["app_id"])
        result = {}

        def on_map(msg):
            recording.set_map(conv.occupancy_to_grid(msg))

        def on_state(msg):
            try:
                recording.add(conv.read_fleet_state(msg))
            except conv.MessageError as exc:
                node.get_logger().warning(f"ignored fleet state: {exc}")

        def on_result(msg):
            result.update(status=int(msg.status), ISR=msg.isr, CSR=msg.csr, SoC=msg.soc,
                          makespan=msg.makespan, ep_length=msg.episode_length,
                          missed_actions=msg.missed_actions, rejected_messages=msg.rejected_messages,
                          late_messages=msg.late_messages,
                          mean_step_latency_ms=msg.mean_step_latency_ms)

        node.create_subscription(OccupancyGrid, qos.MAP_TOPIC, on_map, qos.MAP_QOS)
        node.create_subscription(FleetState, qos.FLEET_STATE_TOPIC, on_state, qos.STATE_QOS)
        node.create_subscription(EpisodeResult, qos.RESULT_TOPIC, on_result, qos.RESULT_QOS)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while not stop["flag"]:
            executor.spin_once(timeout_sec=0.1)
            if p["exit_on_episode_end"] and recording.final_status is not None:
                break
        deadline = time.monotonic() + float(p["result_timeout"])
        while not stop["flag"] and not result and recording.final_status is not None \
                and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        if recording.recorder is None:
            why = "no /map received" if recording.pending else "no /fleet/state received"
            node.get_logger().error(f"{why}: nothing recorded")
            return 1
        recording.close(result or None)
        node.get_logger().info(f"wrote {p['output']} ({recording.steps} steps)")
        return 0
    except Exception as exc:
        print(f"mapf-gpt-recorder-node: {type(exc).__name__}: {exc}", file=sys.stderr)
        if recording is not None:
            try:
                recording.close()
            except Exception:
                pass
        return 2
    finally:
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


if __name__ == "__main__":
    sys.exit(main())
