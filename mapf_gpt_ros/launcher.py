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

from mapf_gpt_core.commands.options import DEFAULT_MAP, DEFAULT_WEIGHTS, add_instance_arguments

DESCRIPTION = __doc__

POLICY_MODULE = "mapf_gpt_ros.policy_node"
SIMULATOR_MODULE = "mapf_gpt_ros.simulator_node"
RECORDER_MODULE = "mapf_gpt_ros.recorder_node"
MAX_RESTARTS = 3
CONFIG_ERROR = 2  # exit status of a node that refused its parameters or weights


def add_arguments(parser) -> None:
    g = parser.add_argument_group("instance (as `mapf-gpt run`)")
    add_instance_arguments(g, seed_help="seed of the map generator, the instance, the random-init "
                                        "model and the policy nodes' samplers")
    g = parser.add_argument_group("policy (as `mapf-gpt run`)")
    g.add_argument("--weights", default=None,
                   help="checkpoint file in MAPF-GPT's layout (default: weights/default.pt of the "
                   "repository if present, else a seeded random init of --preset, with a warning)")
    g.add_argument("--preset", default="2M", help="model size of the random init used without weights: "
                   "tiny, small, 2M, 6M or 85M")
    g.add_argument("--device", default=None,
                   help="torch device of the policy nodes: cpu, cuda, cuda:N or mps (default: CUDA, "
                   "then MPS, then CPU)")
    g.add_argument("--greedy", action="store_true",
                   help="take the most likely action (default: sample, seeded by --seed; only one "
                   "shard reproduces the in-process sampler's stream exactly)")
    g.add_argument("--precision", default="auto", choices=["auto", "float32", "bfloat16"],
                   help="inference precision; auto = bf16 autocast where the hardware has native bf16")
    g.add_argument("--batch-size", type=int, default=None, help="agents per model call in a shard node")
    g.add_argument("--threads", type=int, default=1, help="torch CPU threads per policy process")
    g = parser.add_argument_group("fleet")
    g.add_argument("--shards", type=int, default=None,
                   help="0: one policy node per agent (per-agent topics); K>0: K shard nodes with "
                   "batched inference (default: 0 up to 16 agents, else one shard per 256 agents, "
                   "at most 4)")
    g.add_argument("--agents-per-process", type=int, default=None,
                   help="per-agent mode: how many per-agent policy nodes share one process (default: "
                   "1 up to 8 agents, else as many as keep it to one policy process per CPU core)")
    g.add_argument("--action-timeout", type=float, default=5.0,
                   help="seconds the simulator waits for a step's actions (a missing one is a wait)")
    g.add_argument("--startup-timeout", type=float, default=180.0,
                   help="seconds to wait for every node to connect before step 0")
    g.add_argument("--step-period", type=float, default=0.0, help="minimum seconds per step (0: free-running)")
    g.add_argument("--restart-policy-nodes", action="store_true",
                   help=f"restart a policy node process that dies (at most {MAX_RESTARTS} times each)")
    g.add_argument("--watch-weights", action="store_true",
                   help="policy nodes reload when the --weights file is replaced on disk")
    g = parser.add_argument_group("output and ROS")
    g.add_argument("--output", default=None,
                   help="write FILE.json: metrics, instance, the trajectory (trajectory[step][agent] = "
                   "[row, col]), actions[step][agent], the checkpoint behind each action, step latencies")
    g.add_argument("--record", default=None, help="write a headless Rerun recording FILE.rrd (recorder node)")
    g.add_argument("--domain-id", type=int, default=None,
                   help="ROS_DOMAIN_ID of the fleet (default: $ROS_DOMAIN_ID or 0)")
    g.add_argument("--allow-network", action="store_true",
                   help="let DDS discovery use real network interfaces (default: loopback only)")
    g.add_argument("--log-dir", default=None, help="folder for the nodes' logs (default: a temp folder)")
    g.add_argument("--timeout", type=float, default=0.0,
                   help="abort the whole fleet after this many seconds (0: no limit)")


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


def default_shards(num_agents: int) -> int:
    if num_agents <= 16:
        return 0
    return min(4, math.ceil(num_agents / 256))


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

def _resolve_weights(args, workdir: Path) -> tuple[str, str]:
    weights = args.weights
    if weights is None and DEFAULT_WEIGHTS.exists():
        weights = str(DEFAULT_WEIGHTS)
    if weights:
        path = Path(weights).expanduser().resolve()
        from mapf_gpt_core.model import read_checkpoint
        read_checkpoint(path)  # fail here, clearly, rather than in every policy node
        return str(path), f"{path}"
    from mapf_gpt_core.model import random_model, save_checkpoint
    print(f"WARNING: no --weights given and {DEFAULT_WEIGHTS} does not exist: using a RANDOM "
          f"initialisation of preset {args.preset} (seed {args.seed}). Its actions are "
          f"meaningless; pass --weights FILE for a trained model.", file=sys.stderr, flush=True)
    path = workdir / f"random_{args.preset}_seed{args.seed}.pt"
    save_checkpoint(path, random_model(args.preset, seed=args.seed), note="random init (mapf-gpt fleet)")
    return str(path), f"random-init {args.preset} (seed {args.seed})"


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
    from mapf_gpt_ros.environment import fleet_environment

    for name in ("agents", "max_steps", "agents_per_process", "batch_size"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            raise SystemExit(f"mapf-gpt fleet: --{name.replace('_', '-')} must be >= 1")
    if args.action_timeout <= 0:
        raise SystemExit("mapf-gpt fleet: --action-timeout must be > 0")
    workdir = Path(tempfile.mkdtemp(prefix="mapf_gpt_fleet_"))
    log_dir = Path(args.log_dir) if args.log_dir else workdir
    log_dir.mkdir(parents=True, exist_ok=True)
    env = fleet_environment(args.domain_id, args.allow_network)

    from mapf_gpt_core.instances import make_instance
    map_spec = args.map if args.map is not None or args.scen is not None else DEFAULT_MAP
    try:
        instance = make_instance(map_spec, args.agents, seed=args.seed, scen=args.scen,
                                 max_distance=args.max_distance)
    except (ValueError, OSError) as exc:
        print(f"mapf-gpt fleet: {exc}", file=sys.stderr)
        return 2
    n = int(len(instance.starts))
    per_process = args.agents_per_process or default_agents_per_process(n)
    shards = default_shards(n) if args.shards is None else args.shards
    if not 0 <= shards <= n:
        raise SystemExit(f"mapf-gpt fleet: --shards must be in 0..{n} (the number of agents), got {shards}")
    try:
        weights, weights_text = _resolve_weights(args, workdir)
    except Exception as exc:
        print(f"mapf-gpt fleet: {exc}", file=sys.stderr)
        return 2
    result_json = Path(args.output).resolve() if args.output else workdir / "result.json"
    if result_json.exists():
        result_json.unlink()

    py = sys.executable
    sim_argv = [py, "-m", SIMULATOR_MODULE, "--map", map_spec or "", "--agents", str(n), "--seed", str(args.seed),
                "--max-steps", str(args.max_steps), "--shards", str(shards),
                "--action-timeout", str(args.action_timeout), "--startup-timeout", str(args.startup_timeout),
                "--step-period", str(args.step_period), "--output", str(result_json),
                "--expect-recorder", "true" if args.record else "false"]
    if args.scen:
        sim_argv += ["--scen", str(Path(args.scen).resolve())]
    if args.max_distance is not None:
        sim_argv += ["--max-distance", str(args.max_distance)]
    policy_common = ["--weights", weights, "--num-agents", str(n), "--device", args.device or "",
                     "--precision", args.precision, "--batch-size", str(args.batch_size or 0),
                     "--greedy", "true" if args.greedy else "false", "--seed", str(args.seed),
                     "--threads", str(args.threads), "--watch-weights", "true" if args.watch_weights else "false"]

    children: list[Child] = []
    interrupted = {"sig": None}

    def on_signal(signum, _frame):
        interrupted["sig"] = signum
    old_handlers = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    started = time.monotonic()
    mode = "per-agent" if shards == 0 else f"{shards} shards"
    print(f"[fleet] {n} agents on {args.map} ({mode}), weights: {weights_text}, "
          f"domain {env.get('ROS_DOMAIN_ID', '0')}, {'network allowed' if args.allow_network else 'loopback only'}, "
          f"logs in {log_dir}" + ("" if args.log_dir else " (removed after a clean run)"), flush=True)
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
                policies.append(Child(name, [py, "-m", POLICY_MODULE, *flag, *policy_common], env, log_dir, "policy"))
        else:
            for s in range(shards):
                policies.append(Child(f"policy_shard_{s}", [py, "-m", POLICY_MODULE, "--shard-id", str(s),
                                      "--num-shards", str(shards), *policy_common], env, log_dir, "policy"))
        children += policies
        recorder = None
        if args.record:
            recorder = Child("recorder", [py, "-m", RECORDER_MODULE, "--output", str(Path(args.record).resolve())],
                             env, log_dir, "recorder")
            children.append(recorder)
        print(f"[fleet] started {len(children)} processes (1 simulator, {len(policies)} policy"
              f"{', 1 recorder' if recorder else ''})", flush=True)

        fatal = None
        while simulator.poll() is None:
            if interrupted["sig"] is not None:
                break
            if args.timeout and time.monotonic() - started > args.timeout:
                failures.append(f"fleet timeout after {args.timeout:.0f} s")
                break
            for c in policies:
                rc = c.poll()
                if rc is None:
                    continue
                if args.restart_policy_nodes and c.restarts < MAX_RESTARTS:
                    c.restarts += 1
                    print(f"[fleet] {c.name} exited with {rc}; restarting ({c.restarts}/{MAX_RESTARTS})", flush=True)
                    c.start()
                elif not getattr(c, "reported", False):
                    c.reported = True
                    failures.append(f"{c.name} exited with {rc} during the episode")
                    print(f"[fleet] {c.name} exited with {rc}; its agents wait from now on", flush=True)
                    if rc == CONFIG_ERROR:  # bad weights or parameters: every node will fail alike
                        fatal = f"{c.name} could not start (see its log)"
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
        if sim_rc != 0:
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
    if result_json.exists():
        summary = json.loads(result_json.read_text())
        summary["fleet"] = {
            "weights": weights_text, "shards": shards, "agents_per_process": per_process if shards == 0 else None,
            "processes": len(children), "restarts": {c.name: c.restarts for c in children if c.restarts},
            "failures": failures, "wall_time_s": round(time.monotonic() - started, 3),
            "log_dir": str(log_dir),
        }
        result_json.write_text(json.dumps(summary))
        print(metrics_table(summary), flush=True)
    else:
        failures.append("the simulator wrote no result")
    for f in failures:
        print(f"[fleet] FAILED: {f}", file=sys.stderr, flush=True)
    for c in children:
        rc = c.poll()
        if c.role != "policy" and rc not in (0, None) or any(c.name in f for f in failures):
            print(f"[fleet] --- last lines of {c.log_path} ---\n{c.tail()}", file=sys.stderr, flush=True)
    if not failures and interrupted["sig"] is None and args.log_dir is None:
        shutil.rmtree(workdir, ignore_errors=True)  # kept (logs, weights) when something failed
    if interrupted["sig"] is not None:
        return 130
    return 1 if failures else 0
