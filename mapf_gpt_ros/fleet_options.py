"""The fleet's option dataclasses, defined once for `mapf-gpt fleet` and the nodes' parameters.

SimulatorOptions: how the simulator serves the policies (topic layout, waits, pace), flags of
`mapf-gpt fleet` and parameters of the simulator node. ReloadOptions: how a policy node picks
up new weights, flags of the fleet and parameters of every policy node. FleetOptions: what
only the launcher does (processes, output, DDS environment). The instance comes from
mapf_gpt_core.commands.options.InstanceOptions, the policy from
mapf_gpt_core.policy_options.PolicyOptions. No ROS imports.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from mapf_gpt_core.config import option
from mapf_gpt_core.errors import OptionError
from mapf_gpt_ros.geometry import parse_origin




def default_shards(num_agents: int) -> int:
    """0 (one policy node per agent) up to 16 agents, else one shard per 256 agents, at most 4."""
    if num_agents <= 16:
        return 0
    return min(4, math.ceil(num_agents / 256))


@dataclass
class SimulatorOptions:
    shards: int | None = option(
        None, "0: one policy node per agent (per-agent topics); K>0: K shard nodes with batched "
        "inference (default: 0 up to 16 agents, else one shard per 256 agents, at most 4)")
    action_timeout: float = option(
        5.0, "seconds the simulator waits for a step's actions (a missing one is a wait)")
    startup_timeout: float = option(
        180.0, "seconds the simulator waits for every policy node (and the recorder) to connect "
        "before step 0; the episode then starts anyway and missing agents wait")
    step_period: float = option(0.0, "minimum seconds per step (0: as fast as the policies answer)")
    cell_size: float = option(1.0, "metres per grid cell: the resolution of NS/map, so RViz, "
                                   "Foxglove and the markers draw the grid at this scale")
    origin: str = option("0,0", "x,y in metres of the map's corner (cell (0, 0)'s outer corner) "
                                "in frame map: NS/map's info.origin; poses, paths and markers "
                                "are cell centres from there (a negative x: --origin=-2,1)")
    sim_step: float = option(1.0, "with --use-sim-time: simulated seconds per step (the "
                                  "/clock the simulator publishes advances this much per step)")

    def __post_init__(self):
        if self.shards is not None and self.shards < 0:
            raise OptionError(f"shards must be >= 0 (unset: automatic), got {self.shards}")
        if not self.action_timeout > 0:
            raise OptionError(f"action_timeout must be > 0, got {self.action_timeout}")
        if not self.startup_timeout >= 0:
            raise OptionError(f"startup_timeout must be >= 0, got {self.startup_timeout}")
        if not self.step_period >= 0:
            raise OptionError(f"step_period must be >= 0, got {self.step_period}")
        if not self.cell_size > 0:
            raise OptionError(f"cell_size must be > 0, got {self.cell_size}")
        if not self.sim_step > 0:
            raise OptionError(f"sim_step must be > 0, got {self.sim_step}")
        try:
            parse_origin(self.origin)
        except ValueError as exc:
            raise OptionError(str(exc)) from None

    def shards_for(self, num_agents: int) -> int:
        shards = default_shards(num_agents) if self.shards is None else int(self.shards)
        if not 0 <= shards <= num_agents:
            raise OptionError(f"shards must be in 0..{num_agents} (the number of agents), "
                              f"got {shards}")
        return shards


@dataclass
class ReloadOptions:
    watch_weights: bool = option(False, "policy nodes reload when their weights file is "
                                        "replaced on disk")
    watch_period: float = option(0.5, "seconds between checks of the weights file (watch_weights)")
    weights_dir: str | None = option(
        None, "policy nodes reload only files inside this folder (default: the folder of the "
        "start-up weights); a reload of anything else is refused with the reason")

    def __post_init__(self):
        if not self.watch_period > 0:
            raise OptionError(f"watch_period must be > 0, got {self.watch_period}")


MAX_RESTARTS = 3
AGENT_TOPICS_LIMIT = 256  # shard mode publishes agent_<k>/action up to this fleet size (auto)


def agent_topics_on(setting: str, num_agents: int) -> bool:
    """Whether the shard nodes publish agent_<k>/action: `on`, `off`, or `auto` (on up to
    AGENT_TOPICS_LIMIT agents)."""
    if setting not in ("auto", "on", "off"):
        raise OptionError(f"agent_topics must be auto, on or off, got {setting!r}")
    return setting == "on" or (setting == "auto" and num_agents <= AGENT_TOPICS_LIMIT)


@dataclass
class FleetOptions:
    agents_per_process: int | None = option(
        None, "per-agent mode: how many per-agent policy nodes share one process (default: 1 up "
        "to 8 agents, else as many as keep it to one policy process per CPU core)")
    restart_policy_nodes: bool = option(
        False, f"restart a policy node process that dies (at most {MAX_RESTARTS} times each)")
    output: str | None = option(
        None, "write FILE.json: metrics, instance, the trajectory (trajectory[step][agent] = "
        "[row, col]), actions[step][agent], the checkpoint behind each action, step latencies")
    record: str | None = option(None, "write a headless Rerun recording FILE.rrd (recorder node)")
    namespace: str | None = option(
        None, "ROS namespace of the whole fleet: every node and topic lives under it "
        "(NS/simulator, NS/agent_3/action, NS/fleet/state), so fleets with different "
        "namespaces share a domain without crosstalk; a second fleet on a taken namespace is "
        "refused (default: /)")
    domain_id: int | None = option(None, "ROS_DOMAIN_ID of the fleet (default: $ROS_DOMAIN_ID or 0)")
    allow_network: bool = option(False, "let DDS discovery use real network interfaces "
                                        "(default: loopback only)")
    interface: str | None = option(
        None, "IPv4 address of the one network interface DDS may use (implies network use; "
        "the other machines go in --peers); default: loopback only")
    peers: list[str] = option([], "IPv4 addresses of the fleet's other machines (unicast "
                                  "discovery peers, with --interface)")
    log_dir: str | None = option(None, "folder for the nodes' logs (default: a temp folder)")
    markers: bool = option(False, "also run the marker node: NS/fleet/markers "
                                  "(visualization_msgs/MarkerArray of agents, goals, obstacles)")
    timeout: float = option(0.0, "abort the whole fleet after this many seconds (0: no limit)")
    lifecycle: bool = option(
        False, "per-agent mode: the policy nodes are managed (lifecycle) nodes; the launcher "
        "configures (loads the weights) and activates them, and `ros2 lifecycle set "
        "/agent_3 deactivate` pauses one (it waits, its actions counted missing)")
    use_sim_time: bool = option(
        False, "simulated time: the simulator publishes rosgraph_msgs/Clock on /clock (NS/clock "
        "in a namespace), sim_step seconds per step, and every node of the fleet runs with "
        "use_sim_time, so every stamp is simulated time")
    agent_topics: str = option(
        "auto", "shard mode: the shard nodes also publish agent_<k>/action for each of their "
        f"agents, as per-agent nodes do (auto: up to {AGENT_TOPICS_LIMIT} agents; on; off). "
        "fleet/actions carries every agent's action in every mode", choices=["auto", "on", "off"])

    def __post_init__(self):
        if self.agents_per_process is not None and self.agents_per_process < 1:
            raise OptionError(f"agents_per_process must be >= 1, got {self.agents_per_process}")
        if not self.timeout >= 0:
            raise OptionError(f"timeout must be >= 0, got {self.timeout}")
        agent_topics_on(self.agent_topics, 1)  # the name's check
