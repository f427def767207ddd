"""The robots world node: the fleet's world as real robots report it (`mapf-gpt fleet --world robots`).

It serves the policy nodes exactly as the simulator node does (same observation and action
topics, fleet/actions, fleet/state, fleet/result, the output JSON), but it owns no simulated
world: robot k reports where it is on `agent_<k>/reported_pose` (geometry_msgs/PoseStamped,
frame `map`, stamped when it got there; snapped to a cell with the map's resolution and origin)
and receives its next cell on `agent_<k>/target` (PoseStamped, the cell's centre). The work is
mapf_gpt_core.robot_world.RobotWorld (observations from reported cells, the episode's shield,
delay-tolerant execution with an action dependency graph); this node moves messages and time.

Per step: publish the observations of the reported state, collect the actions, decide, then
send every target whose dependencies are reported done, as soon as they are, and wait up to
`report_wait` seconds for the robots sent this step; robots still on their way keep their
cells and the next step is decided without them. A robot silent for `robot_timeout` seconds is
lost (its cells stay blocked, the others route around it) and rejoins when it reports again.

Lifelong (`--lifelong`, a step limit needed): a robot scores when it reports arriving on its
goal and gets its next one (RobotWorld's rule); the record's `lifelong` part lists them.

Refused and counted (the robot's last good state kept, one log line per reason and robot):
a pose outside the map or on an obstacle, in another frame, stamped in the future or too far
in the past or before the robot's last report, of a cell the robot was not sent to; every
report on a robot's topic while a second publisher is there (its one publisher is registered
by GID, as the simulator registers action publishers: rclpy does not say which writer sent a
message, so while two are there no report can be trusted and the robot is held, then lost,
and rejoins once the second publisher is gone); a `reported_pose` topic of a robot the fleet does not
have is counted and logged once.
"""
from __future__ import annotations

import math
import re
import sys
import time

import numpy as np
from geometry_msgs.msg import PoseStamped

from mapf_gpt_core.errors import OptionError
from mapf_gpt_core.episode import RolloutResult
from mapf_gpt_core.robot_world import ExecutionOptions, RobotWorld, check_report
from mapf_gpt_msgs.msg import FleetState
from mapf_gpt_ros import simulator_node as sim
from mapf_gpt_ros.naming import agent_topic
from mapf_gpt_ros.geometry import parse_origin
from mapf_gpt_ros.nodecli import NodeCommand, params_of, to_options
from mapf_gpt_ros.publisher_registry import MatchCounter, PublisherRegistry
from mapf_gpt_ros.robot_interface import (FRAME_ID, REPORT_QOS, REPORT_TOPIC, TARGET_QOS,
                                          TARGET_TOPIC, CellGeometry, stamp_seconds)

EXECUTION_PARAMS = params_of(ExecutionOptions)
COMMAND = NodeCommand(
    prog="world_node",
    description=__doc__.split("\n\n")[0],
    params=list(sim.COMMAND.params) + EXECUTION_PARAMS,
)
FOREIGN_FRAME, SECOND_PUBLISHER = "not in frame map", "a second publisher on the robot's topic"
UNSEEN_PUBLISHER = "from a publisher the graph does not show yet"


class RobotWorldNode(sim.SimulatorNode):
    node_name = "world"
    command = COMMAND

    def __init__(self, flags: dict, **node_kwargs):
        super().__init__(flags, **node_kwargs)
        values = {p.name: p.to_python(self.get_parameter(p.name).value) for p in EXECUTION_PARAMS}
        try:
            self.execution = to_options(ExecutionOptions, values)
        except OptionError as exc:
            raise OptionError(str(exc)) from None
        if self.lifelong.lifelong and int(self.instance_options.max_steps) == 0:
            raise OptionError("max_steps 0 (until stopped) is for the simulated world: the "
                              "robots world keeps its episode's log, give it a step limit")
        if self.lifelong_fleet.stream:
            raise OptionError("stream is for the simulated world: the robots world writes "
                              "every step in its output")
        if self.get_parameter("use_sim_time").value:
            raise OptionError("the robots world runs on the robots' clock (their stamps are "
                                 "wall time): --use-sim-time is for the simulated world")
        n = self.num_agents
        origin = parse_origin(self.options.origin)  # SimulatorOptions.origin: "x,y" metres
        self.geometry = CellGeometry(self.options.cell_size, float(origin[0]), float(origin[1]))
        self.target_pubs = [self.create_publisher(PoseStamped, agent_topic(k, n, TARGET_TOPIC),
                                                  TARGET_QOS) for k in range(n)]
        self.report_matches = MatchCounter()
        self.report_subs = [self.create_subscription(
            PoseStamped, agent_topic(k, n, REPORT_TOPIC),
            lambda msg, k=k: self._on_report(k, msg), REPORT_QOS,
            event_callbacks=self.report_matches.callbacks(k)) for k in range(n)]
        # each robot's one publisher, registered by its GID from the graph (rclpy does not
        # say who sent a message): while another is on the topic, its reports are refused
        # (a robot whose publisher is gone comes back only if named in the vouch file)
        self.report_registry = PublisherRegistry(self, self.report_subs,
                                                 vouch_file=self.node_options.vouch_file or None,
                                                 matches=self.report_matches)
        self.world = None
        self.reports: list[tuple[int, int, int, float]] = []
        self.report_log: list[list] = []             # every accepted report (the output JSON)
        self.last_stamp = np.full(n, -math.inf)
        self.logged: set = set()
        self.unknown_topics: set = set()
        self.early_refusals: dict[str, int] = {}
        self._last_scan = 0.0

    def warm_up(self) -> None:
        super().warm_up()
        w = RobotWorld(self.instance, 2, self.shield)
        w.observe()
        w.decide(np.zeros(self.instance.num_agents, np.int64))
        w.report([0], [self.instance.starts[0]], [0.0], 0.0)
        w.update(0.0)

    # ------------------------------------------------------------------ reports
    def now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _log_once(self, key, text: str) -> None:
        if key not in self.logged:
            self.logged.add(key)
            self.get_logger().warning(text + " (logged once per robot and reason; all are counted)")

    def _refuse(self, k: int, reason: str, detail: str = "") -> None:
        if self.world is not None:
            self.world.refuse(reason)
        else:  # before the episode: counted the same way once it starts
            self.early_refusals[reason] = self.early_refusals.get(reason, 0) + 1
        self._log_once((k, reason), f"refused a report of robot {k}: {reason}{detail}")

    def _on_report(self, k: int, msg) -> None:
        why = self.report_registry.refusal(k)
        if why is not None:
            reason = SECOND_PUBLISHER if "unregistered" in why else UNSEEN_PUBLISHER
            return self._refuse(k, reason, f" ({why})")
        if msg.header.frame_id != FRAME_ID:
            return self._refuse(k, FOREIGN_FRAME, f" ({msg.header.frame_id!r})")
        row, col = self.geometry.cell_of(msg.pose.position.x, msg.pose.position.y)
        stamp = stamp_seconds(msg.header.stamp)
        now = self.now()
        why = check_report(self.grid, self.execution, row, col, stamp, now,
                           float(self.last_stamp[k]))
        if why is not None:
            return self._refuse(k, why, f" (cell ({row}, {col}), stamp {stamp:.3f}, now {now:.3f})")
        self.last_stamp[k] = stamp
        self.reports.append((k, row, col, stamp))

    def _scan_unknown(self) -> None:
        """Count reported_pose topics of robots this fleet does not have (every 2 s)."""
        now = time.monotonic()
        if now - self._last_scan < 2.0:
            return
        self._last_scan = now
        ns = self.get_namespace().rstrip("/")
        pattern = re.compile(re.escape(ns) + r"/agent_(\d+)/" + REPORT_TOPIC + "$")
        for name, _types in self.get_topic_names_and_types():
            m = pattern.match(name)
            if m and int(m.group(1)) >= self.num_agents and name not in self.unknown_topics:
                self.unknown_topics.add(name)
                self.get_logger().warning(f"{name}: reports of a robot this fleet of "
                                          f"{self.num_agents} does not have; ignored")

    def _apply_reports(self) -> None:
        if not self.reports or self.world is None:
            return
        batch, self.reports = self.reports, []
        ids = np.array([b[0] for b in batch], dtype=np.int64)
        cells = np.array([(b[1], b[2]) for b in batch], dtype=np.int64)
        stamps = np.array([b[3] for b in batch], dtype=np.float64)
        outcome = self.world.report(ids, cells, stamps, self.now())
        for (k, r, c, s), o in zip(batch, outcome):
            if o == 2:
                self._log_once((k, "unexpected"), f"refused a report of robot {k}: cell ({r}, "
                               f"{c}) is not where it was sent")
            else:
                self.report_log.append([k, r, c, round(s, 6)])

    def _send(self, ids, cells) -> None:
        stamp = self.get_clock().now().to_msg()
        for k, (r, c) in zip(ids.tolist(), cells.tolist()):
            self.target_pubs[k].publish(self.geometry.pose(r, c, stamp))

    def _pump(self, executor, timeout: float) -> None:
        """Serve callbacks for up to `timeout`, then apply the reports, mark losses and send
        whatever may be sent now."""
        executor.spin_once(timeout_sec=timeout)
        self._apply_reports()
        world = self.world
        now = self.now()
        newly = world.update(now)
        for k in newly:
            self.get_logger().warning(f"robot {int(k)} lost: no report for "
                                      f"{self.execution.robot_timeout:g} s; its cells stay blocked")
        self._send(*world.release(now))
        self._scan_unknown()

    def wait_for_peers(self, executor) -> None:
        super().wait_for_peers(executor)
        # The map (geometry) and each robot's start cell as its first target; then every
        # robot's first report from there, within the start-up timeout.
        self.publish_map()
        starts = np.asarray(self.instance.starts, dtype=np.int64)
        self._send(np.arange(self.num_agents), starts)
        deadline = time.monotonic() + float(self.options.startup_timeout)
        seen = np.zeros(self.num_agents, dtype=bool)
        while not self.stop_requested and time.monotonic() < deadline:
            for k, _r, _c, _s in self.reports:
                seen[k] = True
            if seen.all():
                break
            executor.spin_once(timeout_sec=0.05)
        if not seen.all():
            self.get_logger().warning(f"no report yet from robots "
                                      f"{np.flatnonzero(~seen)[:8].tolist()}; starting anyway")
        self.get_logger().info("every robot reported: starting the episode")

    # ------------------------------------------------------------------ episode
    def run_episode(self, executor) -> dict:
        inbox = self.inbox
        world = self.world = RobotWorld(self.instance, int(self.instance_options.max_steps),
                                        self.shield, self.execution, now=self.now())
        world.refusals.update(self.early_refusals)
        self.step0_unix_time = time.time()  # wall clock: the launcher's start-up time ends here
        self._apply_reports()
        latencies, missed_log = [], []
        self.publish_state(world, FleetState.STATUS_RUNNING, None, 0.0)
        status = FleetState.STATUS_RUNNING
        period = float(self.options.step_period)
        while not world.done:
            if self.stop_requested:
                status = FleetState.STATUS_ABORTED
                break
            t0 = time.perf_counter()
            step = world.step_count
            inbox.open(step)
            self._apply_reports()
            tokens = world.observe()
            stamp = self._publish_observations(step, tokens)
            self._collect_actions(executor)
            if self.stop_requested:
                status = FleetState.STATUS_ABORTED
                break
            missing = inbox.close()
            probabilities = None if world.shield is None else inbox.joint_probabilities()
            world.decide(inbox.actions.copy(), probabilities)
            executed = world.actions[-1]
            self.publish_actions(step, executed, stamp)
            start = time.monotonic()
            self._pump(executor, 0.0)
            while not self.stop_requested:
                ex = world.executor
                waited = time.monotonic() - start
                if (not ex.moving.any() and not ex.releasable().any() and waited >= period) \
                        or waited >= max(self.execution.report_wait, period):
                    break
                self._pump(executor, 0.01)
            latency = (time.perf_counter() - t0) * 1e3
            latencies.append(latency)
            missed_log.append(missing)
            if world.done:
                status = self._final_status(world)
            self.publish_state(world, status, executed, latency)
        end = time.monotonic() + self.execution.drain_timeout
        while (not self.stop_requested and world.executor.moving.any()
               and time.monotonic() < end):
            self._pump(executor, 0.02)
        if status != FleetState.STATUS_ABORTED:
            status = self._final_status(world)
        self.publish_state(world, status, None, 0.0)
        return self._robot_summary(world, status, latencies, missed_log)

    def _final_status(self, world) -> int:
        if world.lifelong:  # a lifelong episode has no success, it ends at its step limit
            return FleetState.STATUS_TRUNCATED
        return super()._final_status(world)

    def _robot_summary(self, world, status, latencies, missed_log) -> dict:
        inbox = self.inbox
        now = self.now()
        metrics = world.metrics(now)
        lat = np.asarray(latencies, dtype=np.float64)
        metrics.update(
            missed_actions=int(inbox.missed), rejected_messages=int(inbox.rejected),
            late_messages=int(inbox.late),
            mean_step_latency_ms=float(lat.mean()) if lat.size else 0.0,
            median_step_latency_ms=float(np.median(lat)) if lat.size else 0.0,
            max_step_latency_ms=float(lat.max()) if lat.size else 0.0)
        execution = world.execution_summary()
        execution["unknown_robot_topics"] = sorted(self.unknown_topics)
        n = self.num_agents
        o = self.instance_options
        result = RolloutResult(metrics, world.trajectory_array(),
                               np.asarray(world.actions, dtype=np.int64).reshape(-1, n), {},
                               np.asarray(world.policy_actions, dtype=np.int64).reshape(-1, n))
        record = result.to_record(self.instance, map_spec=o.map, scen=o.scen, seed=o.seed,
                                  max_steps=o.max_steps, shield=self.shield,
                                  status=sim.STATUS_NAMES[status])
        record.update({
            "status_code": int(status), "world": "robots",
            "mode": "per-agent" if self.num_shards == 0 else f"{self.num_shards} shards",
            "ready": np.asarray(world.ready_log, dtype=bool).reshape(-1, n).tolist(),
            "checkpoint_ids": list(inbox.checkpoint_ids),
            "execution": execution,
            "reports": self.report_log,
            "missed_per_step": missed_log,
            "step_latency_ms": [round(x, 4) for x in latencies],
            "step0_unix_time": self.step0_unix_time,
        })
        if world.lifelong:
            record["lifelong"] = {"goal_source": self.instance.source.describe(),
                                  "goals_reached": world.reached.tolist(),
                                  "final_goals": world.goals.tolist(),
                                  "goal_changes": world.goal_log}
        return record


def _episode_line(summary: dict) -> str:
    m = summary["metrics"]
    done = (f"{m['goals_reached']} goals reached in {m['ep_length']} steps (throughput "
            f"{m['avg_throughput']:.3f})" if "avg_throughput" in m else
            f"ISR {m['ISR']:.3f} makespan {m['makespan']} steps ({m['makespan_s']:.1f} s)")
    return (f"episode {summary['status']}: {done}, late arrivals {m['late_arrivals']}, lost "
            f"robots {m['lost_robots']}, refused reports {m['refused_reports']}")


def main(argv: list[str] | None = None) -> int:
    """As simulator_node.main, with the robots world node."""
    return sim.serve("world_node", COMMAND, RobotWorldNode, argv, _episode_line)


if __name__ == "__main__":
    sys.exit(main())
