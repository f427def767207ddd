"""Shared set-up of the ROS tests: loopback-only guard, distinct domain ids, tiny checkpoints,
and a runner for `mapf-gpt fleet`.

Every ROS process must run inside a network namespace that has only loopback (scripts/test.sh
runs pytest under scripts/netns.sh); the `ros` fixture fails loudly otherwise.
"""
from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import time
import zlib
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
_domains = itertools.count()


def only_loopback() -> bool:
    """/proc/net/dev lists this network namespace's interfaces (sysfs may show the host's)."""
    try:
        lines = Path("/proc/net/dev").read_text().splitlines()[2:]
    except OSError:
        return False
    return [line.split(":")[0].strip() for line in lines] == ["lo"]


@pytest.fixture
def ros(request, monkeypatch):
    """Environment for one test that starts ROS processes: its own ROS_DOMAIN_ID."""
    if not only_loopback():
        pytest.fail("ROS tests must run in a loopback-only network namespace: "
                    "bash scripts/netns.sh .venv/bin/python -m pytest test/ros")
    # Distinct per test and per pytest process (namespaces share /dev/shm).
    base = zlib.crc32(request.node.nodeid.encode()) % 40
    domain = 100 + (base * 3 + next(_domains) + os.getpid()) % 130
    from mapf_gpt_ros.environment import fleet_environment

    # The fleet's own loopback settings, for the children and for rclpy in this process.
    env = fleet_environment(domain, allow_network=False)
    env["ROS_PYTHON_CHECK_FIELDS"] = "1"
    for key in ("ROS_DOMAIN_ID", "ROS_PYTHON_CHECK_FIELDS", "ROS_AUTOMATIC_DISCOVERY_RANGE",
                "FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE", "RMW_IMPLEMENTATION"):
        monkeypatch.setenv(key, env[key])
    return {"domain": domain, "env": env}


def biased_checkpoint(path: Path, action: int, seed: int = 0) -> Path:
    """A tiny model that picks `action` whatever it sees: a large constant in the last
    position's embedding dominates the residual stream, and the output row of `action` is
    the only one aligned with it."""
    import torch

    from mapf_gpt_core.checkpoint import save_checkpoint
    from mapf_gpt_core.model import random_model

    model = random_model("tiny", seed=seed)
    with torch.no_grad():
        model.transformer.wpe.weight[-1, 0] = 100.0
        model.lm_head.weight[:5, 0] = -1.0  # tied with wte
        model.lm_head.weight[action, 0] = 1.0
    return save_checkpoint(path, model, note=f"test model biased to action {action}")


def random_checkpoint(path: Path, seed: int = 1) -> Path:
    from mapf_gpt_core.checkpoint import save_checkpoint
    from mapf_gpt_core.model import random_model

    return save_checkpoint(path, random_model("tiny", seed=seed), note="test random init")


class Fleet:
    """`mapf-gpt fleet ...` started in the background (own process group)."""

    def __init__(self, args: list[str], env: dict, output: Path):
        self.output = output
        self.proc = subprocess.Popen([sys.executable, "-m", "mapf_gpt_core.cli", "fleet", *args,
                                      "--output", str(output)], env=env, cwd=REPO,
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                     start_new_session=True)

    def wait(self, timeout: float = 150.0) -> tuple[int, str]:
        try:
            out, _ = self.proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGINT)
            out, _ = self.proc.communicate(timeout=30)
            pytest.fail(f"fleet did not finish in {timeout} s:\n{out[-4000:]}")
        return self.proc.returncode, out

    def result(self) -> dict:
        return json.loads(self.output.read_text())


def run_fleet(args: list[str], env: dict, output: Path, timeout: float = 150.0):
    fleet = Fleet(args, env, output)
    rc, out = fleet.wait(timeout)
    return rc, out, (fleet.result() if output.exists() else None)


def children_of(pid: int) -> list[tuple[int, str]]:
    """(pid, command line) of every descendant of `pid` (from /proc)."""
    parents: dict[int, list[int]] = {}
    cmds = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
            ppid = int(stat.rsplit(")", 1)[1].split()[1])
            cmds[int(entry)] = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        except (OSError, IndexError, ValueError):
            continue
        parents.setdefault(ppid, []).append(int(entry))
    out, stack = [], [pid]
    while stack:
        for child in parents.get(stack.pop(), []):
            out.append((child, cmds.get(child, "")))
            stack.append(child)
    return out


def wait_for(predicate, timeout: float, what: str, interval: float = 0.1):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    pytest.fail(f"timed out after {timeout} s waiting for {what}")


@pytest.fixture
def helpers():
    return {"biased_checkpoint": biased_checkpoint, "random_checkpoint": random_checkpoint,
            "run_fleet": run_fleet, "Fleet": Fleet, "children_of": children_of, "wait_for": wait_for,
            "np": np}


class StateWatcher:
    """An rclpy node inside the test process that follows /fleet/state."""

    def __init__(self):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        from mapf_gpt_msgs.msg import FleetState
        from mapf_gpt_ros import qos

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("test_state_watcher", context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.step, self.status = -1, None
        self.node.create_subscription(FleetState, qos.FLEET_STATE_TOPIC, self._on_state, qos.STATE_QOS)

    def _on_state(self, msg):
        self.step, self.status = max(self.step, msg.step), msg.status

    def wait_step(self, step: int, timeout: float) -> int:
        deadline = time.monotonic() + timeout
        while self.step < step and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.05)
        if self.step < step:
            pytest.fail(f"the fleet did not reach step {step} in {timeout} s (at {self.step})")
        return self.step

    def close(self):
        import rclpy

        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


@pytest.fixture
def watcher(ros):
    w = StateWatcher()
    yield w
    w.close()


_WATCH_SCRIPT = """
import rclpy
from mapf_gpt_msgs.msg import FleetState
from mapf_gpt_ros import qos
rclpy.init()
node = rclpy.create_node("test_state_watcher_proc")
node.create_subscription(FleetState, qos.FLEET_STATE_TOPIC,
                         lambda m: print(m.step, m.status, flush=True), qos.STATE_QOS)
print("ready", flush=True)
rclpy.spin(node)
"""


class ProcessStateWatcher:
    """Follows /fleet/state from a child process, for tests that kill fleet processes.

    Fast DDS 2.14 can deadlock while destroying a participant whose discovery database still
    holds a participant that was SIGKILLed (seen once: the test process hung in
    destroy_publisher, event thread in PDP). A child watcher is killed, never destroyed, so
    the test process itself holds no DDS participant there."""

    def __init__(self, env: dict):
        import threading

        self.step, self.status = -1, None
        self.proc = subprocess.Popen([sys.executable, "-c", _WATCH_SCRIPT], env=env, text=True,
                                     stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
        self._ready = threading.Event()
        threading.Thread(target=self._read, daemon=True).start()
        if not self._ready.wait(60):
            self.close()
            pytest.fail("the state watcher process did not start in 60 s")

    def _read(self):
        for line in self.proc.stdout:
            if line.strip() == "ready":
                self._ready.set()
                continue
            step, status = line.split(maxsplit=1)
            self.step, self.status = max(self.step, int(step)), status.strip()

    def wait_step(self, step: int, timeout: float) -> int:
        deadline = time.monotonic() + timeout
        while self.step < step and time.monotonic() < deadline:
            time.sleep(0.05)
        if self.step < step:
            pytest.fail(f"the fleet did not reach step {step} in {timeout} s (at {self.step})")
        return self.step

    def close(self):
        self.proc.kill()
        self.proc.wait()


@pytest.fixture
def process_watcher(ros):
    w = ProcessStateWatcher(ros["env"])
    yield w
    w.close()
