"""`mapf-gpt fleet`: run one episode as a ROS 2 fleet and report its metrics.

Spawns the simulator node, the policy nodes (one per agent, or one per shard with --shards K)
and, with --record, the recorder node, each as its own process in its own process group. It
waits for the episode, prints the metrics table, writes --output (the episode record: metrics,
every agent's trajectory, startup_seconds) and shuts everything down, on success, on failure
and on Ctrl-C alike; children also die with the launcher (PR_SET_PDEATHSIG), so nothing is
left running. The exit status is non-zero when anything failed: the simulator, the recorder,
or a policy node that died (unless --restart-policy-nodes brought it back).

By default every process is confined to this host: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and
a Fast DDS profile whitelisting 127.0.0.1 (--allow-network turns that off).

This command is the Python API (`from mapf_gpt_ros import Fleet, FleetConfig`) behind a
command line: its options are FleetConfig's fields, and `main` is plan (FleetConfig ->
Fleet), supervise (Fleet.run) and summarize (the table and the failures).
"""
from __future__ import annotations

import logging
import sys

from mapf_gpt_core.commands.options import add_instance_arguments
from mapf_gpt_core.config import add_options
from mapf_gpt_core.policy_options import PolicyOptions
from mapf_gpt_core.lifelong_options import LifelongOptions
from mapf_gpt_core.shield import ShieldConfig
from mapf_gpt_ros.lifelong_fleet import LifelongFleetOptions
from mapf_gpt_ros.fleet_options import FleetOptions, ReloadOptions, SimulatorOptions
from mapf_gpt_ros.fleet_plan import default_agents_per_process, topics_line  # noqa: F401 (public)
from mapf_gpt_ros.fleet_processes import CONFIG_ERROR, node_exit_failure  # noqa: F401 (public)
from mapf_gpt_ros.robots_options import add_robots_arguments, execution_line

DESCRIPTION = __doc__


def add_arguments(parser) -> None:
    g = parser.add_argument_group("instance (as `mapf-gpt run`)")
    add_instance_arguments(g, seed_help="seed of the map generator, the instance, the random-init "
                                        "model and the policy nodes' samplers")
    g = parser.add_argument_group("policy (as `mapf-gpt run`; every policy node gets these)")
    add_options(g, PolicyOptions, skip=("seed",))  # the samplers use the instance --seed
    add_options(g, ReloadOptions)
    g = parser.add_argument_group("simulator")
    add_options(g, SimulatorOptions)
    add_options(g, ShieldConfig)
    add_options(parser, LifelongOptions)
    add_options(parser, LifelongFleetOptions)
    g = parser.add_argument_group("fleet")
    add_options(g, FleetOptions)
    add_robots_arguments(parser)  # --world robots, its execution and fake-robot options


# ------------------------------------------------------------------------------ summary

def metrics_table(summary: dict) -> str:
    m = summary["metrics"]
    rows = [("status", summary["status"]), ("agents", summary["num_agents"]), ("mode", summary["mode"]),
            ("ISR", f"{m.get('ISR', 0):.4f}"), ("CSR", f"{m.get('CSR', 0):.0f}"), ("SoC", m.get("SoC")),
            ("makespan", m.get("makespan")), ("episode length", m.get("ep_length")),
            ("missed actions", m["missed_actions"]), ("rejected messages", m["rejected_messages"]),
            ("late messages", m["late_messages"]),
            ("step latency mean / max", f"{m['mean_step_latency_ms']:.2f} / {m['max_step_latency_ms']:.2f} ms")]
    if "avg_throughput" in m:
        rows.append(("throughput", f"{m['avg_throughput']:.4f} goals per step "
                                   f"({m['goals_reached']} goals reached)"))
    if summary.get("startup_seconds") is not None:
        rows.append(("start-up", f"{summary['startup_seconds']:.2f} s (launch to step 0)"))
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"| {k:<{width}} | {v} |" for k, v in rows)


class _Console(logging.Handler):
    """The fleet logger's lines on the terminal: information as `[fleet] ...` on stdout,
    warnings and errors on stderr."""

    def emit(self, record):
        text = record.getMessage()
        if record.levelno >= logging.WARNING:
            print(text, file=sys.stderr, flush=True)
        else:
            print(f"[fleet] {text}", flush=True)


def main(args) -> int:
    from mapf_gpt_ros.fleet import Fleet, FleetError, log
    from mapf_gpt_ros.fleet_config import FleetConfig

    console = _Console()
    log.addHandler(console)
    log.setLevel(logging.INFO)
    try:
        # plan: every option, the instance, the weights and the outputs, before any process; a
        # bad one raises a MapfGptError that mapf_gpt_core.cli prints (`error: ...`, exit 2)
        fleet = Fleet(FleetConfig.from_args(args), handle_signals=True)
        with fleet:  # supervise
            try:
                result = fleet.run()
            except FleetError as exc:
                failures = exc.failures
                result = None
        # summarize
        if result is not None:
            print(metrics_table(result.record), flush=True)
            if (line := execution_line(result.record)) is not None:
                print(line, flush=True)
            failures = result.failures
        for f in failures:
            print(f"[fleet] FAILED: {f}", file=sys.stderr, flush=True)
        if result is None:
            return 130 if fleet.interrupted is not None else 1
        return result.exit_code
    finally:
        log.removeHandler(console)
