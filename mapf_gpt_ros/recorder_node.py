"""The recorder node: turns map and fleet/state into a headless Rerun recording (.rrd).

It streams every step as it arrives (mapf_gpt_core.recording.EpisodeRecorder: map, goals,
agents per step, per-step counters) into a temporary file beside the output, readable while
the episode runs; when the simulator publishes the final state it adds the trajectories and
the episode's metrics (from /fleet/result), renames the file into place and exits.
SIGINT/SIGTERM close and rename it too once the final state was seen. A recording that never
saw it (the simulator died) does not replace the output: an old file there stays whole, the
partial stream is kept beside it as NAME.incomplete.rrd, and the node exits 1. A write that
fails (full or read-only disk) removes the temporary and exits 2.
Steps that arrive before /map are held back until it comes. /map, /fleet/state and
/fleet/result count only from the fleet's simulator (publisher_registry.SenderGate): a
forged final state cannot end the recording.
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass

import numpy as np
from rclpy.node import Node

from mapf_gpt_core.config import option
from mapf_gpt_core.errors import OptionError
from mapf_gpt_core.fileio import OutputError
from mapf_gpt_msgs.msg import EpisodeResult, FleetState
from mapf_gpt_ros import conversions as conv
from mapf_gpt_ros import qos
from mapf_gpt_ros.nodecli import NodeCommand, params_of, to_options
from mapf_gpt_ros.publisher_registry import MatchCounter, SenderGate
from mapf_gpt_ros.signals import StopSignals, init_ros, shutdown_ros
from nav_msgs.msg import OccupancyGrid


@dataclass
class RecorderOptions:
    output: str = option("fleet.rrd", "the Rerun recording to write")
    app_id: str = option("mapf_gpt_fleet", "Rerun application id of the recording")
    exit_on_episode_end: bool = option(True, "close the file and exit once the final "
                                             "/fleet/state arrives")
    result_timeout: float = option(3.0, "seconds to wait for /fleet/result after the final state")


COMMAND = NodeCommand(prog="recorder_node", description=__doc__.split("\n\n")[0],
                      params=params_of(RecorderOptions))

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
            if state["status"] != FleetState.STATUS_RUNNING:
                self.final_status = state["status"]
            return
        from mapf_gpt_core.recording import EpisodeRecorder

        if self.recorder is None:
            self.recorder = EpisodeRecorder(self.path, self.grid, state["goals"], app_id=self.app_id)
        self.recorder.log_step(state["step"], state["positions"], state["goals"],
                               scalars={k: float(state[k]) for k in ROS_COUNTERS})
        self.last_step = state["step"]
        self.steps += 1
        if state["status"] != FleetState.STATUS_RUNNING:
            self.final_status = state["status"]

    def close(self, metrics: dict | None = None) -> bool:
        """Finish the file: over the output when the episode's final state was seen, else
        beside it as `incomplete_path` (False when nothing was recorded)."""
        if self.recorder is None:
            return False
        self.recorder.close(metrics, None if self.final_status is not None else incomplete_path(self.path))
        return True


def incomplete_path(path: str) -> str:
    """Where a recording without the episode's end goes: NAME.incomplete.rrd beside NAME.rrd."""
    import os

    stem, suffix = os.path.splitext(path)
    return f"{stem}.incomplete{suffix or '.rrd'}"


class RecorderNode(Node):
    """`RecorderNode(flags)`: follows /map, /fleet/state and /fleet/result into
    `self.recording` (a StreamingRecording) and `self.result` (the episode's metrics)."""

    def __init__(self, flags: dict, **node_kwargs):
        super().__init__("recorder", parameter_overrides=COMMAND.overrides_for(flags),
                         **node_kwargs)
        self.options = to_options(RecorderOptions, COMMAND.declare(self))
        self.recording = StreamingRecording(self.options.output, self.options.app_id)
        self.result: dict = {}
        self.matches = MatchCounter()
        self.gates = {kind: SenderGate(self, self.create_subscription(
            *args, event_callbacks=self.matches.callbacks(kind)), matches=self.matches, key=kind,
            strict=False)  # a recording that misses the simulator's steps is worse than none
            for kind, args in (
            ("map", (OccupancyGrid, qos.MAP_TOPIC, self._on_map, qos.MAP_QOS)),
            ("state", (FleetState, qos.FLEET_STATE_TOPIC, self._on_state, qos.STATE_QOS)),
            ("result", (EpisodeResult, qos.RESULT_TOPIC, self._on_result, qos.RESULT_QOS)))}

    def _refused(self, kind: str) -> bool:
        why = self.gates[kind].refusal()
        if why is not None:
            self.get_logger().warning(f"ignored {kind} message: {why}", throttle_duration_sec=5.0)
        return why is not None

    def _on_map(self, msg) -> None:
        if self._refused("map"):
            return
        try:
            self.recording.set_map(conv.occupancy_to_grid(msg))
        except conv.MessageError as exc:
            self.get_logger().warning(f"ignored map: {exc}")

    def _on_state(self, msg) -> None:
        if self._refused("state"):
            return
        try:
            self.recording.add(conv.read_fleet_state(msg))
            if msg.status != FleetState.STATUS_RUNNING:
                self.get_logger().info(f"final state at step {msg.step} (status {msg.status})")
        except conv.MessageError as exc:
            self.get_logger().warning(f"ignored fleet state: {exc}")

    def _on_result(self, msg) -> None:
        if self._refused("result"):
            return
        self.result = conv.read_episode_result(msg)

    def run(self, executor, stop: StopSignals) -> int:
        recording, options = self.recording, self.options
        while not stop.requested:
            executor.spin_once(timeout_sec=0.1)
            if options.exit_on_episode_end and recording.final_status is not None:
                break
        deadline = time.monotonic() + float(options.result_timeout)
        while not stop.requested and not self.result and recording.final_status is not None \
                and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        if recording.recorder is None:
            why = "no /map received" if recording.pending else "no /fleet/state received"
            self.get_logger().error(f"{why}: nothing recorded")
            return 1
        recording.close(self.result or None)
        if recording.final_status is None:
            self.get_logger().error(
                f"the episode did not end (no final /fleet/state): {options.output} is left as it "
                f"was; the {recording.steps} steps recorded are in {incomplete_path(options.output)}")
            return 1
        self.get_logger().info(f"wrote {options.output} ({recording.steps} steps)")
        return 0


def main(argv: list[str] | None = None) -> int:
    flags, ros_args = COMMAND.parse(argv)
    from rclpy.executors import SingleThreadedExecutor

    stop = init_ros("recorder_node", ros_args)
    node = None
    try:
        try:
            node = RecorderNode(flags)
        except OptionError as exc:
            print(f"recorder_node: {exc}", file=sys.stderr)
            return 2
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        try:
            return node.run(executor, stop)
        except OSError as exc:  # the recording cannot be written (folder, disk, permissions)
            why = exc if isinstance(exc, OutputError) else f"cannot write {node.options.output}: {exc}"
            print(f"recorder_node: {why}", file=sys.stderr)
            return 2
    finally:
        if node is not None:
            node.destroy_node()
        shutdown_ros()


if __name__ == "__main__":
    sys.exit(main())
