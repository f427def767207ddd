"""The simulator node: owns the grid world and steps every agent synchronously.

Each step it tokenizes every agent's local view (core Tokenizer), publishes the observations
(per-agent topics /agent_<id>/observation, or one ObservationArray per shard), waits for that
step's actions with a timeout, applies them with the core Simulator and publishes
/fleet/state. A missing action is a wait and is counted; a late answer (for an older step) is
dropped and counted; a malformed one (wrong length, unknown agent id, bad action) is rejected
with a log line and counted. Nothing here waits forever: start-up, every step and the final
hand-over all have timeouts. The episode itself is mapf_gpt_core.episode.Episode, the
object the in-process rollout drives too, so both make the same tokenizer and simulator
calls; the node adds transport, waiting and timing (the parity tests check that the
trajectories agree step for step).

At the end it publishes /fleet/result (transient local), writes the `output` JSON (metrics,
every agent's trajectory and action, the checkpoint that chose each action) and exits 0, or
non-zero when the episode was aborted.
"""
from __future__ import annotations

import json
import signal
import sys
import time
from pathlib import Path

import numpy as np

from mapf_gpt_ros.naming import agent_topic, shard_bounds, shard_topic
from mapf_gpt_ros.nodecli import NodeCommand, Param

COMMAND = NodeCommand(
    prog="mapf-gpt-simulator-node",
    description=__doc__.split("\n\n")[0] + " Publishes /map (nav_msgs/OccupancyGrid, transient "
    "local), the agents' observations, /fleet/state and /fleet/result.",
    params=[
        Param("map", "", "map: generator spec (random:HxW:density, maze:HxW, warehouse, empty:HxW), "
              "POGEMA map file or MovingAI .map file; empty: the map file the scen names, else "
              "random:20x20:0.2"),
        Param("scen", "", "MovingAI .scen file with starts and goals (default: random instance)"),
        Param("agents", 8, "number of agents"),
        Param("seed", 0, "instance seed (map generators and start/goal sampling)"),
        Param("max_distance", 0, "sampled goals lie within this BFS distance of their start (0: anywhere)"),
        Param("max_steps", 256, "episode step limit (POGEMA max_episode_steps)"),
        Param("shards", 0, "0: per-agent topics /agent_<id>/...; K>0: K shard topics "
              "/shard_<k>/... carrying ObservationArray/ActionArray"),
        Param("action_timeout", 5.0, "seconds to wait for a step's actions; a missing one is a wait"),
        Param("startup_timeout", 120.0, "seconds to wait for every policy node (and the "
              "recorder) to connect before step 0; the episode then starts anyway"),
        Param("expect_recorder", False, "also wait for a /fleet/state subscriber before step 0"),
        Param("step_period", 0.0, "minimum seconds per step (0: as fast as the policies answer)"),
        Param("output", "", "write the result JSON (metrics, trajectories, actions) here"),
    ],
)

STATUS_NAMES = {0: "running", 1: "success", 2: "truncated", 3: "aborted"}


class EpisodeAborted(RuntimeError):
    pass


def _make_node_class():
    from rclpy.node import Node

    from mapf_gpt_msgs.msg import ActionArray, AgentAction, AgentObservation, EpisodeResult
    from mapf_gpt_msgs.msg import FleetState, ObservationArray
    from nav_msgs.msg import OccupancyGrid

    from mapf_gpt_ros import conversions as conv
    from mapf_gpt_ros import qos

    class SimulatorNode(Node):
        def __init__(self, overrides: dict):
            super().__init__("mapf_gpt_simulator")
            self.p = COMMAND.declare(self, overrides)
            self._load_instance()
            self.stop_requested = False

            n = self.num_agents
            self.map_pub = self.create_publisher(OccupancyGrid, qos.MAP_TOPIC, qos.MAP_QOS)
            self.state_pub = self.create_publisher(FleetState, qos.FLEET_STATE_TOPIC, qos.STATE_QOS)
            self.result_pub = self.create_publisher(EpisodeResult, qos.RESULT_TOPIC, qos.RESULT_QOS)

            # Per-step collection buffers (filled by the action callbacks).
            self.step = 0
            self.actions = np.zeros(n, dtype=np.int64)
            self.received = np.zeros(n, dtype=bool)
            self.step_checkpoint = np.full(n, -1, dtype=np.int64)
            self.checkpoint_ids: list[str] = []
            self._checkpoint_index: dict[str, int] = {}
            self.missed = self.rejected = self.late = 0
            self.decision_ms = 0.0  # slowest policy answer of the current step

            self.num_shards = int(self.p["shards"])
            if self.num_shards < 0:
                raise ValueError(f"shards must be >= 0, got {self.num_shards}")
            if self.num_shards == 0:
                self.obs_pubs = [self.create_publisher(
                    AgentObservation, agent_topic(i, n, "observation"), qos.STEP_QOS) for i in range(n)]
                self.act_subs = [self.create_subscription(
                    AgentAction, agent_topic(i, n, "action"),
                    lambda msg, i=i: self._on_agent_action(i, msg), qos.ACTION_QOS) for i in range(n)]
            else:
                k = self.num_shards
                self.bounds = shard_bounds(n, k)
                self.obs_pubs = [self.create_publisher(
                    ObservationArray, shard_topic(s, k, "observation"), qos.STEP_QOS) for s in range(k)]
                self.act_subs = [self.create_subscription(
                    ActionArray, shard_topic(s, k, "action"),
                    lambda msg, s=s: self._on_shard_action(s, msg), qos.ACTION_QOS) for s in range(k)]
            self._OccupancyGrid = OccupancyGrid
            self._conv = conv
            self._EpisodeResult = EpisodeResult
            self.waiter = None

        # ------------------------------------------------------------------ set-up
        def _load_instance(self) -> None:
            from mapf_gpt_core.instances import make_instance

            scen = self.p["scen"] or None
            spec = self.p["map"] or (None if scen else "random:20x20:0.2")
            self.instance = make_instance(spec, int(self.p["agents"]), seed=int(self.p["seed"]),
                                          scen=scen, max_distance=int(self.p["max_distance"]) or None)
            self.grid = np.asarray(self.instance.grid, dtype=bool)
            self.num_agents = int(np.asarray(self.instance.starts).shape[0])
            if int(self.p["max_steps"]) < 1:
                raise ValueError(f"max_steps must be >= 1, got {self.p['max_steps']}")
            self.get_logger().info(
                f"instance: map {self.p['map']!r} {self.grid.shape[0]}x{self.grid.shape[1]}, "
                f"{self.num_agents} agents, seed {self.p['seed']}, "
                f"{'per-agent topics' if int(self.p['shards']) == 0 else str(self.p['shards']) + ' shards'}")

        def publish_map(self) -> None:
            self.map_pub.publish(self._conv.grid_to_occupancy(
                self.grid, stamp=self.get_clock().now().to_msg()))

        def warm_up(self) -> None:
            """Compile/load the tokenizer and simulator kernels now, not inside step 0, whose
            latency would otherwise include seconds of Numba start-up."""
            from mapf_gpt_core.episode import warm_up

            warm_up(self.instance)

        def missing_peers(self) -> list[str]:
            missing = []
            for pub, sub in zip(self.obs_pubs, self.act_subs):
                if pub.get_subscription_count() < 1:
                    missing.append(pub.topic_name)
                if sub.get_publisher_count() < 1:
                    missing.append(sub.topic_name)
            if self.p["expect_recorder"] and self.state_pub.get_subscription_count() < 1:
                missing.append(self.state_pub.topic_name + " (recorder)")
            return missing

        def wait_for_peers(self, executor) -> None:
            deadline = time.monotonic() + float(self.p["startup_timeout"])
            last_report = time.monotonic()
            while not self.stop_requested:
                missing = self.missing_peers()
                if not missing:
                    self.get_logger().info("all policy endpoints connected: starting the episode")
                    return
                now = time.monotonic()
                if now >= deadline:
                    self.get_logger().warning(
                        f"start-up timeout: {len(missing)} endpoints not connected "
                        f"(e.g. {missing[:4]}); starting anyway, their agents will wait")
                    return
                if now - last_report > 10.0:
                    self.get_logger().info(f"waiting for {len(missing)} endpoints, e.g. {missing[:3]}")
                    last_report = now
                executor.spin_once(timeout_sec=0.05)

        # ------------------------------------------------------------------ callbacks
        def _checkpoint(self, checkpoint_id: str) -> int:
            index = self._checkpoint_index.get(checkpoint_id)
            if index is None:
                index = self._checkpoint_index[checkpoint_id] = len(self.checkpoint_ids)
                self.checkpoint_ids.append(checkpoint_id)
            return index

        def _reject(self, why: str) -> None:
            self.rejected += 1
            self.get_logger().warning(f"rejected action message: {why}")

        def _on_agent_action(self, agent: int, msg) -> None:
            if msg.agent_id != agent:
                return self._reject(f"agent id {msg.agent_id} on the topic of agent {agent}")
            if msg.step < self.step:
                self.late += 1
                return
            if msg.step > self.step:
                return self._reject(f"agent {agent} answered step {msg.step} during step {self.step}")
            if msg.action > 4:
                return self._reject(f"agent {agent} step {msg.step}: action {msg.action} is not in 0..4")
            if self.received[agent]:
                return self._reject(f"agent {agent} answered step {msg.step} twice")
            self.actions[agent] = msg.action
            self.received[agent] = True
            self.step_checkpoint[agent] = self._checkpoint(msg.checkpoint_id)
            self.decision_ms = max(self.decision_ms, msg.decision_ms)

        def _on_shard_action(self, shard: int, msg) -> None:
            if msg.shard_id != shard:
                return self._reject(f"shard id {msg.shard_id} on the topic of shard {shard}")
            if msg.step < self.step:
                self.late += 1
                return
            if msg.step > self.step:
                return self._reject(f"shard {shard} answered step {msg.step} during step {self.step}")
            try:
                ids, actions = self._conv.read_action_array(msg)
            except self._conv.MessageError as exc:
                return self._reject(str(exc))
            lo, hi = self.bounds[shard], self.bounds[shard + 1]
            if ids.size and (ids.min() < lo or ids.max() >= hi):
                return self._reject(f"shard {shard} step {msg.step}: agent ids outside {lo}..{hi - 1}")
            if np.unique(ids).size != ids.size or self.received[ids].any():
                return self._reject(f"shard {shard} step {msg.step}: duplicate agent ids")
            self.actions[ids] = actions
            self.received[ids] = True
            self.step_checkpoint[ids] = self._checkpoint(msg.checkpoint_id)
            self.decision_ms = max(self.decision_ms, msg.decision_ms)

        # ------------------------------------------------------------------ episode
        def _publish_observations(self, tokens: np.ndarray) -> None:
            conv = self._conv
            if self.num_shards == 0:
                for i, pub in enumerate(self.obs_pubs):
                    pub.publish(conv.make_observation(i, self.step, tokens[i]))
            else:
                for s, pub in enumerate(self.obs_pubs):
                    lo, hi = int(self.bounds[s]), int(self.bounds[s + 1])
                    pub.publish(conv.make_observation_array(
                        s, self.step, np.arange(lo, hi), tokens[lo:hi]))

        def _live_mask(self) -> np.ndarray:
            """Agents whose policy endpoint is connected: only those are waited for."""
            live = np.zeros(self.num_agents, dtype=bool)
            if self.num_shards == 0:
                live[:] = [sub.get_publisher_count() > 0 for sub in self.act_subs]
            else:
                for s, sub in enumerate(self.act_subs):
                    if sub.get_publisher_count() > 0:
                        live[self.bounds[s]:self.bounds[s + 1]] = True
            return live

        def _collect_actions(self, executor) -> None:
            live = self._live_mask()
            deadline = time.monotonic() + float(self.p["action_timeout"])
            if self.waiter is None:  # one wait set over the action topics, built once
                from mapf_gpt_ros.step_wait import StepWaiter
                self.waiter = StepWaiter(self.context, self.act_subs, [self])
            while not self.stop_requested:
                if self.received[live].all():
                    return
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return
                _, others = self.waiter.wait(min(remaining, 0.1))
                if others:  # a parameter request or the like: the executor serves it
                    executor.spin_once(timeout_sec=0)

        def publish_state(self, sim, status: int, executed, latency_ms: float) -> None:
            self.state_pub.publish(self._conv.make_fleet_state(
                sim.step_count, sim.positions, sim.goals, sim.on_goal, executed, status,
                self.missed, self.rejected, self.late, latency_ms))

        def run_episode(self, executor) -> dict:
            from mapf_gpt_core.episode import Episode

            n = self.num_agents
            episode = Episode(self.instance, int(self.p["max_steps"]), keep_trajectory=True)
            sim = episode.sim
            actions_log, checkpoint_log, latencies, missed_log = [], [], [], []
            # Per step: tokenize, publish, wait (until every action is in), simulator step, and
            # the slowest policy node's own decision time; wait - decision = transport+scheduling.
            timing = {k: [] for k in ("tokenize_ms", "publish_ms", "wait_ms", "simulate_ms", "decision_ms")}
            self.publish_state(sim, 0, None, 0.0)
            period = float(self.p["step_period"])
            status = 0
            while not episode.done:
                if self.stop_requested:
                    status = 3
                    break
                t0 = time.perf_counter()
                self.step = episode.step_count
                self.received[:] = False
                self.actions[:] = 0
                self.step_checkpoint[:] = -1
                self.decision_ms = 0.0
                tokens = episode.observe()
                t1 = time.perf_counter()
                self._publish_observations(tokens)
                t2 = time.perf_counter()
                self._collect_actions(executor)
                t3 = time.perf_counter()
                if self.stop_requested:
                    status = 3
                    break
                missing = int(n - self.received.sum())
                if missing:
                    self.missed += missing
                    self.get_logger().warning(
                        f"step {self.step}: no action from {missing} agents "
                        f"(e.g. {np.flatnonzero(~self.received)[:8].tolist()}); they wait")
                step_actions = self.actions.copy()  # missing ones stay 0 = wait
                executed = episode.step(step_actions)
                t4 = time.perf_counter()
                latency = (t4 - t0) * 1e3
                for key, value in (("tokenize_ms", t1 - t0), ("publish_ms", t2 - t1),
                                   ("wait_ms", t3 - t2), ("simulate_ms", t4 - t3)):
                    timing[key].append(round(value * 1e3, 4))
                timing["decision_ms"].append(round(self.decision_ms, 4))
                latencies.append(latency)
                actions_log.append(step_actions)
                checkpoint_log.append(self.step_checkpoint.copy())
                missed_log.append(missing)
                if episode.done:
                    status = 1 if bool(np.all(episode.on_goal)) else 2
                self.publish_state(sim, status if episode.done else 0, executed, latency)
                if period > 0:
                    rest = period - (time.perf_counter() - t0)
                    if rest > 0:
                        self._idle(executor, rest)
            if status == 0:
                status = 1 if bool(np.all(episode.on_goal)) else 2
            if status == 3:
                self.publish_state(sim, 3, None, 0.0)
            summary = self._summary(sim, status, actions_log, checkpoint_log, latencies, missed_log)
            summary["step_timing_ms"] = timing
            return summary

        def _idle(self, executor, seconds: float) -> None:
            end = time.monotonic() + seconds
            while not self.stop_requested and time.monotonic() < end:
                executor.spin_once(timeout_sec=min(0.05, max(0.0, end - time.monotonic())))

        def _summary(self, sim, status, actions_log, checkpoint_log, latencies, missed_log) -> dict:
            metrics = {k: (float(v) if isinstance(v, (float, np.floating)) else int(v))
                       for k, v in sim.metrics().items()}
            lat = np.asarray(latencies, dtype=np.float64)
            metrics.update(
                missed_actions=int(self.missed), rejected_messages=int(self.rejected),
                late_messages=int(self.late),
                mean_step_latency_ms=float(lat.mean()) if lat.size else 0.0,
                median_step_latency_ms=float(np.median(lat)) if lat.size else 0.0,
                max_step_latency_ms=float(lat.max()) if lat.size else 0.0)
            history = sim.history if sim.history is not None else np.asarray(sim.positions)[None]
            n = self.num_agents
            return {
                "status": STATUS_NAMES[status],
                "status_code": int(status),
                "metrics": metrics,
                "num_agents": n,
                "map": self.p["map"], "scen": self.p["scen"], "seed": int(self.p["seed"]),
                "mode": "per-agent" if self.num_shards == 0 else f"{self.num_shards} shards",
                "grid_shape": list(self.grid.shape),
                "starts": np.asarray(self.instance.starts).tolist(),
                "goals": np.asarray(self.instance.goals).tolist(),
                "trajectory": np.asarray(history).tolist(),
                "actions": (np.stack(actions_log) if actions_log else np.zeros((0, n), np.int64)).tolist(),
                "checkpoint_ids": list(self.checkpoint_ids),
                "action_checkpoints": (np.stack(checkpoint_log) if checkpoint_log
                                       else np.zeros((0, n), np.int64)).tolist(),
                "missed_per_step": missed_log,
                "step_latency_ms": [round(x, 4) for x in latencies],
            }

        def publish_result(self, summary: dict) -> None:
            m = summary["metrics"]
            msg = self._EpisodeResult()
            msg.status = summary["status_code"]
            msg.isr, msg.csr = float(m.get("ISR", 0.0)), float(m.get("CSR", 0.0))
            msg.soc, msg.makespan = int(m.get("SoC", 0)), int(m.get("makespan", 0))
            msg.episode_length = int(m.get("ep_length", 0))
            msg.missed_actions, msg.rejected_messages = m["missed_actions"], m["rejected_messages"]
            msg.late_messages = m["late_messages"]
            msg.mean_step_latency_ms, msg.max_step_latency_ms = m["mean_step_latency_ms"], m["max_step_latency_ms"]
            self.result_pub.publish(msg)

        def flush(self, timeout: float = 5.0) -> None:
            """Give reliable subscribers (the recorder) the last messages before exiting."""
            from rclpy.duration import Duration

            for pub in (self.state_pub, self.result_pub):
                if pub.get_subscription_count() > 0:
                    pub.wait_for_all_acked(Duration(seconds=timeout))

    return SimulatorNode


def write_json(path: str, summary: dict) -> None:
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.tmp")
    tmp.write_text(json.dumps(summary))
    tmp.replace(target)


def main(argv: list[str] | None = None) -> int:
    overrides, ros_args = COMMAND.parse(argv)
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=["mapf-gpt-simulator-node", *ros_args], signal_handler_options=SignalHandlerOptions.NO)
    node = None
    try:
        try:
            node = _make_node_class()(overrides)
        except (ValueError, OSError) as exc:
            print(f"mapf-gpt-simulator-node: {exc}", file=sys.stderr)
            return 2

        def stop(signum, _frame):
            node.stop_requested = True
        signal.signal(signal.SIGINT, stop)
        signal.signal(signal.SIGTERM, stop)

        executor = SingleThreadedExecutor()
        executor.add_node(node)
        node.publish_map()
        node.warm_up()
        node.wait_for_peers(executor)
        summary = node.run_episode(executor)
        node.publish_result(summary)
        if node.p["output"]:
            write_json(node.p["output"], summary)
        m = summary["metrics"]
        node.get_logger().info(
            f"episode {summary['status']}: ISR {m.get('ISR', 0):.3f} CSR {m.get('CSR', 0):.0f} "
            f"SoC {m.get('SoC')} makespan {m.get('makespan')} missed {m['missed_actions']} "
            f"mean step {m['mean_step_latency_ms']:.2f} ms")
        node.flush()
        return 0 if summary["status"] in ("success", "truncated") else 1
    finally:
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


if __name__ == "__main__":
    sys.exit(main())
