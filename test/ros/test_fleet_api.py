"""The Python API: `from mapf_gpt_ros import Fleet, FleetConfig`.

FleetConfig's fields are `mapf-gpt fleet`'s options; a Fleet prints nothing, installs no signal
handler, returns the episode as an object, hot-reloads, and leaves no process behind when its
block ends, also on an exception; the docs/ROS.md example is a file that runs.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mapf_gpt_core.errors import OptionError
from mapf_gpt_ros import Fleet, FleetConfig, FleetError, FleetResult

REPO = Path(__file__).resolve().parents[2]
EXAMPLE = REPO / "docs" / "examples" / "fleet_api.py"
METRIC_KEYS = {"ISR", "CSR", "SoC", "makespan", "ep_length", "missed_actions", "rejected_messages",
               "late_messages", "mean_step_latency_ms", "max_step_latency_ms"}


def alive(pids) -> list[int]:
    out = []
    for pid in pids:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if state != "Z":
            out.append(pid)
    return out


def test_fleet_config_fields_are_the_fleet_commands_options():
    from mapf_gpt_ros import launcher

    parser = argparse.ArgumentParser()
    launcher.add_arguments(parser)
    dests = {a.dest for a in parser._actions if a.dest != "help"}
    assert dests == {f.name for f in dataclasses.fields(FleetConfig)}
    args = parser.parse_args(["--agents", "5", "--max-steps", "7", "--shards", "1", "--greedy"])
    config = FleetConfig.from_args(args)
    assert (config.agents, config.max_steps, config.shards, config.greedy) == (5, 7, 1, True)
    # the defaults are the parts' defaults: declared once
    from mapf_gpt_ros.fleet_options import SimulatorOptions
    assert FleetConfig().action_timeout == SimulatorOptions().action_timeout
    with pytest.raises(OptionError, match="action_timeout"):
        FleetConfig(action_timeout=0)


def test_bad_config_raises_before_any_process(tmp_path):
    with pytest.raises(OptionError, match="agents"):
        Fleet(FleetConfig(agents=0))
    with pytest.raises(OptionError, match="namespace"):
        Fleet(FleetConfig(map="empty:6x6", agents=2, namespace="two words"))


def test_run_returns_the_episode_silently(ros, helpers, tmp_path, capfd):
    weights = helpers["biased_checkpoint"](tmp_path / "right.pt", action=4)
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    config = FleetConfig(map="empty:6x6", agents=3, seed=2, max_steps=5, weights=str(weights),
                         greedy=True, domain_id=ros["domain"], output=str(tmp_path / "out.json"))
    with Fleet(config) as fleet:
        assert {s: signal.getsignal(s) for s in before} == before  # no handler of its own
        pids = [c.pid for c in fleet.children]
        result = fleet.run()
    assert alive(pids) == []
    assert capfd.readouterr() == ("", "")  # printed nothing
    assert isinstance(result, FleetResult) and result.ok and result.exit_code == 0
    assert METRIC_KEYS <= set(result.metrics)
    steps = result.metrics["ep_length"]
    assert result.trajectories.shape == (steps + 1, 3, 2) and result.actions.shape == (steps, 3)
    assert (result.missed_actions, result.rejected_messages) == (0, 0)
    assert result.startup_seconds is not None and 0 < result.startup_seconds < result.wall_seconds
    written = json.loads((tmp_path / "out.json").read_text())
    assert written["startup_seconds"] == result.startup_seconds
    assert written["schema"] == "mapf_gpt.episode" and written["schema_version"] >= 1
    from mapf_gpt_core.episode_record import COMMON_KEYS
    assert set(COMMON_KEYS) <= set(written)  # the record `mapf-gpt run` writes, plus the fleet's
    assert written["status"] == result.status and written["map"] == "empty:6x6"
    np.testing.assert_array_equal(np.asarray(written["trajectory"]), result.trajectories)


def test_an_exception_in_the_block_leaves_no_process(ros, helpers, tmp_path):
    weights = helpers["random_checkpoint"](tmp_path / "w.pt")
    config = FleetConfig(map="empty:8x8", agents=2, max_steps=500, weights=str(weights),
                         step_period=0.2, domain_id=ros["domain"])
    with pytest.raises(ZeroDivisionError):
        with Fleet(config) as fleet:
            pids = [c.pid for c in fleet.children]
            assert len(pids) == 3
            1 / 0
    assert alive(pids) == []


def test_reload_and_stop_mid_episode(ros, helpers, tmp_path):
    from mapf_gpt_core.policy import Policy

    weights = helpers["biased_checkpoint"](tmp_path / "right.pt", action=4)
    other = helpers["biased_checkpoint"](tmp_path / "left.pt", action=3)
    config = FleetConfig(map="empty:8x8", agents=4, max_steps=2000, weights=str(weights),
                         greedy=True, step_period=0.1, domain_id=ros["domain"])
    fleet = Fleet(config)
    try:
        fleet.start()
        rows = fleet.reload(str(other))  # waits for all 4 policy nodes, started or not
        assert len(rows) == 4 and all(r["success"] for r in rows), rows
        assert {r["checkpoint_id"] for r in rows} == {Policy(str(other)).checkpoint_id}
        assert sorted(r["node"].rsplit("/", 1)[1] for r in rows) == [f"agent_{k}" for k in range(4)]
        pids = [c.pid for c in fleet.children]
    finally:
        fleet.stop()
    assert alive(pids) == []
    with pytest.raises(FleetError, match="stopped"):
        fleet.run()


def test_the_docs_show_and_run_the_api_example(ros, helpers, tmp_path):
    doc = (REPO / "docs" / "ROS.md").read_text()
    block = doc.split("```python\n# docs/examples/fleet_api.py\n", 1)[1].split("```", 1)[0]
    assert block == EXAMPLE.read_text()
    weights = helpers["random_checkpoint"](tmp_path / "w.pt")
    out = subprocess.run([sys.executable, str(EXAMPLE), "--weights", str(weights), "--domain-id",
                          str(ros["domain"]), "--output", str(tmp_path / "out.json")],
                         env=ros["env"], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert out.returncode == 0, out.stdout + out.stderr
    assert out.stdout.startswith("status ") and "start-up" in out.stdout and out.stderr == ""
    record = json.loads((tmp_path / "out.json").read_text())
    assert record["num_agents"] == 16 and record["fleet"]["failures"] == []
    assert not any(os.path.basename(p).startswith("mapf_gpt_fleet_") for p in os.listdir(tmp_path))
