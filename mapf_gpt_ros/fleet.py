"""The Python API of a ROS 2 fleet: start it, run one episode, get the result as an object.

    from mapf_gpt_ros import Fleet, FleetConfig

    with Fleet(FleetConfig(map="random:20x20:0.2", agents=16, seed=0, max_steps=64)) as fleet:
        result = fleet.run()
    print(result.status, result.metrics["ISR"], result.startup_seconds)

`Fleet(config)` plans the fleet at once (fleet_plan.plan_fleet: bad options, weights or
outputs raise before any process exists); `start()` (or entering the `with` block) starts the
simulator, the policy nodes and, as asked, the recorder and the marker node, each in its own
process group; `run()` waits for the episode (starting the fleet first if needed) and returns
a FleetResult; `reload(path)` hot-reloads the weights of every policy node of this fleet;
`stop()` ends every process (leaving the `with` block does it too, also on an exception).

A Fleet prints nothing: it logs to the `mapf_gpt_ros.fleet` logger (a NullHandler by
default; `mapf-gpt fleet` attaches its own). It installs no signal handler unless
`handle_signals=True`: then SIGINT and SIGTERM end the episode cleanly (`result.interrupted`)
and the old handlers come back at `stop()`. Without it a KeyboardInterrupt propagates out
of `run()` and the `with` block still stops every process.
"""
from __future__ import annotations

import json
import logging
import signal
import subprocess
import time
from dataclasses import dataclass, field

import numpy as np

from mapf_gpt_core.errors import MapfGptError
from mapf_gpt_core.fileio import OutputError, atomic_write_json
from mapf_gpt_ros.fleet_config import FleetConfig
from mapf_gpt_ros.fleet_options import MAX_RESTARTS, FleetOptions
from mapf_gpt_ros.fleet_plan import FleetPlan, plan_fleet
from mapf_gpt_ros.fleet_processes import CONFIG_ERROR, Child, node_exit_failure, stop_all

log = logging.getLogger("mapf_gpt_ros.fleet")
log.addHandler(logging.NullHandler())

POLL_S = 0.05


class FleetError(MapfGptError, RuntimeError):
    """The fleet produced no result (the simulator wrote none); `failures` says why."""

    def __init__(self, failures: list[str]):
        super().__init__("; ".join(failures) or "the fleet produced no result")
        self.failures = list(failures)


@dataclass
class FleetResult:
    """One episode of a fleet. `record` is the whole episode record, as `--output` holds it
    (mapf_gpt_core.episode_record plus `fleet` and `startup_seconds`)."""

    status: str                   # success | truncated | aborted
    metrics: dict                 # the metrics table's keys: ISR, CSR, SoC, makespan, ...
    trajectories: np.ndarray      # (T+1, N, 2) int64: trajectories[step][agent] = (row, col)
    actions: np.ndarray           # (T, N) int64 executed actions
    missed_actions: int
    rejected_messages: int
    late_messages: int
    startup_seconds: float | None  # launch -> step 0 (None when the episode never began)
    wall_seconds: float
    failures: list[str] = field(default_factory=list)
    interrupted: bool = False
    record: dict = field(default_factory=dict, repr=False)

    @property
    def ok(self) -> bool:
        return not self.failures and not self.interrupted

    @property
    def exit_code(self) -> int:
        """What `mapf-gpt fleet` exits with: 0, 1 (a failure) or 130 (interrupted)."""
        return 130 if self.interrupted else (1 if self.failures else 0)


class Fleet:
    """`Fleet(config, handle_signals=False)`: see the module docstring."""

    def __init__(self, config: FleetConfig, *, handle_signals: bool = False):
        self.config = config
        self.options: FleetOptions = config.part(FleetOptions)
        self.plan: FleetPlan = plan_fleet(config)  # raises before anything runs
        self.handle_signals = handle_signals
        self.children: list[Child] = []
        self.failures: list[str] = []
        self.interrupted: int | None = None
        self.launched_unix: float | None = None
        self._started = None
        self._old_handlers: dict = {}
        self._result: FleetResult | None = None
        self._stopped = False

    # ------------------------------------------------------------------ context
    def __enter__(self) -> Fleet:
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def simulator(self) -> Child | None:
        return next((c for c in self.children if c.role == "simulator"), None)

    @property
    def running(self) -> bool:
        sim = self.simulator
        return sim is not None and sim.poll() is None

    # ------------------------------------------------------------------ start
    def start(self) -> None:
        """Start every process of the plan (once)."""
        if self._started is not None:
            return
        if self._stopped:
            raise FleetError(["this fleet was stopped; make a new Fleet"])
        if self.handle_signals:
            def on_signal(signum, _frame):
                self.interrupted = signum
            self._old_handlers = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        plan = self.plan
        for line in plan.lines():
            log.info(line)
        self._started = time.monotonic()
        self.launched_unix = time.time()
        try:
            for spec in plan.processes:
                self.children.append(Child(spec.name, spec.argv, plan.env, plan.log_dir, spec.role))
        except BaseException:
            self.stop()
            raise
        roles = [c.role for c in self.children]
        if self.options.lifecycle:
            self._bring_up()
        log.info(f"started {len(self.children)} processes (1 simulator, {roles.count('policy')} policy"
                 f"{', 1 recorder' if 'recorder' in roles else ''}"
                 f"{', 1 marker node' if 'markers' in roles else ''})")

    # ------------------------------------------------------------------ run
    def run(self, timeout: float | None = None) -> FleetResult:
        """Run the episode to its end and return its result (FleetError when the simulator
        wrote none). `timeout` (s, default the config's `timeout`; 0 none) aborts it."""
        if self._result is not None:
            return self._result
        if self._stopped:
            raise FleetError(["this fleet was stopped before its episode ended; make a new Fleet"])
        self.start()
        self._supervise(self.options.timeout if timeout is None else timeout)
        self._wind_down()
        self._result = self._summarize()
        return self._result

    def _supervise(self, timeout: float) -> None:
        """Until the simulator exits, a fatal failure, the timeout or a signal; restarts dead
        policy nodes when asked."""
        namespace = self.plan.namespace
        policies = [c for c in self.children if c.role == "policy"]
        recorder = next((c for c in self.children if c.role == "recorder"), None)
        simulator = self.simulator
        while simulator.poll() is None and self.interrupted is None:
            if timeout and time.monotonic() - self._started > timeout:
                self.failures.append(f"fleet timeout after {timeout:.0f} s")
                return
            fatal = None
            for c in policies:
                rc = c.poll()
                if rc is None:
                    continue
                if self.options.restart_policy_nodes and c.restarts < MAX_RESTARTS:
                    c.restarts += 1
                    log.info(f"{c.name} exited with {rc}; restarting ({c.restarts}/{MAX_RESTARTS})")
                    from mapf_gpt_ros.publisher_registry import vouch
                    spec = next(s for s in self.plan.processes if s.name == c.name)
                    vouch(self.plan.vouch_file, spec.node_names)  # before it starts: see publisher_registry
                    c.start()
                elif not c.reported:
                    c.reported = True
                    self.failures.append(node_exit_failure(c.name, rc))
                    log.info(f"{c.name} exited with {rc}; its agents wait from now on")
                    from mapf_gpt_ros.name_guard import NAME_TAKEN
                    if rc == CONFIG_ERROR:  # bad weights or parameters: every node will fail alike
                        fatal = "stopping the fleet: every policy node gets the same parameters and weights"
                    elif rc == NAME_TAKEN:
                        fatal = f"another fleet already serves namespace {namespace} on this domain"
                if fatal:
                    break
            if fatal:
                self.failures.append(fatal)
                return
            if recorder is not None and recorder.poll() not in (None, 0) and not recorder.reported:
                recorder.reported = True  # (0: it saw the final state and finished its file)
                self.failures.append(f"recorder exited early with {recorder.poll()}")
            time.sleep(POLL_S)

    def _wind_down(self) -> None:
        """Stop the simulator if it still runs, collect its status, let the recorder finish."""
        from mapf_gpt_ros.name_guard import NAME_TAKEN

        simulator = self.simulator
        if simulator.poll() is None:
            if self.interrupted is not None:
                log.info("interrupted: stopping the fleet")
            simulator.signal(signal.SIGINT)
            try:
                simulator.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                simulator.signal(signal.SIGKILL)
        sim_rc = simulator.proc.wait()
        if sim_rc == NAME_TAKEN:
            self.failures.append(f"another fleet already runs on namespace {self.plan.namespace} "
                                 f"(domain {self.plan.env.get('ROS_DOMAIN_ID', '0')}): choose another --namespace")
        elif sim_rc != 0:
            self.failures.append(f"simulator exited with {sim_rc}")
        recorder = next((c for c in self.children if c.role == "recorder"), None)
        if recorder is not None:
            try:  # the recorder ends by itself once it has seen the final state
                rc = recorder.proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                recorder.signal(signal.SIGINT)
                try:
                    rc = recorder.proc.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    rc = "killed"
            if rc != 0 and not recorder.reported:
                self.failures.append(f"recorder exited with {rc}")
        stop_all(self.children)

    def _summarize(self) -> FleetResult:
        """The episode record with the fleet's part, written to --output; the FleetResult."""
        plan = self.plan
        wall = round(time.monotonic() - self._started, 3)
        if not plan.result_json.exists():
            self.failures.append("the simulator wrote no result")
            self._log_failures()
            raise FleetError(self.failures)
        record = json.loads(plan.result_json.read_text())
        step0 = record.get("step0_unix_time")
        startup = None if step0 is None else round(max(0.0, step0 - self.launched_unix), 3)
        record["startup_seconds"] = startup
        record["fleet"] = {
            "weights": plan.weights_text, "shards": plan.shards,
            "agents_per_process": plan.agents_per_process, "agent_topics": plan.agent_topics,
            "processes": len(self.children),
            "restarts": {c.name: c.restarts for c in self.children if c.restarts},
            "failures": self.failures, "wall_time_s": wall, "log_dir": str(plan.log_dir),
            "startup_seconds": startup,
        }
        try:
            atomic_write_json(self.options.output or plan.result_json, record, indent=None)
        except OutputError as exc:
            self.failures.append(f"{exc} (the simulator's result is kept in {plan.result_json})")
        self._log_failures()
        m = record["metrics"]
        return FleetResult(
            status=record["status"], metrics=m,
            # a lifelong fleet keeps no trajectory (its --stream file has the steps)
            trajectories=np.asarray(record.get("trajectory", np.zeros((0, plan.num_agents, 2))),
                                    dtype=np.int64),
            actions=np.asarray(record.get("actions", []), dtype=np.int64).reshape(-1, plan.num_agents),
            missed_actions=int(m["missed_actions"]), rejected_messages=int(m["rejected_messages"]),
            late_messages=int(m["late_messages"]), startup_seconds=startup, wall_seconds=wall,
            failures=list(self.failures), interrupted=self.interrupted is not None, record=record)

    def _log_failures(self) -> None:
        for c in self.children:
            rc = c.poll()
            if (c.role != "policy" and rc not in (0, None)) or any(c.name in f for f in self.failures):
                log.error(f"--- last lines of {c.log_path} ---\n{c.tail()}")

    # ------------------------------------------------------------------ lifecycle
    def transition(self, agents, transition: str, timeout: float = 60.0) -> dict:
        """With --lifecycle: `transition` (configure, activate, deactivate, cleanup) on the
        policy nodes of `agents` (ids) -> {agent id: (success, message)}."""
        from mapf_gpt_ros.graph_client import client_node
        from mapf_gpt_ros.lifecycle_driver import change_states
        from mapf_gpt_ros.naming import agent_name

        if not self.options.lifecycle:
            raise FleetError(["the policy nodes are not managed: start the fleet with lifecycle=True"])
        names = {agent_name(a): int(a) for a in agents}
        with client_node(self.plan.namespace, self.plan.env, "mapf_gpt_lifecycle") as (node, executor):
            answers = change_states(node, executor, list(names), transition, timeout)
        return {names[name]: answer for name, answer in answers.items()}

    def _bring_up(self) -> None:
        """configure, then activate, every managed policy node (failures go to the list)."""
        agents = range(self.plan.num_agents)
        for transition in ("configure", "activate"):
            answers = self.transition(agents, transition, timeout=max(60.0, self.config.startup_timeout))
            bad = {a: why for a, (ok, why) in answers.items() if not ok}
            if bad:
                first = min(bad)
                self.failures.append(f"{len(bad)} policy nodes did not {transition} "
                                     f"(agent_{first}: {bad[first]})")
                return
            log.info(f"{transition}d {len(answers)} managed policy nodes")

    # ------------------------------------------------------------------ reload
    def reload(self, path: str, from_step: int = 0, *, expect: int | None = None,
               broadcast: bool = False, discovery: float = 30.0, timeout: float = 30.0) -> list[dict]:
        """Hot-reload `path` into this fleet's policy nodes (all of them by default: `expect`
        is the number of policy nodes). -> one dict per node: node, success, checkpoint_id,
        effective_step, message. Only this fleet's namespace and domain are touched."""
        from mapf_gpt_ros.reload import reload_in_namespace

        if expect is None:
            expect = (self.plan.num_agents if self.plan.shards == 0 else self.plan.shards)
        return reload_in_namespace(path, self.plan.namespace, self.plan.env, from_step=from_step,
                                   expect=expect, broadcast=broadcast, discovery=discovery,
                                   timeout=timeout)

    # ------------------------------------------------------------------ stop
    def stop(self) -> None:
        """End every process (SIGINT, then SIGKILL after a grace period), restore the signal
        handlers, and remove the work folder (unless it holds the only copy of the result)."""
        if self._stopped:
            return
        self._stopped = True
        try:
            stop_all(self.children)
        finally:
            for s, h in self._old_handlers.items():
                signal.signal(s, h)
            self._old_handlers = {}
            # The work folder goes on every path (the failing nodes' last log lines were printed;
            # --log-dir keeps logs), unless it holds the only copy of the simulator's result.
            if not any("the simulator's result is kept in" in f for f in self.failures):
                self.plan.discard()
