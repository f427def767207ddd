"""Across machines: the simulator in one network namespace and the policy nodes in another,
joined only by a veth pair that this test creates inside its own loopback-only namespace
(so no packet can reach a real interface), addressed from the benchmarking range
198.18.0.0/15, each side's DDS limited to its veth address (environment.interface_profile)."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.ros
ADDRESSES = ("198.18.0.1", "198.18.0.2")


def sh(*argv):
    subprocess.run(argv, check=True, capture_output=True, text=True, timeout=30)


@pytest.fixture
def two_hosts(ros):
    """Two network namespaces ("hosts"), each with lo and one end of a veth pair."""
    if not (shutil.which("ip") and shutil.which("nsenter") and shutil.which("unshare")):
        pytest.fail("this test needs ip, nsenter and unshare (iproute2, util-linux)")
    hosts = [subprocess.Popen(["unshare", "--net", "sleep", "600"]) for _ in ADDRESSES]
    try:
        for h in hosts:  # wait until each sleeper is in its own namespace
            for _ in range(100):
                if Path(f"/proc/{h.pid}/ns/net").resolve() != Path("/proc/self/ns/net").resolve():
                    break
                subprocess.run(["sleep", "0.02"])
        sh("ip", "link", "add", "mgv0", "type", "veth", "peer", "name", "mgv1")
        for i, (h, address) in enumerate(zip(hosts, ADDRESSES)):
            sh("ip", "link", "set", f"mgv{i}", "netns", str(h.pid))
            enter = ["nsenter", f"--net=/proc/{h.pid}/ns/net"]
            sh(*enter, "ip", "link", "set", "lo", "up")
            sh(*enter, "ip", "addr", "add", f"{address}/30", "dev", f"mgv{i}")
            sh(*enter, "ip", "link", "set", f"mgv{i}", "up")
            sh(*enter, "ip", "route", "add", "224.0.0.0/4", "dev", f"mgv{i}")  # DDS multicast
            devices = subprocess.run([*enter, "cat", "/proc/net/dev"], capture_output=True,
                                     text=True, check=True).stdout.splitlines()[2:]
            assert sorted(d.split(":")[0].strip() for d in devices) == sorted(["lo", f"mgv{i}"])
        yield [["nsenter", f"--net=/proc/{h.pid}/ns/net"] for h in hosts]
    finally:
        for h in hosts:
            h.kill()
            h.wait()


def test_fleet_runs_across_two_hosts(ros, helpers, two_hosts, tmp_path):
    from mapf_gpt_ros.environment import fleet_environment, interface_profile

    right = helpers["biased_checkpoint"](tmp_path / "right.pt", action=4)
    envs = []
    for i, address in enumerate(ADDRESSES):
        profile = tmp_path / f"host{i}.xml"
        profile.write_text(interface_profile(address, [a for a in ADDRESSES if a != address]))
        env = fleet_environment(ros["domain"], interface_profile_file=str(profile), base=ros["env"])
        envs.append(env)
    out = tmp_path / "sim.json"
    simulator = subprocess.Popen(
        [*two_hosts[0], sys.executable, "-m", "mapf_gpt_ros.simulator_node", "--map", "empty:8x8",
         "--agents", "3", "--max-steps", "6", "--shards", "0", "--startup-timeout", "120",
         "--output", str(out)], env=envs[0], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    policy = subprocess.Popen(
        [*two_hosts[1], sys.executable, "-m", "mapf_gpt_ros.policy_node", "--agent-ids", "0", "1", "2",
         "--num-agents", "3", "--weights", str(right), "--greedy", "true"],
        env=envs[1], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        sim_out = simulator.communicate(timeout=240)[0]
    finally:
        policy.terminate()
        policy_out = policy.communicate(timeout=30)[0]
        if simulator.poll() is None:
            simulator.kill()
    assert simulator.returncode == 0, sim_out + policy_out
    assert "start-up timeout" not in sim_out, sim_out
    result = json.loads(out.read_text())
    assert result["metrics"]["missed_actions"] == 0 and result["metrics"]["rejected_messages"] == 0
    assert (np.asarray(result["actions"]) == 4).all()  # every decision came across the veth


def test_launcher_limits_dds_to_the_given_interface(ros, helpers, tmp_path):
    # On this namespace's only interface (lo): the profile path of `--interface` end to end.
    right = helpers["biased_checkpoint"](tmp_path / "right.pt", action=4)
    rc, out, result = helpers["run_fleet"](
        ["--map", "empty:6x6", "--agents", "2", "--max-steps", "4", "--weights", str(right), "--greedy",
         "--shards", "0", "--interface", "127.0.0.1", "--domain-id", str(ros["domain"]),
         "--log-dir", str(tmp_path / "logs")], ros["env"], tmp_path / "out.json")
    assert rc == 0, out
    assert "interface 127.0.0.1" in out and (tmp_path / "logs").is_dir()
    assert (np.asarray(result["actions"]) == 4).all()
    rc, out, _ = helpers["run_fleet"](["--interface", "eth0", "--domain-id", str(ros["domain"])],
                                      ros["env"], tmp_path / "bad.json")
    assert rc == 2 and "--interface/--peers" in out
