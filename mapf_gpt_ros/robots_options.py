"""`mapf-gpt fleet --world robots`: the options that choose the robots world and its fake robots,
and the argv the launcher gives those processes (no ROS imports).

With `--world robots` the launcher starts mapf_gpt_ros.world_node in the simulator's place
(same policy nodes, same topics for them; robots report on agent_<k>/reported_pose and get
agent_<k>/target), with the execution options (--robot-timeout, --report-wait, ...); with
`--fake-robots` also `mapf-gpt fake-robots` on the fleet's agents, namespace, domain and seed,
with its behaviour options (--delay-prob, --drop-prob, --stop-prob, ...) passed through.
"""
from __future__ import annotations

from dataclasses import dataclass

from mapf_gpt_core.errors import OptionError
from mapf_gpt_core.config import option

WORLD_MODULE = "mapf_gpt_ros.world_node"
FAKE_ROBOTS_MODULE = "mapf_gpt_ros.fake_robots"


@dataclass
class RobotsOptions:
    world: str = option("simulator", "who owns the world: simulator (the simulated grid) or "
                                     "robots (robots report their poses on agent_<k>/reported_pose "
                                     "and get agent_<k>/target; docs/ROS.md, 'Driving real robots')",
                        choices=["simulator", "robots"])
    fake_robots: bool = option(False, "with --world robots: also start `mapf-gpt fake-robots` for "
                                      "the fleet's agents (its behaviour options below)")
    fake_robot_processes: int = option(1, "processes that serve the fake robots")

    def __post_init__(self):
        if self.world not in ("simulator", "robots"):
            raise OptionError(f"--world must be simulator or robots, got {self.world!r}")
        if self.fake_robots and self.world != "robots":
            raise OptionError("--fake-robots needs --world robots")
        if self.fake_robot_processes < 1:
            raise OptionError(f"--fake-robot-processes must be >= 1, got {self.fake_robot_processes}")


def fake_robots_argv(python: str, options: RobotsOptions, behaviour, agents: int, seed: int,
                     namespace: str, domain_id, allow_network: bool) -> list[str]:
    """The fake robots' command line for this fleet."""
    from mapf_gpt_ros.fake_robots import flags_of

    argv = [python, "-m", FAKE_ROBOTS_MODULE, "--agents", str(agents), "--seed", str(seed),
            "--namespace", namespace, "--processes", str(options.fake_robot_processes),
            *flags_of(behaviour)]
    if domain_id is not None:
        argv += ["--domain-id", str(domain_id)]
    if allow_network:
        argv += ["--allow-network"]
    return argv


def add_robots_arguments(parser) -> None:
    """The robots world's option groups of `mapf-gpt fleet`."""
    from mapf_gpt_core.config import add_options
    from mapf_gpt_core.fake_robots import FakeRobotOptions
    from mapf_gpt_core.robot_world import ExecutionOptions

    g = parser.add_argument_group("robots world (--world robots)")
    add_options(g, RobotsOptions)
    add_options(g, ExecutionOptions)
    g = parser.add_argument_group("fake robots (--fake-robots; as `mapf-gpt fake-robots`)")
    add_options(g, FakeRobotOptions)


def world_argv(python: str, options: RobotsOptions, execution, simulator_module: str) -> list[str]:
    """The start of the world process's command line: the simulator, or the robots world node
    with its execution options."""
    if options.world != "robots":
        return [python, "-m", simulator_module]
    from mapf_gpt_ros.nodecli import argv_of

    return [python, "-m", WORLD_MODULE, *argv_of(execution)]


def execution_line(summary: dict) -> str | None:
    """One line on delays, losses and refused reports of a robots-world result (else None)."""
    ex = summary.get("execution")
    if ex is None:
        return None
    d = ex["arrival_delay_s"]
    lost = sorted({e["robot"] for e in ex["lost"]})
    refused = ", ".join(f"{v} {k}" for k, v in ex["refused_reports"].items()) or "none"
    return (f"[fleet] robots: {d['count']} moves, arrival delay mean {d['mean']:.2f} s / max "
            f"{d['max']:.2f} s, {ex['late_arrivals']} late; lost robots {lost or 'none'}"
            f"{' (still lost: ' + str(ex['lost_now']) + ')' if ex['lost_now'] else ''}; "
            f"refused reports: {refused}")
