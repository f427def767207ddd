"""The fleet's child processes: one process group each, killed with the launcher.

Child starts one node process with its log file; stop_all stops a list of them (SIGINT to each
process group, SIGKILL after a grace period); node_exit_failure says what an exit status
means. Children also die with the launcher (PR_SET_PDEATHSIG), so nothing is left running.
No ROS imports.
"""
from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import time
from pathlib import Path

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


def die_with_parent() -> None:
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
        self.reported = False  # its failure is already in the fleet's list
        self.proc: subprocess.Popen | None = None
        self.start()

    def start(self) -> None:
        log = open(self.log_path, "ab")
        self.proc = subprocess.Popen(self.argv, env=self.env, stdout=log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, start_new_session=True,
                                     preexec_fn=die_with_parent)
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


def stop_all(children: list[Child], grace: float = 5.0) -> None:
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
