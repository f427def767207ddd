"""The simulator node: owns the grid world and steps every agent synchronously.

Each step it takes the tokens of every agent's local view from the core Episode, publishes
them (per-agent topics /agent_<id>/observation, or one ObservationArray per shard), waits for
that step's actions with a timeout, steps the Episode and publishes /fleet/state. Which
answers count is action_inbox.ActionInbox: a missing action is a wait and is counted; a late
answer (for an older step) is dropped and counted; a malformed one (wrong length, unknown
agent id, bad action) is rejected with a log line and counted. Nothing here waits forever:
start-up, every step and the final hand-over all have timeouts. The episode itself is
mapf_gpt_core.episode.Episode, the object the in-process rollout drives too, so both make the
same tokenizer and simulator calls; the node adds transport, waiting and timing (the parity
tests check that the trajectories agree step for step).

At the end it publishes /fleet/result (transient local), writes the `output` JSON (metrics,
every agent's trajectory and action, the checkpoint that chose each action) and exits 0, or
non-zero when the episode was aborted.
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass

import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node

from mapf_gpt_core.commands.options import InstanceOptions
from mapf_gpt_core.lifelong_options import LifelongOptions
from mapf_gpt_core.config import option
from mapf_gpt_core.errors import MapfGptError, OptionError
from mapf_gpt_core.shield import ShieldConfig
from mapf_gpt_core.fileio import OutputError, atomic_write_json, check_writable
from mapf_gpt_msgs.msg import (ActionArray, AgentAction, AgentGoals, AgentObservation,
                               EpisodeResult, FleetState, ObservationArray)
from mapf_gpt_ros import conversions as conv
from mapf_gpt_ros import qos
from mapf_gpt_ros.action_inbox import ActionInbox
from mapf_gpt_ros.fleet_options import SimulatorOptions
from mapf_gpt_ros import lifelong_fleet
from mapf_gpt_ros.lifelong_fleet import LifelongFleetOptions
from mapf_gpt_ros.geometry import GeometryPublisher, parse_origin
from mapf_gpt_ros.name_guard import NAME_TAKEN, NameTakenError, check_not_taken, refuse_taken_name
from mapf_gpt_ros.naming import agent_topic, shard_bounds, shard_topic
from mapf_gpt_ros.nodecli import NodeCommand, params_of, to_options
from mapf_gpt_ros.publisher_registry import MatchCounter, PublisherRegistry
from nav_msgs.msg import OccupancyGrid


@dataclass
class SimulatorNodeOptions:
    """What only the simulator node (not `mapf-gpt fleet`) has."""

    expect_recorder: bool = option(False, "also wait for a /fleet/state subscriber before step 0")
    output: str | None = option(None, "write the result JSON (metrics, trajectories, actions) here")
    vouch_file: str | None = option(None, "the launcher's list of restarted policy nodes (one "
                                          "name a line): only these may replace a registered "
                                          "action publisher that is gone")
    publish_clock: bool = option(False, "publish rosgraph_msgs/Clock on /clock (sim_step seconds "
                                        "per step) and stamp everything with it: for fleets whose "
                                        "nodes run with use_sim_time")
    agent_topics: bool = option(True, "publish agent_<k>/pose, agent_<k>/path and agent_<k>/plan "
                                      "(fleet/poses always)")
    vouch_file: str | None = option(None, "the launcher's list of restarted policy nodes (one "
                                          "name a line): only these may replace a registered "
                                          "action publisher that is gone")


LIVE = ("step_period",)

COMMAND = NodeCommand(
    prog="simulator_node",
    description=__doc__.split("\n\n")[0] + " Publishes /map (nav_msgs/OccupancyGrid, transient "
    "local), the agents' observations, /fleet/state and /fleet/result.",
    params=(params_of(InstanceOptions) + params_of(SimulatorOptions, live=LIVE)
            + params_of(ShieldConfig) + params_of(SimulatorNodeOptions)
            + params_of(LifelongOptions) + params_of(LifelongFleetOptions)),
)


class InstanceError(MapfGptError, ValueError):
    """The map, scen or agent count of the parameters make no instance."""


def make_instance_from(options: InstanceOptions):
    try:
        return options.make()
    except (ValueError, OSError) as exc:  # make_instance's user errors: bad map, scen, agents
        raise InstanceError(str(exc)) from None


NODE_NAME = "simulator"
STATUS_NAMES = {FleetState.STATUS_RUNNING: "running", FleetState.STATUS_SUCCESS: "success",
                FleetState.STATUS_TRUNCATED: "truncated", FleetState.STATUS_ABORTED: "aborted"}


class SimulatorNode(Node):
    """`SimulatorNode(flags)`: `flags` are the process's flag values (they beat --ros-args).
    OptionError / InstanceError when the parameters make no episode, NameTakenError when
    another simulator runs in this namespace."""

    node_name = NODE_NAME   # the robots world node (world_node.py) is a SimulatorNode too
    command = COMMAND

    def __init__(self, flags: dict, **node_kwargs):
        created = time.monotonic()
        super().__init__(self.node_name, parameter_overrides=self.command.overrides_for(flags),
                         **node_kwargs)
        values = self.command.declare(self)
        try:
            self.instance_options = to_options(InstanceOptions, values)
            self.options = to_options(SimulatorOptions, values)
        except OptionError as exc:
            raise OptionError(str(exc)) from None
        self.node_options = to_options(SimulatorNodeOptions, values)
        try:
            self.shield = to_options(ShieldConfig, values)
        except ValueError as exc:  # ShieldConfig's verdict on a name, ranking or weight
            raise OptionError(str(exc)) from None
        try:
            self.lifelong = to_options(LifelongOptions, values)
        except ValueError as exc:  # --goals without --lifelong
            raise OptionError(str(exc)) from None
        self.lifelong_fleet = to_options(LifelongFleetOptions, values)
        floor = 0 if self.lifelong.lifelong else 1   # lifelong: 0 = until stopped
        if self.instance_options.max_steps < floor:
            raise OptionError(f"max_steps must be >= {floor}, got {self.instance_options.max_steps}")
        self.one_shot = make_instance_from(self.instance_options)
        self.instance = self.one_shot
        self.goal_queue = None
        if self.lifelong.lifelong:
            self.instance = self._lifelong_instance()
        self.grid = np.asarray(self.instance.grid, dtype=bool)
        n = self.num_agents = int(self.instance.num_agents)
        try:
            self.num_shards = self.options.shards_for(n)
        except OptionError as exc:
            raise OptionError(str(exc)) from None
        self.get_logger().info(
            f"instance: map {self.instance_options.map_spec or self.instance_options.scen!r} "
            f"{self.grid.shape[0]}x{self.grid.shape[1]}, {n} agents, seed "
            f"{self.instance_options.seed}, "
            f"{'per-agent topics' if self.num_shards == 0 else f'{self.num_shards} shards'}, "
            f"shield {self.shield.describe()}")
        self._check_names(n)
        self.stop_requested = False
        self.warm_up()  # seconds of kernel loading, while DDS discovers who else is there
        refuse_taken_name(self, created, qos.FLEET_STATE_TOPIC)  # before any topic exists

        self.incompatible_qos: dict[str, int] = {}  # topic -> subscribers refused by QoS

        def publisher(kind, topic, profile):
            return self.create_publisher(kind, topic, profile, event_callbacks=qos.incompatible_qos_warning(
                self, topic, self.incompatible_qos))
        self.map_pub = publisher(OccupancyGrid, qos.MAP_TOPIC, qos.MAP_QOS)
        self.state_pub = publisher(FleetState, qos.FLEET_STATE_TOPIC, qos.STATE_QOS)
        self.result_pub = publisher(EpisodeResult, qos.RESULT_TOPIC, qos.RESULT_QOS)
        self.actions_pub = publisher(ActionArray, qos.FLEET_ACTIONS_TOPIC, qos.FLEET_ACTIONS_QOS)
        self.poses = GeometryPublisher(self, n, self.options.cell_size, self.options.origin,
                                          per_agent=self.node_options.agent_topics)
        if self.lifelong.lifelong:
            self.poses.max_trail = lifelong_fleet.MAX_TRAIL
        self.sim_step_count = 0
        self.clock_pub = None
        if self.node_options.publish_clock:
            from rosgraph_msgs.msg import Clock

            self.clock_pub = self.create_publisher(Clock, qos.CLOCK_TOPIC, qos.CLOCK_QOS)
        self.matches = MatchCounter()  # publishers ever matched per action topic (the registry's)
        if self.num_shards == 0:
            self.bounds = None
            self.obs_pubs = [self.create_publisher(
                AgentObservation, agent_topic(i, n, "observation"), qos.STEP_QOS) for i in range(n)]
            self.act_subs = [self.create_subscription(
                AgentAction, agent_topic(i, n, "action"),
                lambda msg, i=i: self._on_agent_action(i, msg), qos.ACTION_QOS,
                event_callbacks=self.matches.callbacks(i)) for i in range(n)]
        else:
            k = self.num_shards
            self.bounds = shard_bounds(n, k)
            self.obs_pubs = [self.create_publisher(
                ObservationArray, shard_topic(s, k, "observation"), qos.STEP_QOS) for s in range(k)]
            self.act_subs = [self.create_subscription(
                ActionArray, shard_topic(s, k, "action"),
                lambda msg, s=s: self._on_shard_action(s, msg), qos.ACTION_QOS,
                event_callbacks=self.matches.callbacks(s)) for s in range(k)]
        self.inbox = ActionInbox(n, self.bounds)
        self.goal_subs = []
        if self.goal_queue is not None:
            self.goal_subs.append(self.create_subscription(
                AgentGoals, lifelong_fleet.GOALS_TOPIC, lambda msg: self._on_goals(None, msg),
                qos.ACTION_QOS))
            if n <= lifelong_fleet.AGENT_GOAL_TOPICS_LIMIT:
                self.goal_subs += [self.create_subscription(
                    AgentGoals, agent_topic(i, n, "goals"), lambda msg, i=i: self._on_goals(i, msg),
                    qos.ACTION_QOS) for i in range(n)]
        self.registry = PublisherRegistry(self, self.act_subs,  # registered in wait_for_peers
                                          vouch_file=self.node_options.vouch_file or None,
                                          matches=self.matches)
        self.waiter = None
        self._housekeeping = time.monotonic()
        self.add_on_set_parameters_callback(self._on_set_parameters)

    def _lifelong_instance(self):
        """The lifelong instance: the one-shot instance's starts and first goals, goals from
        the run-time queues first, then the generator (seed) or the --goals sequences."""
        from mapf_gpt_core.lifelong import GoalQueue, LifelongInstance

        try:
            base = self.lifelong.make(self.one_shot, self.instance_options.seed)
        except (ValueError, OSError) as exc:  # GoalError: a bad goals file
            raise InstanceError(str(exc)) from None
        self.goal_queue = GoalQueue(base.source)
        inst = LifelongInstance(base.grid, base.starts, base.goals, self.goal_queue, base.name)
        inst.goal_stream()   # bound now: goals sent before step 0 are kept
        return inst

    def _on_goals(self, agent, msg) -> None:
        why = lifelong_fleet.offer_goals(self.goal_queue, msg, agent)
        if why is not None:
            self.inbox.reject(why)
            self.get_logger().warning(f"rejected goal message: {why}")

    def _check_names(self, n: int) -> None:
        """OptionError when remapping makes two of the simulator's topics one (say
        `-r fleet/actions:=fleet/state`): two types or two meanings on one name."""
        names = [qos.MAP_TOPIC, qos.FLEET_STATE_TOPIC, qos.RESULT_TOPIC, qos.FLEET_ACTIONS_TOPIC,
                 qos.FLEET_POSES_TOPIC]
        if self.num_shards == 0:
            names += [agent_topic(i, kind=kind) for i in range(n) for kind in ("observation", "action")]
        else:
            names += [shard_topic(s, kind=kind) for s in range(self.num_shards)
                      for kind in ("observation", "action")]
        if self.node_options.agent_topics:
            names += [agent_topic(i, kind=kind) for i in range(n) for kind in ("pose", "path", "plan")]
        seen: dict[str, str] = {}
        for name in names:
            resolved = self.resolve_topic_name(name)
            if resolved in seen:
                raise OptionError(f"remapping makes {seen[resolved]} and {name} the same topic "
                                     f"{resolved}: every topic of the fleet needs its own name")
            seen[resolved] = name

    # ------------------------------------------------------------------ parameters
    def _on_set_parameters(self, parameters) -> SetParametersResult:
        """step_period is live (checked like at start-up); the rest are read-only."""
        for p in parameters:
            if p.name == "step_period":
                if p.type_ not in (p.Type.DOUBLE,) or not p.value >= 0:
                    return SetParametersResult(successful=False,
                                               reason=f"step_period must be a number >= 0, got {p.value!r}")
                self.options.step_period = float(p.value)
                self.get_logger().info(f"step_period is now {p.value} s")
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------------ set-up
    def stamp_now(self):
        """The stamp of what the simulator publishes now: simulated time (step x sim_step)
        with publish_clock, else this node's clock."""
        if self.node_options.publish_clock:
            return self.sim_time(self.sim_step_count)
        return self.get_clock().now().to_msg()

    def sim_time(self, step: int):
        from builtin_interfaces.msg import Time

        ns = int(round(step * float(self.options.sim_step) * 1e9))
        return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

    def publish_clock(self, step: int) -> None:
        """/clock at `step` (simulated time never goes back: steps only grow)."""
        self.sim_step_count = int(step)
        if self.clock_pub is not None:
            from rosgraph_msgs.msg import Clock

            self.clock_pub.publish(Clock(clock=self.sim_time(step)))

    def publish_map(self) -> None:
        self.map_pub.publish(conv.grid_to_occupancy(self.grid, stamp=self.stamp_now(),
                                                    resolution=self.options.cell_size,
                                                    origin=parse_origin(self.options.origin)))

    def warm_up(self) -> None:
        """Compile/load the tokenizer and simulator kernels now, not inside step 0, whose
        latency would otherwise include seconds of Numba start-up."""
        from mapf_gpt_core.episode import warm_up

        warm_up(self.one_shot, self.shield)

    def missing_peers(self) -> list[str]:
        missing = []
        for pub, sub in zip(self.obs_pubs, self.act_subs):
            if pub.get_subscription_count() < 1:
                missing.append(pub.topic_name)
            if sub.get_publisher_count() < 1:
                missing.append(sub.topic_name)
        if self.node_options.expect_recorder and self.state_pub.get_subscription_count() < 1:
            missing.append(self.state_pub.topic_name + " (recorder)")
        return missing

    def wait_for_peers(self, executor) -> None:
        """Until every endpoint is connected (or the start-up timeout); then the action
        publishers there are the ones registered for their agents."""
        self._wait_for_peers(executor)
        self._check_alone()
        self.registry.register()

    def _check_alone(self) -> None:
        """NameTakenError when another simulator serves this namespace (state publishers
        other than this node's own)."""
        check_not_taken(self, None)
        others = [i for i in self.get_publishers_info_by_topic(self.state_pub.topic_name)
                  if (i.node_name, i.node_namespace) != (self.get_name(), self.get_namespace())]
        if others:
            raise NameTakenError(
                f"{self.state_pub.topic_name} already has a publisher ({others[0].node_namespace}"
                f"/{others[0].node_name}) on ROS domain {self.context.get_domain_id()}: another "
                f"fleet uses this namespace (choose another --namespace or --domain-id)")

    def _wait_for_peers(self, executor) -> None:
        deadline = time.monotonic() + float(self.options.startup_timeout)
        last_report = last_check = time.monotonic()
        while not self.stop_requested:
            if time.monotonic() - last_check > 0.5:  # discovery may have been slow
                self._check_alone()
                last_check = time.monotonic()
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
    def _on_agent_action(self, agent: int, msg) -> None:
        why = self.registry.refusal(agent)
        why = self.inbox.offer_agent(agent, msg) if why is None else self.inbox.reject(why)
        if why is not None:
            self.get_logger().warning(f"rejected action message: {why}")

    def _on_shard_action(self, shard: int, msg) -> None:
        why = self.registry.refusal(shard)
        why = self.inbox.offer_shard(shard, msg) if why is None else self.inbox.reject(why)
        if why is not None:
            self.get_logger().warning(f"rejected action message: {why}")

    # ------------------------------------------------------------------ episode
    def _publish_observations(self, step: int, tokens: np.ndarray):
        """Every observation of the step, under one stamp (returned: fleet/actions reuses it)."""
        stamp = self.stamp_now()
        if self.num_shards == 0:
            for i, pub in enumerate(self.obs_pubs):
                pub.publish(conv.make_observation(i, step, tokens[i], stamp))
        else:
            for s, pub in enumerate(self.obs_pubs):
                lo, hi = int(self.bounds[s]), int(self.bounds[s + 1])
                pub.publish(conv.make_observation_array(s, step, np.arange(lo, hi), tokens[lo:hi],
                                                        stamp=stamp))
        return stamp

    def publish_actions(self, step: int, executed: np.ndarray, stamp) -> None:
        """fleet/actions: every agent's executed action of `step` and the probabilities it was
        ranked by (one-hot of the action where a policy sent none or missed the step), in
        agent order, stamped like the step's observations; checkpoint_id is the step's one
        checkpoint, or "" when agents were served by several (or none)."""
        inbox = self.inbox
        used = np.unique(inbox.checkpoint[inbox.checkpoint >= 0])
        checkpoint = inbox.checkpoint_ids[int(used[0])] if used.size == 1 else ""
        self.actions_pub.publish(conv.make_action_array(
            0, step, np.arange(self.num_agents), executed, checkpoint, inbox.decision_ms,
            inbox.joint_probabilities(), stamp=stamp))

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
        deadline = time.monotonic() + float(self.options.action_timeout)
        if self.waiter is None:  # one wait set over the action topics, built once
            from mapf_gpt_ros.step_wait import StepWaiter
            self.waiter = StepWaiter(self.context, self.act_subs, [self])
        if time.monotonic() - self._housekeeping > 1.0:  # QoS events and the like, once a second
            self._housekeeping = time.monotonic()
            executor.spin_once(timeout_sec=0)
        while not self.stop_requested:
            self.registry.poll()  # a policy node that left is seen even when nothing comes
            if self.inbox.received[live].all():
                return
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return
            _, others = self.waiter.wait(min(remaining, 0.1))
            if others:  # a parameter request or the like: the executor serves it
                executor.spin_once(timeout_sec=0)

    def publish_state(self, episode, status: int, executed, latency_ms: float) -> None:
        """fleet/state and the poses of the episode's current step (the clock first)."""
        self.publish_clock(episode.step_count)
        stamp = self.stamp_now()
        inbox = self.inbox
        reached = episode.reached  # lifelong: goals reached per agent, else None
        self.state_pub.publish(conv.make_fleet_state(
            episode.step_count, episode.positions, episode.goals, episode.on_goal, executed,
            status, inbox.missed, inbox.rejected, inbox.late, latency_ms, stamp=stamp,
            goals_reached=reached))
        self.poses.publish(episode.positions, stamp)

    def _final_status(self, episode) -> int:
        return FleetState.STATUS_SUCCESS if bool(np.all(episode.on_goal)) else FleetState.STATUS_TRUNCATED

    def run_episode(self, executor) -> dict:
        if self.lifelong.lifelong:
            return self.run_lifelong(executor)
        from mapf_gpt_core.episode import Episode

        inbox = self.inbox
        episode = Episode(self.instance, int(self.instance_options.max_steps), keep_trajectory=True,
                          shield=self.shield)
        checkpoint_log, latencies, missed_log = [], [], []
        # Per step: tokenize, publish, wait (until every action is in), simulator step, and
        # the slowest policy node's own decision time; wait - decision = transport+scheduling.
        timing = {k: [] for k in ("tokenize_ms", "publish_ms", "wait_ms", "simulate_ms", "decision_ms")}
        self.step0_unix_time = time.time()  # wall clock: the launcher's start-up time ends here
        self.publish_state(episode, FleetState.STATUS_RUNNING, None, 0.0)
        status = FleetState.STATUS_RUNNING
        while not episode.done:
            if self.stop_requested:
                status = FleetState.STATUS_ABORTED
                break
            t0 = time.perf_counter()
            step = episode.step_count
            inbox.open(step)
            tokens = episode.observe()
            t1 = time.perf_counter()
            stamp = self._publish_observations(step, tokens)
            t2 = time.perf_counter()
            self._collect_actions(executor)
            t3 = time.perf_counter()
            if self.stop_requested:
                status = FleetState.STATUS_ABORTED
                break
            executed, missing = self._execute(episode, step, stamp)
            t4 = time.perf_counter()
            latency = (t4 - t0) * 1e3
            for key, value in (("tokenize_ms", t1 - t0), ("publish_ms", t2 - t1),
                               ("wait_ms", t3 - t2), ("simulate_ms", t4 - t3)):
                timing[key].append(round(value * 1e3, 4))
            timing["decision_ms"].append(round(inbox.decision_ms, 4))
            latencies.append(latency)
            checkpoint_log.append(inbox.checkpoint.copy())
            missed_log.append(missing)
            if episode.done:
                status = self._final_status(episode)
            self.publish_actions(step, executed, stamp)
            self.publish_state(episode, status, executed, latency)
            period = float(self.options.step_period)
            if period > 0:
                rest = period - (time.perf_counter() - t0)
                if rest > 0:
                    self._idle(executor, rest)
        if status == FleetState.STATUS_RUNNING:
            status = self._final_status(episode)
        if status == FleetState.STATUS_ABORTED:
            self.publish_state(episode, status, None, 0.0)
        summary = self._summary(episode, status, checkpoint_log, latencies, missed_log)
        summary["step_timing_ms"] = timing
        return summary

    def _step_once(self, episode, executor):
        """One step of the loop (observe, publish, wait, step): (executed, stamp, missing,
        latency ms), or None when a stop came while waiting."""
        inbox = self.inbox
        t0 = time.perf_counter()
        step = episode.step_count
        inbox.open(step)
        tokens = episode.observe()
        stamp = self._publish_observations(step, tokens)
        self._collect_actions(executor)
        if self.stop_requested:
            return None
        executed, missing = self._execute(episode, step, stamp)
        return executed, stamp, missing, (time.perf_counter() - t0) * 1e3

    def _execute(self, episode, step: int, stamp):
        """The step's joint move from the actions received (the late ones wait), plans
        published first: (the executed actions, how many agents sent none)."""
        inbox = self.inbox
        self.poses.publish_plans(episode.positions, inbox.actions, stamp)
        missing = inbox.close()
        if missing:
            self.get_logger().warning(
                f"step {step}: no action from {missing} agents "
                f"(e.g. {np.flatnonzero(~inbox.received)[:8].tolist()}); they wait")
        if episode.shield is None:  # missing actions stay 0 = wait
            return episode.step(inbox.actions.copy()), missing
        # the shield ranks by what the policies sent (one-hot where they sent none)
        return episode.step(inbox.actions.copy(), inbox.joint_probabilities()), missing

    def run_lifelong(self, executor) -> dict:
        """A lifelong episode in flat memory: no trajectory or per-step log is kept (the
        `stream` file, when given, gets every step as it happens); it ends at max_steps, or
        with max_steps 0 when stopped (a normal end then)."""
        from mapf_gpt_core.episode import Episode
        from mapf_gpt_core.step_stream import StepStream

        limit = int(self.instance_options.max_steps)
        episode = Episode(self.instance, limit or None, keep_trajectory=False, shield=self.shield)
        stream = None
        if self.lifelong_fleet.stream:
            stream = StepStream(self.lifelong_fleet.stream, self.instance.starts, self.instance.goals)
        count, total, worst, rss = 0, 0.0, 0.0, {}
        self.step0_unix_time = time.time()
        self.publish_state(episode, FleetState.STATUS_RUNNING, None, 0.0)
        status = FleetState.STATUS_RUNNING
        try:
            while not episode.done and not self.stop_requested:
                out = self._step_once(episode, executor)
                if out is None:
                    break
                executed, stamp, _, latency = out
                count, total, worst = count + 1, total + latency, max(worst, latency)
                if stream is not None:
                    stream.write(episode.step_count, episode.positions, episode.goals,
                                 episode.last_moves, episode.sim.arrived)
                if episode.step_count in lifelong_fleet.RSS_STEPS:
                    rss[str(episode.step_count)] = round(lifelong_fleet.resident_mb(), 2)
                if episode.done:
                    status = FleetState.STATUS_TRUNCATED
                self.publish_actions(episode.step_count - 1, executed, stamp)
                self.publish_state(episode, status, executed, latency)
                period = float(self.options.step_period)
                if period > 0:
                    rest = period - latency / 1e3
                    if rest > 0:
                        self._idle(executor, rest)
        finally:
            if stream is not None:
                stream.close()
        if not episode.done:   # stopped: the end of an unbounded run, else an abort
            status = FleetState.STATUS_TRUNCATED if limit == 0 else FleetState.STATUS_ABORTED
            self.publish_state(episode, status, None, 0.0)
        return self._lifelong_summary(episode, status, count, total, worst, rss)

    def _lifelong_summary(self, episode, status, count, total, worst, rss) -> dict:
        from mapf_gpt_core.episode_record import EPISODE_RECORD_SCHEMA, EPISODE_RECORD_VERSION, plain_metrics

        inbox, o = self.inbox, self.instance_options
        metrics = plain_metrics(episode.metrics())
        metrics.update(missed_actions=int(inbox.missed), rejected_messages=int(inbox.rejected),
                       late_messages=int(inbox.late),
                       mean_step_latency_ms=total / count if count else 0.0,
                       max_step_latency_ms=worst)
        h, w = self.grid.shape
        return {
            "schema": EPISODE_RECORD_SCHEMA, "schema_version": EPISODE_RECORD_VERSION,
            "status": STATUS_NAMES[status], "status_code": int(status),
            "map": o.map or "", "scen": o.scen or "", "seed": int(o.seed),
            "max_steps": int(o.max_steps), "num_agents": self.num_agents,
            "grid_shape": [h, w], "height": h, "width": w,
            "starts": self.instance.starts.tolist(), "goals": self.instance.goals.tolist(),
            "metrics": metrics, "shield": self.shield.describe(),
            "mode": "per-agent" if self.num_shards == 0 else f"{self.num_shards} shards",
            "lifelong": {"goal_source": self.instance.source.describe(),
                         "goals_reached": episode.sim.reached.tolist(),
                         "final_positions": episode.positions.tolist(),
                         "final_goals": episode.goals.tolist(),
                         "stream": self.lifelong_fleet.stream,
                         "resident_mb": rss},
            "checkpoint_ids": list(inbox.checkpoint_ids),
            "step0_unix_time": self.step0_unix_time,
        }

    def _idle(self, executor, seconds: float) -> None:
        end = time.monotonic() + seconds
        while not self.stop_requested and time.monotonic() < end:
            executor.spin_once(timeout_sec=min(0.05, max(0.0, end - time.monotonic())))

    def _summary(self, episode, status, checkpoint_log, latencies, missed_log) -> dict:
        """The episode record (RolloutResult.to_record: the schema `mapf-gpt run` writes too)
        with what only a fleet knows. With a shield `actions` are the executed (shielded)
        moves, which move every agent exactly as written, and `policy_actions` the policies'
        own."""
        inbox = self.inbox
        o = self.instance_options
        record = episode.result().to_record(
            self.instance, map_spec=o.map, scen=o.scen, seed=o.seed, max_steps=o.max_steps,
            shield=self.shield, status=STATUS_NAMES[status])
        lat = np.asarray(latencies, dtype=np.float64)
        record["metrics"].update(
            missed_actions=int(inbox.missed), rejected_messages=int(inbox.rejected),
            late_messages=int(inbox.late),
            mean_step_latency_ms=float(lat.mean()) if lat.size else 0.0,
            median_step_latency_ms=float(np.median(lat)) if lat.size else 0.0,
            max_step_latency_ms=float(lat.max()) if lat.size else 0.0)
        n = self.num_agents
        record.update({
            "status_code": int(status),
            "mode": "per-agent" if self.num_shards == 0 else f"{self.num_shards} shards",
            "checkpoint_ids": list(inbox.checkpoint_ids),
            "action_checkpoints": (np.stack(checkpoint_log) if checkpoint_log
                                   else np.zeros((0, n), np.int64)).tolist(),
            "missed_per_step": missed_log,
            "step_latency_ms": [round(x, 4) for x in latencies],
            "step0_unix_time": self.step0_unix_time,
            "incompatible_qos_subscribers": dict(self.incompatible_qos),
        })
        return record

    def publish_result(self, summary: dict) -> None:
        self.result_pub.publish(conv.make_episode_result(summary["status_code"], summary["metrics"],
                                                         stamp=self.stamp_now()))

    def flush(self, timeout: float = 5.0) -> None:
        """Give reliable subscribers (the recorder) the last messages before exiting."""
        from rclpy.duration import Duration

        for pub in (self.state_pub, self.actions_pub, self.result_pub):
            if pub.get_subscription_count() > 0:
                pub.wait_for_all_acked(Duration(seconds=timeout))


def write_json(path: str, summary: dict) -> None:
    """The episode summary, atomically (OutputError when it cannot be written)."""
    atomic_write_json(path, summary, indent=None)


def serve(name: str, command, node_class, argv, episode_line) -> int:
    """The main of a node that owns the world (this simulator node, the robots world node):
    parse, make the node (bad options: one line, exit 2), refuse an unwritable summary,
    wait for the peers, play the episode, publish and write its summary, log
    `episode_line(summary)`. Exit 0 on success or truncation, 1 otherwise."""
    flags, ros_args = command.parse(argv)
    from rclpy.executors import SingleThreadedExecutor

    from mapf_gpt_ros.signals import init_ros, shutdown_ros

    stop = init_ros(name, ros_args)
    node = None
    try:
        try:
            node = node_class(flags)
        except (OptionError, InstanceError) as exc:
            print(f"{name}: {exc}", file=sys.stderr)
            return 2
        except NameTakenError as exc:
            print(f"{name}: {exc}", file=sys.stderr)
            return NAME_TAKEN
        try:  # before the episode: a summary that cannot be written is refused now
            if node.node_options.output:
                check_writable(node.node_options.output, "output")
        except OutputError as exc:
            print(f"{name}: {exc}", file=sys.stderr)
            return 2
        stop.on_stop(lambda: setattr(node, "stop_requested", True))
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        try:
            node.wait_for_peers(executor)
        except NameTakenError as exc:  # nothing published yet: the other fleet saw nothing
            print(f"{name}: {exc}", file=sys.stderr)
            return NAME_TAKEN
        node.publish_map()
        summary = node.run_episode(executor)
        node.publish_result(summary)
        if node.node_options.output:
            try:
                write_json(node.node_options.output, summary)
            except OutputError as exc:
                print(f"{name}: {exc}", file=sys.stderr)
                return 2
        node.get_logger().info(episode_line(summary))
        node.flush()
        return 0 if summary["status"] in ("success", "truncated") else 1
    finally:
        if node is not None:
            node.destroy_node()
        shutdown_ros()


def _episode_line(summary: dict) -> str:
    m = summary["metrics"]
    return (f"episode {summary['status']}: ISR {m.get('ISR', 0):.3f} CSR {m.get('CSR', 0):.0f} "
            f"SoC {m.get('SoC')} makespan {m.get('makespan')} missed {m['missed_actions']} "
            f"mean step {m['mean_step_latency_ms']:.2f} ms")


def main(argv: list[str] | None = None) -> int:
    return serve("simulator_node", COMMAND, SimulatorNode, argv, _episode_line)


if __name__ == "__main__":
    sys.exit(main())
