"""SIGTERM and Ctrl-C end a process that spins rclpy with exit 0, however busy its spin loop
is (mapf_gpt_ros.signals). rclpy's default handlers shut the context down inside the signal,
and a spin_once building its wait set then raised RCLError: a spin loop with no wait at all
met that in most runs."""
from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.ros

# As busy as a spin loop gets: no wait, a timer due every millisecond.
BUSY_NODE = """
import rclpy
from mapf_gpt_ros.signals import init_ros, shutdown_ros
stop = init_ros("busy", [])
node = rclpy.create_node("busy")
node.create_timer(0.001, lambda: None)
for _ in range(200):                      # spinning for a while before it says so
    rclpy.spin_once(node, timeout_sec=0)
print("ready", flush=True)
try:
    while not stop.requested:
        rclpy.spin_once(node, timeout_sec=0)
finally:
    node.destroy_node()
    shutdown_ros()
"""


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_busy_spin_loop_ends_cleanly_on_a_signal(ros, sig):
    for _ in range(4):
        proc = subprocess.Popen([sys.executable, "-c", BUSY_NODE], env=ros["env"], cwd=REPO,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            assert proc.stdout.readline().strip() == "ready", proc.stderr.read()
            proc.send_signal(sig)
            _, err = proc.communicate(timeout=30)
        finally:
            proc.kill()
        assert proc.returncode == 0, err[-2000:]
        assert "Traceback" not in err, err[-2000:]


def test_on_stop_runs_now_when_the_signal_came_first():
    from mapf_gpt_ros.signals import StopSignals

    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        stop = StopSignals()
        seen = []
        stop.on_stop(lambda: seen.append("before"))
        assert not stop.requested and seen == []
        signal.raise_signal(signal.SIGTERM)
        assert stop.requested and seen == ["before"]
        stop.on_stop(lambda: seen.append("after"))
        assert seen == ["before", "after"]
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)
