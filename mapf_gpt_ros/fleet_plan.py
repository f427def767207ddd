"""What a fleet will run, decided before any process starts: FleetPlan from a FleetConfig.

`plan_fleet(config)` checks the outputs, makes the instance, resolves the weights (a random
initialisation when there are none, with a warning), picks the mode (per-agent or K shards,
agent topics on or off), the DDS environment and every process's command line. It starts
nothing and raises precisely: OptionError for a bad option, map or namespace,
CheckpointError for bad weights, OutputError for an output that cannot be written. No ROS
imports beyond name validation.
"""
from __future__ import annotations

import dataclasses
import logging
import math
import os
import shutil
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from mapf_gpt_core.errors import OptionError
from mapf_gpt_core.commands.options import DEFAULT_WEIGHTS, InstanceOptions
from mapf_gpt_core.fileio import check_distinct, check_writable, check_writable_folder
from mapf_gpt_core.lifelong_options import LifelongOptions
from mapf_gpt_core.policy_options import PolicyOptions
from mapf_gpt_core.shield import ShieldConfig
from mapf_gpt_core.fake_robots import FakeRobotOptions
from mapf_gpt_core.robot_world import ExecutionOptions
from mapf_gpt_ros.fleet_config import FleetConfig
from mapf_gpt_ros.robots_options import RobotsOptions, fake_robots_argv, world_argv
from mapf_gpt_ros.fleet_options import (AGENT_TOPICS_LIMIT, FleetOptions, ReloadOptions, SimulatorOptions,
                                        agent_topics_on)
from mapf_gpt_ros.lifelong_fleet import LifelongFleetOptions

POLICY_MODULE = "mapf_gpt_ros.policy_node"
SIMULATOR_MODULE = "mapf_gpt_ros.simulator_node"
RECORDER_MODULE = "mapf_gpt_ros.recorder_node"
MARKER_MODULE = "mapf_gpt_ros.marker_node"

log = logging.getLogger("mapf_gpt_ros.fleet")


@dataclass
class ProcessSpec:
    name: str        # also its log file's name
    argv: list[str]
    role: str        # simulator | policy | recorder | markers
    node_names: list[str] = field(default_factory=list)  # a policy process's nodes, fully qualified


@dataclass
class FleetPlan:
    config: FleetConfig
    instance: object
    num_agents: int
    shards: int
    agents_per_process: int | None   # per-agent mode only
    agent_topics: bool               # agent_<k>/action exists for every agent
    namespace: str
    env: dict
    weights: str
    weights_text: str
    workdir: Path                    # temp folder: the result JSON, random weights, logs
    log_dir: Path
    result_json: Path
    processes: list[ProcessSpec] = field(default_factory=list)

    @property
    def mode(self) -> str:
        return "per-agent" if self.shards == 0 else f"{self.shards} shards"

    def lines(self) -> list[str]:
        """What the launcher says at start-up: the fleet, then its mode and topics."""
        fleet = self.config.part(FleetOptions)
        where = (f"interface {fleet.interface}" if fleet.interface else
                 "network allowed" if fleet.allow_network else "loopback only")
        shield = self.config.part(ShieldConfig).describe()
        spec = self.config.map or self.config.scen or InstanceOptions().map_spec
        return [f"{self.num_agents} agents on {spec} ({self.mode}, shield {shield}), namespace "
                f"{self.namespace}, weights: {self.weights_text}, domain "
                f"{self.env.get('ROS_DOMAIN_ID', '0')}, {where}, logs in {self.log_dir}"
                + ("" if fleet.log_dir else " (removed at the end; --log-dir keeps them)"),
                topics_line(self.num_agents, self.shards, fleet.agent_topics)]

    @property
    def vouch_file(self) -> Path:
        """Where the fleet names the policy nodes it restarted, for the simulator: only their
        new publishers may replace registered ones (publisher_registry; a private folder)."""
        return self.workdir / "vouched"

    def discard(self) -> None:
        shutil.rmtree(self.workdir, ignore_errors=True)


def default_agents_per_process(num_agents: int, cores: int | None = None) -> int:
    """Per-agent mode: one process per agent up to 8 agents (the decentralised picture, and
    cheap), else one policy process per CPU core. Measured at 32 agents on 2 cores
    (benchmarks/results/ros.md): 2 processes of 16 beat 4 of 8 and 8 of 4, since every extra
    process pays its own wake-ups and model-call overhead on the same cores."""
    if num_agents <= 8:
        return 1
    if cores is None:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return math.ceil(num_agents / max(1, cores))


def topics_line(num_agents: int, shards: int, agent_topics: str) -> str:
    """The one start-up line that says which mode was chosen and which topics exist."""
    if shards == 0:
        return (f"mode per-agent ({num_agents} policy nodes): agent_<k>/observation, "
                f"agent_<k>/action and fleet/actions")
    head = f"mode sharded ({shards} shard nodes, shard_<s>/observation and shard_<s>/action): "
    if agent_topics_on(agent_topics, num_agents):
        return head + "agent_<k>/action for every agent and fleet/actions"
    why = ("--agent-topics off" if agent_topics == "off" else
           f"{num_agents} agents is above the {AGENT_TOPICS_LIMIT} of --agent-topics auto; "
           f"--agent-topics on publishes them anyway")
    return head + f"NO agent_<k>/action topics ({why}); follow the agents on fleet/actions"


def resolve_weights(policy: PolicyOptions, workdir: Path) -> tuple[str, str]:
    """(checkpoint path every policy node loads, how to describe it); CheckpointError."""
    weights = policy.weights
    if weights is None and DEFAULT_WEIGHTS.exists():
        weights = str(DEFAULT_WEIGHTS)
    if weights:
        path = Path(weights).expanduser().resolve()
        from mapf_gpt_core.checkpoint import read_checkpoint
        read_checkpoint(path)  # fail here, clearly, rather than in every policy node
        return str(path), f"{path}"
    from mapf_gpt_core.checkpoint import save_checkpoint
    from mapf_gpt_core.model import random_model
    log.warning(f"WARNING: no --weights given and {DEFAULT_WEIGHTS} does not exist: using a "
                f"RANDOM initialisation of preset {policy.preset} (seed {policy.seed}). Its "
                f"actions are meaningless; pass --weights FILE for a trained model.")
    path = workdir / f"random_{policy.preset}_seed{policy.seed}.pt"
    save_checkpoint(path, random_model(policy.preset, seed=policy.seed), note="random init (mapf-gpt fleet)")
    return str(path), f"random-init {policy.preset} (seed {policy.seed})"


def ros_arguments(namespace: str, use_sim_time: bool) -> list[str]:
    """The --ros-args every node of the fleet gets: its namespace (every name is relative)
    and, with simulated time, use_sim_time and /clock moved into the namespace (so two
    fleets' clocks never meet)."""
    args = []
    if namespace != "/":
        args += ["-r", f"__ns:={namespace}"]
    if use_sim_time:
        args += ["-p", "use_sim_time:=true"]
        if namespace != "/":
            args += ["-r", f"/clock:={namespace}/clock"]
    return ["--ros-args", *args] if args else []


def plan_fleet(config: FleetConfig) -> FleetPlan:
    """The FleetPlan of `config` (see the module docstring for what it raises)."""
    from mapf_gpt_ros.nodecli import argv_of
    from mapf_gpt_ros.environment import fleet_environment, interface_profile
    from mapf_gpt_ros.naming import NamespaceError, agent_name, fleet_namespace, in_namespace, shard_name

    parts = config.parts()
    instance_options: InstanceOptions = parts[InstanceOptions]
    policy_options: PolicyOptions = parts[PolicyOptions]
    reload_options: ReloadOptions = parts[ReloadOptions]
    sim_options: SimulatorOptions = parts[SimulatorOptions]
    shield: ShieldConfig = parts[ShieldConfig]
    fleet: FleetOptions = parts[FleetOptions]
    lifelong: LifelongOptions = parts[LifelongOptions]
    lifelong_fleet: LifelongFleetOptions = parts[LifelongFleetOptions]
    if instance_options.agents < 1:
        raise OptionError("--agents must be >= 1")
    if instance_options.max_steps < (0 if lifelong.lifelong else 1):
        raise OptionError("--max-steps must be >= 1 (>= 0 with --lifelong: 0 runs until stopped)")
    if lifelong_fleet.stream is not None:
        if not lifelong.lifelong:
            raise OptionError("--stream needs --lifelong")
        check_writable(lifelong_fleet.stream, "--stream")
    if lifelong.lifelong and config.part(RobotsOptions).world != "simulator":
        if instance_options.max_steps == 0:
            raise OptionError("--max-steps 0 (until stopped) runs with --world simulator only: "
                              "the robots world keeps its episode's log, give it a step limit")
        if lifelong_fleet.stream is not None:
            raise OptionError("--stream runs with --world simulator only: the robots world "
                              "writes every step in its --output")
    # before the instance, the weights or any process: a result that cannot be written, or that
    # would overwrite an input, is refused
    check_distinct({"--output": fleet.output, "--record": fleet.record, "--log-dir": fleet.log_dir},
                   {"--weights": policy_options.weights or DEFAULT_WEIGHTS, "--map": instance_options.map,
                    "--scen": instance_options.scen})
    for option, path in (("--output", fleet.output), ("--record", fleet.record)):
        if path is not None:
            check_writable(path, option)
    if fleet.log_dir is not None:
        check_writable_folder(fleet.log_dir, "--log-dir")
    try:
        instance = instance_options.make()
    except (ValueError, OSError) as exc:  # make_instance's user errors: bad map, scen, agents
        raise OptionError(str(exc)) from None
    if lifelong.lifelong:   # a bad --goals file is refused before any process starts
        try:
            lifelong.make(instance, instance_options.seed)
        except (ValueError, OSError) as exc:
            raise OptionError(str(exc)) from None
    n = int(instance.num_agents)
    shards = sim_options.shards_for(n)
    if fleet.lifecycle and shards:
        raise OptionError(f"--lifecycle manages per-agent nodes: give --shards 0 "
                               f"({n} agents would run as {shards} shards)")
    try:
        namespace = fleet_namespace(fleet.namespace)
    except NamespaceError as exc:
        raise OptionError(str(exc)) from None
    per_process = fleet.agents_per_process or default_agents_per_process(n)
    workdir = Path(tempfile.mkdtemp(prefix="mapf_gpt_fleet_"))
    try:
        log_dir = Path(fleet.log_dir) if fleet.log_dir else workdir
        log_dir.mkdir(parents=True, exist_ok=True)
        profile = None
        if fleet.interface:
            try:
                text = interface_profile(fleet.interface, fleet.peers)
            except ValueError as exc:  # ipaddress: not an IPv4 address
                raise OptionError(f"--interface/--peers: {exc}") from None
            profile = workdir / "fastdds_interface.xml"
            profile.write_text(text)
        try:
            env = fleet_environment(fleet.domain_id, fleet.allow_network, interface_profile_file=profile)
        except ValueError as exc:  # the domain id's range
            raise OptionError(str(exc)) from None
        weights, weights_text = resolve_weights(policy_options, workdir)
    except BaseException:
        shutil.rmtree(workdir, ignore_errors=True)
        raise
    plan = FleetPlan(config, instance, n, shards, per_process if shards == 0 else None,
                     shards == 0 or agent_topics_on(fleet.agent_topics, n), namespace, env,
                     weights, weights_text, workdir, log_dir, workdir / "result.json")

    py = sys.executable
    # The simulator gets the resolved instance and layout, so it builds exactly this one.
    node_instance = dataclasses.replace(
        instance_options, map=instance_options.map_spec, agents=n,
        scen=str(Path(instance_options.scen).resolve()) if instance_options.scen else None)
    ros_ns = ros_arguments(namespace, fleet.use_sim_time)
    node_lifelong = []
    if lifelong.lifelong:
        if lifelong.goals:
            lifelong = dataclasses.replace(lifelong, goals=str(Path(lifelong.goals).resolve()))
        if lifelong_fleet.stream:
            lifelong_fleet = dataclasses.replace(lifelong_fleet,
                                                 stream=str(Path(lifelong_fleet.stream).resolve()))
        node_lifelong = argv_of(lifelong, lifelong_fleet)
    robots = config.part(RobotsOptions)
    sim_argv = [*world_argv(py, robots, config.part(ExecutionOptions), SIMULATOR_MODULE),
                *argv_of(node_instance, dataclasses.replace(sim_options, shards=shards), shield),
                *node_lifelong,
                "--output", str(plan.result_json),
                "--expect-recorder", "true" if fleet.record else "false",
                "--publish-clock", "true" if fleet.use_sim_time else "false",
                "--agent-topics", "true" if plan.agent_topics else "false",
                "--vouch-file", str(plan.vouch_file), *ros_ns]
    plan.processes.append(ProcessSpec("simulator", sim_argv, "simulator"))
    if reload_options.weights_dir:
        reload_options = dataclasses.replace(
            reload_options, weights_dir=str(Path(reload_options.weights_dir).expanduser().resolve()))
    common = argv_of(policy_options.replace(weights=weights), reload_options, skip=("preset",))
    common += ["--num-agents", str(n)]
    if fleet.lifecycle:
        common += ["--lifecycle", "true"]
    if shards == 0:
        for lo in range(0, n, per_process):
            ids = list(range(lo, min(n, lo + per_process)))
            flag = ["--agent-id", str(ids[0])] if len(ids) == 1 else ["--agent-ids", *map(str, ids)]
            name = f"policy_agent_{ids[0]}" if len(ids) == 1 else f"policy_agents_{ids[0]}-{ids[-1]}"
            plan.processes.append(ProcessSpec(name, [py, "-m", POLICY_MODULE, *flag, *common, *ros_ns],
                                              "policy", [in_namespace(namespace, agent_name(i, n)) for i in ids]))
    else:
        for s in range(shards):
            plan.processes.append(ProcessSpec(
                f"policy_shard_{s}", [py, "-m", POLICY_MODULE, "--shard-id", str(s), "--num-shards",
                                      str(shards), "--agent-topics",
                                      "true" if plan.agent_topics else "false", *common, *ros_ns],
                "policy", [in_namespace(namespace, shard_name(s, shards))]))
    if fleet.record:
        plan.processes.append(ProcessSpec(
            "recorder", [py, "-m", RECORDER_MODULE, "--output", str(Path(fleet.record).resolve()), *ros_ns],
            "recorder"))
    if fleet.markers:
        plan.processes.append(ProcessSpec("markers", [py, "-m", MARKER_MODULE, *ros_ns], "markers"))
    if robots.fake_robots:
        plan.processes.append(ProcessSpec("fake_robots", fake_robots_argv(
            py, robots, config.part(FakeRobotOptions), n, instance_options.seed, namespace,
            fleet.domain_id, fleet.allow_network), "robots"))
    return plan
