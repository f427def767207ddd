"""While a fleet starts, every policy node answers: parameter requests are served as soon as a
node's services exist, and `mapf-gpt reload --expect N` started with the fleet waits (up to
--discovery s) for all N nodes and reloads them all. (Start-up times: benchmarks/bench_startup.py.)"""
from __future__ import annotations

import subprocess
import sys
import time

import pytest

pytestmark = pytest.mark.ros

ANSWER_S = 10.0  # what a parameter client waits by default (ros2 param get's timeout)


def test_nodes_answer_while_the_fleet_starts(ros, helpers, tmp_path):
    import rclpy
    from rcl_interfaces.srv import GetParameters
    from rclpy.executors import SingleThreadedExecutor

    from mapf_gpt_core.policy import Policy

    n = 16  # two policy processes of 8 nodes each
    weights = helpers["biased_checkpoint"](tmp_path / "right.pt", action=4)
    other = helpers["biased_checkpoint"](tmp_path / "left.pt", action=3)
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("startup_prober", context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    clients = {k: node.create_client(GetParameters, f"/agent_{k}/get_parameters") for k in range(n)}
    fleet = helpers["Fleet"](["--map", "random:12x12:0.1", "--agents", str(n), "--max-steps", "400",
                              "--step-period", "0.1", "--weights", str(weights), "--greedy",
                              "--domain-id", str(ros["domain"])], ros["env"], tmp_path / "out.json")
    reload = subprocess.Popen([sys.executable, "-m", "mapf_gpt_core.cli", "reload", "--weights", str(other),
                               "--expect", str(n), "--domain-id", str(ros["domain"])],
                              env=ros["env"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    answered, pending = {}, {}
    try:
        deadline = time.monotonic() + 240
        while len(answered) < n and time.monotonic() < deadline and fleet.proc.poll() is None:
            executor.spin_once(timeout_sec=0.05)
            now = time.monotonic()
            for k, client in clients.items():
                if k in answered:
                    continue
                if k not in pending and client.service_is_ready():
                    pending[k] = (client.call_async(GetParameters.Request(names=["greedy"])), now)
                elif k in pending:
                    future, asked = pending[k]
                    if future.done():
                        answered[k] = (future.result().values[0].bool_value, now - asked)
                    elif now - asked > ANSWER_S:
                        pytest.fail(f"agent_{k} did not answer a parameter request in {ANSWER_S} s "
                                    f"while the fleet started")
        assert len(answered) == n, f"only {sorted(answered)} answered"
        assert all(value is True for value, _ in answered.values())
        out, _ = reload.communicate(timeout=120)
        assert reload.returncode == 0, out
        assert f"{n}/{n} policy nodes took" in out and Policy(str(other)).checkpoint_id in out
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)
        if reload.poll() is None:
            reload.kill()
        fleet.proc.send_signal(2)
        fleet.wait(120)
