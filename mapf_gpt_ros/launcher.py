"""`mapf-gpt fleet`: run one episode as a ROS 2 fleet and report its metrics.

Spawns the simulator node, the policy nodes (one per agent, or one per shard with --shards K)
and, with --record, the recorder node, each as its own process in its own process group. It
waits for the episode, prints the metrics table, writes --output (metrics and every agent's
trajectory) and shuts everything down, on success, on failure and on Ctrl-C alike; children
also die with the launcher (PR_SET_PDEATHSIG), so nothing is left running. The exit status is
non-zero when anything failed: the simulator, the recorder, or a policy node that died (unless
--restart-policy-nodes brought it back).

By default every process is confined to this host: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and
a Fast DDS profile whitelisting 127.0.0.1 (--allow-network turns that off).
"""
from __future__ import annotations

import ctypes
import dataclasses
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mapf_gpt_core.commands.options import DEFAULT_WEIGHTS, InstanceOptions, add_instance_arguments
from mapf_gpt_core.config import add_options, from_args
from mapf_gpt_core.policy_options import OptionError, PolicyOptions
from mapf_gpt_core.shield import ShieldConfig
from mapf_gpt_ros.fleet_options import (MAX_RESTARTS, FleetOptionError, FleetOptions, ReloadOptions,
                                        SimulatorOptions, default_shards)

DESCRIPTION = __doc__

POLICY_MODULE = "mapf_gpt_ros.policy_node"
SIMULATOR_MODULE = "mapf_gpt_ros.simulator_node"
RECORDER_MODULE = "mapf_gpt_ros.recorder_node"
MARKER_MODULE = "mapf_gpt_ros.marker_node"
CONFIG_ERROR = 2  # exit status of a node that refused its parameters or weights


def node_exit_failure(name: str, rc: int) -> str:
    """What a policy node's exit status says. A node returns CONFIG_ERROR only from its
    start-up (it refused its parameters or weights); any other status means it died serving."""
    if rc == CONFIG_ERROR:
        return f"{name} could not start: it refused its parameters or weights (exit code {rc}, see its log)"
    if rc < 0:
        try:
            how = f"killed by {signal.Signals(-rc).name}"
        except ValueError:
            how = f"killed by signal {-rc}"
        return f"{name} died during the episode: {how}"
    return f"{name} died during the episode with exit code {rc}"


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
    g = parser.add_argument_group("fleet")
    add_options(g, FleetOptions)


# ------------------------------------------------------------------------------ processes

def _die_with_parent() -> None:
    """Runs in the child before exec: SIGKILL it when the launcher dies (Linux prctl)."""
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except OSError:
        pass


class Child:
    def __init__(self, name: str, argv: list[str], env: dict, log_dir: Path, role: str):
        self.name, self.argv, self.env, self.role = name, argv, env, role
        self.log_path = log_dir / f"{name}.log"
        self.restarts = 0
        self.proc: subprocess.Popen | None = None
        self.start()

    def start(self) -> None:
        log = open(self.log_path, "ab")
        self.proc = subprocess.Popen(self.argv, env=self.env, stdout=log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, start_new_session=True,
                                     preexec_fn=_die_with_parent)
        log.close()

    @property
    def pid(self) -> int:
        return self.proc.pid

    def poll(self):
        return self.proc.poll()

    def signal(self, sig) -> None:
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, sig)
            except ProcessLookupError:
                pass

    def tail(self, lines: int = 15) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""


def _stop_all(children: list[Child], grace: float = 5.0) -> None:
    """SIGINT every process group, then SIGKILL what is still there after `grace` seconds."""
    for c in children:
        c.signal(signal.SIGINT)
    deadline = time.monotonic() + grace
    for c in children:
        try:
            c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            pass
    for c in children:
        if c.poll() is None:
            c.signal(signal.SIGKILL)
            c.proc.wait()
        else:  # the leader is gone; make sure nothing of its group lingers
            try:
                os.killpg(c.proc.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass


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


# ------------------------------------------------------------------------------ main

def _resolve_weights(policy: PolicyOptions, workdir: Path) -> tuple[str, str]:
    """(checkpoint path every policy node loads, how to describe it); CheckpointError."""
    weights = policy.weights
    if weights is None and DEFAULT_WEIGHTS.exists():
        weights = str(DEFAULT_WEIGHTS)
    if weights:
        path = Path(weights).expanduser().resolve()
        from mapf_gpt_core.model import read_checkpoint
        read_checkpoint(path)  # fail here, clearly, rather than in every policy node
        return str(path), f"{path}"
    from mapf_gpt_core.model import random_model, save_checkpoint
    print(f"WARNING: no --weights given and {DEFAULT_WEIGHTS} does not exist: using a RANDOM "
          f"initialisation of preset {policy.preset} (seed {policy.seed}). Its actions are "
          f"meaningless; pass --weights FILE for a trained model.", file=sys.stderr, flush=True)
    path = workdir / f"random_{policy.preset}_seed{policy.seed}.pt"
    save_checkpoint(path, random_model(policy.preset, seed=policy.seed), note="random init (mapf-gpt fleet)")
    return str(path), f"random-init {policy.preset} (seed {policy.seed})"


def metrics_table(summary: dict) -> str:
    m = summary["metrics"]
    rows = [("status", summary["status"]), ("agents", summary["num_agents"]), ("mode", summary["mode"]),
            ("ISR", f"{m.get('ISR', 0):.4f}"), ("CSR", f"{m.get('CSR', 0):.0f}"), ("SoC", m.get("SoC")),
            ("makespan", m.get("makespan")), ("episode length", m.get("ep_length")),
            ("missed actions", m["missed_actions"]), ("rejected messages", m["rejected_messages"]),
            ("late messages", m["late_messages"]),
            ("step latency mean / max", f"{m['mean_step_latency_ms']:.2f} / {m['max_step_latency_ms']:.2f} ms")]
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"| {k:<{width}} | {v} |" for k, v in rows)


def main(args) -> int:
    from mapf_gpt_core.commands.outputs import check_outputs
    from mapf_gpt_core.fileio import OutputError, atomic_write_json
    from mapf_gpt_core.model import CheckpointError
    from mapf_gpt_ros.environment import fleet_environment
    from mapf_gpt_ros.name_guard import NAME_TAKEN
    from mapf_gpt_ros.naming import NamespaceError, agent_name, fleet_namespace, in_namespace, shard_name
    from mapf_gpt_ros.publisher_registry import vouch
    from mapf_gpt_ros.nodecli import argv_of

    try:
        instance_options = from_args(InstanceOptions, args)
        policy_options = from_args(PolicyOptions, args)
        reload_options = from_args(ReloadOptions, args)
        sim_options = from_args(SimulatorOptions, args)
        fleet = from_args(FleetOptions, args)
    except (OptionError, FleetOptionError) as exc:
        print(f"mapf-gpt fleet: {exc}", file=sys.stderr)
        return 2
    try:
        shield = from_args(ShieldConfig, args)
    except ValueError as exc:  # ShieldConfig's verdict on a name, ranking or weight
        print(f"mapf-gpt fleet: {exc}", file=sys.stderr)
        return 2
    for name in ("agents", "max_steps"):
        if getattr(instance_options, name) < 1:
            print(f"mapf-gpt fleet: --{name.replace('_', '-')} must be >= 1", file=sys.stderr)
            return 2
    # before the instance, the weights or any process: a result that cannot be written is refused
    if status := check_outputs(files={"--output": fleet.output, "--record": fleet.record},
                               folders={"--log-dir": fleet.log_dir},
                               inputs={"--weights": policy_options.weights or DEFAULT_WEIGHTS, "--map": instance_options.map,
                                       "--scen": instance_options.scen}):
        return status
    try:
        instance = instance_options.make()
    except (ValueError, OSError) as exc:  # make_instance's user errors: bad map, scen, agents
        print(f"mapf-gpt fleet: {exc}", file=sys.stderr)
        return 2
    n = int(instance.num_agents)
    try:
        shards = sim_options.shards_for(n)
        namespace = fleet_namespace(fleet.namespace)
    except (FleetOptionError, NamespaceError) as exc:
        print(f"mapf-gpt fleet: {exc}", file=sys.stderr)
        return 2
    per_process = fleet.agents_per_process or default_agents_per_process(n)
    workdir = Path(tempfile.mkdtemp(prefix="mapf_gpt_fleet_"))
    log_dir = Path(fleet.log_dir) if fleet.log_dir else workdir
    log_dir.mkdir(parents=True, exist_ok=True)
    profile = None
    if fleet.interface:
        from mapf_gpt_ros.environment import interface_profile
        try:
            text = interface_profile(fleet.interface, fleet.peers)
        except ValueError as exc:  # ipaddress: not an IPv4 address
            print(f"mapf-gpt fleet: --interface/--peers: {exc}", file=sys.stderr)
            shutil.rmtree(workdir, ignore_errors=True)
            return 2
        profile = workdir / "fastdds_interface.xml"
        profile.write_text(text)
    env = fleet_environment(fleet.domain_id, fleet.allow_network, interface_profile_file=profile)
    try:
        weights, weights_text = _resolve_weights(policy_options, workdir)
    except (CheckpointError, OSError) as exc:
        print(f"mapf-gpt fleet: {exc}", file=sys.stderr)
        shutil.rmtree(workdir, ignore_errors=True)
        return 2
    # The simulator writes into the work folder; --output is replaced (atomically) only by the
    # finished summary, so an old file there survives a failed run.
    result_json = workdir / "result.json"
    vouch_file = workdir / "vouched"  # restarted policy nodes, for the simulator (private folder)

    py = sys.executable
    # The simulator gets the resolved instance and layout, so it builds exactly this one.
    node_instance = dataclasses.replace(
        instance_options, map=instance_options.map_spec, agents=n,
        scen=str(Path(instance_options.scen).resolve()) if instance_options.scen else None)
    sim_argv = [py, "-m", SIMULATOR_MODULE,
                *argv_of(node_instance, dataclasses.replace(sim_options, shards=shards), shield),
                "--output", str(result_json), "--expect-recorder", "true" if fleet.record else "false",
                "--vouch-file", str(vouch_file)]
    if reload_options.weights_dir:
        reload_options = dataclasses.replace(
            reload_options, weights_dir=str(Path(reload_options.weights_dir).expanduser().resolve()))
    policy_common = argv_of(policy_options.replace(weights=weights), reload_options, skip=("preset",))
    policy_common += ["--num-agents", str(n)]
    args_map = instance_options.map_spec or instance_options.scen
    # Every node of the fleet under one namespace, the ROS way (all names are relative).
    ros_ns = [] if namespace == "/" else ["--ros-args", "-r", f"__ns:={namespace}"]
    sim_argv += ros_ns

    children: list[Child] = []
    interrupted = {"sig": None}

    def on_signal(signum, _frame):
        interrupted["sig"] = signum
    old_handlers = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    started = time.monotonic()
    mode = ("per-agent" if shards == 0 else f"{shards} shards") + f", shield {shield.describe()}"
    print(f"[fleet] {n} agents on {args_map} ({mode}), namespace {namespace}, weights: {weights_text}, "
          f"domain {env.get('ROS_DOMAIN_ID', '0')}, "
          f"{'interface ' + fleet.interface if fleet.interface else 'network allowed' if fleet.allow_network else 'loopback only'}, "
          f"logs in {log_dir}" + ("" if fleet.log_dir else " (removed at the end; --log-dir keeps them)"), flush=True)
    failures: list[str] = []
    try:
        simulator = Child("simulator", sim_argv, env, log_dir, "simulator")
        children.append(simulator)
        policies: list[Child] = []
        if shards == 0:
            per = per_process
            for lo in range(0, n, per):
                ids = list(range(lo, min(n, lo + per)))
                flag = ["--agent-id", str(ids[0])] if len(ids) == 1 else ["--agent-ids", *map(str, ids)]
                name = f"policy_agent_{ids[0]}" if len(ids) == 1 else f"policy_agents_{ids[0]}-{ids[-1]}"
                policies.append(Child(name, [py, "-m", POLICY_MODULE, *flag, *policy_common, *ros_ns],
                                      env, log_dir, "policy"))
                policies[-1].node_names = [in_namespace(namespace, agent_name(i, n)) for i in ids]
        else:
            for s in range(shards):
                policies.append(Child(f"policy_shard_{s}", [py, "-m", POLICY_MODULE, "--shard-id", str(s),
                                      "--num-shards", str(shards), *policy_common, *ros_ns],
                                      env, log_dir, "policy"))
                policies[-1].node_names = [in_namespace(namespace, shard_name(s, shards))]
        children += policies
        recorder = None
        if fleet.record:
            recorder = Child("recorder", [py, "-m", RECORDER_MODULE, "--output", str(Path(fleet.record).resolve()),
                                          *ros_ns], env, log_dir, "recorder")
            children.append(recorder)
        if fleet.markers:
            children.append(Child("markers", [py, "-m", MARKER_MODULE, *ros_ns], env, log_dir, "markers"))
        print(f"[fleet] started {len(children)} processes (1 simulator, {len(policies)} policy"
              f"{', 1 recorder' if recorder else ''}{', 1 marker node' if fleet.markers else ''})",
              flush=True)

        fatal = None
        while simulator.poll() is None:
            if interrupted["sig"] is not None:
                break
            if fleet.timeout and time.monotonic() - started > fleet.timeout:
                failures.append(f"fleet timeout after {fleet.timeout:.0f} s")
                break
            for c in policies:
                rc = c.poll()
                if rc is None:
                    continue
                if fleet.restart_policy_nodes and c.restarts < MAX_RESTARTS:
                    c.restarts += 1
                    print(f"[fleet] {c.name} exited with {rc}; restarting ({c.restarts}/{MAX_RESTARTS})", flush=True)
                    vouch(vouch_file, c.node_names)  # before it starts: the simulator may take its new publisher
                    c.start()
                elif not getattr(c, "reported", False):
                    c.reported = True
                    failures.append(node_exit_failure(c.name, rc))
                    print(f"[fleet] {c.name} exited with {rc}; its agents wait from now on", flush=True)
                    if rc == CONFIG_ERROR:  # bad weights or parameters: every node will fail alike
                        fatal = "stopping the fleet: every policy node gets the same parameters and weights"
                    elif rc == NAME_TAKEN:
                        fatal = f"another fleet already serves namespace {namespace} on this domain"
                if fatal:
                    break
            if fatal:
                failures.append(fatal)
                break
            if recorder is not None and recorder.poll() not in (None, 0) and not getattr(recorder, "reported", False):
                recorder.reported = True  # (0: it saw the final state and finished its file)
                failures.append(f"recorder exited early with {recorder.poll()}")
            time.sleep(0.05)

        if interrupted["sig"] is not None or simulator.poll() is None:
            if interrupted["sig"] is not None:
                print("[fleet] interrupted: stopping the fleet", flush=True)
            simulator.signal(signal.SIGINT)
            try:
                simulator.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                simulator.signal(signal.SIGKILL)
        sim_rc = simulator.proc.wait()
        if sim_rc == NAME_TAKEN:
            failures.append(f"another fleet already runs on namespace {namespace} "
                            f"(domain {env.get('ROS_DOMAIN_ID', '0')}): choose another --namespace")
        elif sim_rc != 0:
            failures.append(f"simulator exited with {sim_rc}")
        if recorder is not None:
            try:  # the recorder ends by itself once it has seen the final state
                rc = recorder.proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                recorder.signal(signal.SIGINT)
                try:
                    rc = recorder.proc.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    rc = "killed"
            if rc != 0 and not getattr(recorder, "reported", False):
                failures.append(f"recorder exited with {rc}")
    finally:
        _stop_all(children)
        for s, h in old_handlers.items():
            signal.signal(s, h)

    summary = None
    result_kept = False
    if result_json.exists():
        summary = json.loads(result_json.read_text())
        summary["fleet"] = {
            "weights": weights_text, "shards": shards, "agents_per_process": per_process if shards == 0 else None,
            "processes": len(children), "restarts": {c.name: c.restarts for c in children if c.restarts},
            "failures": failures, "wall_time_s": round(time.monotonic() - started, 3),
            "log_dir": str(log_dir),
        }
        try:
            atomic_write_json(fleet.output or result_json, summary, indent=None)
        except OutputError as exc:
            failures.append(f"{exc} (the simulator's result is kept in {result_json})")
            result_kept = True
        print(metrics_table(summary), flush=True)
    else:
        failures.append("the simulator wrote no result")
    for f in failures:
        print(f"[fleet] FAILED: {f}", file=sys.stderr, flush=True)
    for c in children:
        rc = c.poll()
        if c.role != "policy" and rc not in (0, None) or any(c.name in f for f in failures):
            print(f"[fleet] --- last lines of {c.log_path} ---\n{c.tail()}", file=sys.stderr, flush=True)
    if not result_kept:  # the work folder goes on every path, unless it holds the only result
        shutil.rmtree(workdir, ignore_errors=True)
    if interrupted["sig"] is not None:
        return 130
    return 1 if failures else 0
