"""End-to-end fleets through `mapf-gpt fleet`: completion, parity with the in-process rollout
(per-agent and shard mode), hot reload mid-episode, a killed policy node, Ctrl-C.

Every test starts real ROS processes on its own ROS_DOMAIN_ID inside the loopback-only
namespace (see conftest.py), with tiny models so that the processes start fast.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from mapf_gpt_core.instances import Instance, make_instance, write_scen
from mapf_gpt_core.maps import empty_grid, write_movingai_map
from mapf_gpt_core.policy import Policy
from mapf_gpt_core.rollout import rollout

pytestmark = pytest.mark.ros


def checkpoint_per_step(result: dict) -> np.ndarray:
    """(T, N) array of checkpoint ids (None where the action was missing)."""
    ids = result["checkpoint_ids"]
    index = np.asarray(result["action_checkpoints"])
    return np.vectorize(lambda i: ids[i] if i >= 0 else None, otypes=[object])(index)


def test_fleet_of_8_agents_reaches_its_goals(ros, helpers, tmp_path):
    # An easy instance: 8 agents in separate rows of an empty map, goals 3 cells to the right,
    # and weights that always say "right": every agent must be on its goal after 3 steps.
    grid = empty_grid(8, 8)
    starts = np.array([[r, 0] for r in range(8)])
    instance = Instance(grid, starts, starts + [0, 3])
    write_movingai_map(tmp_path / "easy.map", grid)
    write_scen(tmp_path / "easy.scen", instance, "easy.map")
    weights = helpers["biased_checkpoint"](tmp_path / "right.pt", action=4)
    rc, out, result = helpers["run_fleet"](
        ["--map", str(tmp_path / "easy.map"), "--scen", str(tmp_path / "easy.scen"), "--agents", "8",
         "--weights", str(weights), "--greedy", "--shards", "0", "--domain-id", str(ros["domain"])],
        ros["env"], tmp_path / "out.json")
    assert rc == 0, out
    assert "| CSR" in out and "| status                  | success |" in out
    assert result["status"] == "success"
    m = result["metrics"]
    assert (m["ISR"], m["CSR"], m["makespan"], m["SoC"], m["missed_actions"]) == (1.0, 1.0, 3, 24, 0)
    trajectory = np.asarray(result["trajectory"])
    assert trajectory.shape == (4, 8, 2)
    np.testing.assert_array_equal(trajectory[-1], instance.goals)
    assert result["fleet"]["processes"] == 9  # simulator + one policy process per agent
    assert set(checkpoint_per_step(result).ravel()) == {Policy(str(weights)).checkpoint_id}


def read_recording(path) -> dict:
    """(entity, component) -> values in step order, read with Rerun's own reader."""
    from rerun.chunk import RrdReader

    reader = RrdReader(str(path))
    rows: dict = {}
    for chunk in reader.store().stream().to_chunks():
        batch = chunk.to_record_batch()
        steps = batch.column("step").to_pylist() if "step" in batch.schema.names else None
        for name in batch.schema.names:
            if ":" in name:
                values = batch.column(name).to_pylist()
                keyed = zip(steps, values) if steps else ((None, v) for v in values)
                rows.setdefault((chunk.entity_path, name), []).extend(keyed)
    return {k: [v for _, v in sorted(pairs, key=lambda sv: (sv[0] is not None, sv[0] or 0))]
            for k, pairs in rows.items()}


def centres(cells) -> list:
    return [[c + 0.5, r + 0.5] for r, c in np.asarray(cells).tolist()]


@pytest.mark.parametrize("mode", ["per-agent", "shards"])
def test_ros_fleet_matches_in_process_rollout(ros, helpers, tmp_path, mode):
    weights = helpers["random_checkpoint"](tmp_path / "random.pt", seed=1)
    n, steps, spec, seed = 12, 40, "random:14x14:0.15", 3
    extra = (["--shards", "0", "--agents-per-process", "4", "--record", str(tmp_path / "fleet.rrd")]
             if mode == "per-agent" else ["--shards", "3"])
    rc, out, result = helpers["run_fleet"](
        ["--map", spec, "--agents", str(n), "--seed", str(seed), "--max-steps", str(steps),
         "--weights", str(weights), "--greedy", "--domain-id", str(ros["domain"]), *extra],
        ros["env"], tmp_path / "out.json")
    assert rc == 0, out
    reference = rollout(make_instance(spec, n, seed=seed), Policy(str(weights), greedy=True),
                        max_steps=steps)
    assert result["metrics"]["missed_actions"] == 0
    np.testing.assert_array_equal(np.asarray(result["actions"]), reference.actions)
    np.testing.assert_array_equal(np.asarray(result["trajectory"]), reference.trajectory)
    for key in ("ISR", "CSR", "SoC", "makespan", "ep_length"):
        assert result["metrics"][key] == reference.metrics[key], key
    # The random model must actually move agents, or equal trajectories would prove little.
    assert np.any(reference.actions != 0) and np.any(reference.trajectory[-1] != reference.trajectory[0])
    if mode == "per-agent":  # the recorder node's .rrd holds the same episode
        rec = read_recording(tmp_path / "fleet.rrd")
        assert {"/world/map", "/world/goals", "/world/agents", "/world/trajectories"} <= {e for e, _ in rec}
        agents = rec[("/world/agents", "Points2D:positions")]
        assert agents == [centres(p) for p in reference.trajectory]
        assert rec[("/world/goals", "Points2D:positions")][0] == centres(make_instance(spec, n, seed=seed).goals)
        (strips,) = rec[("/world/trajectories", "LineStrips2D:strips")]
        assert strips == [centres(reference.trajectory[:, i]) for i in range(n)]
        (image,) = rec[("/world/map", "Image:buffer")]
        grid = np.array(image, dtype=np.uint8).reshape(make_instance(spec, n, seed=seed).grid.shape) < 128
        np.testing.assert_array_equal(grid, make_instance(spec, n, seed=seed).grid)
        # the simulator's ROS counters arrive as per-step series, one value per recorded step
        assert len(rec[("/stats/missed_actions", "Scalars:scalars")]) == len(reference.trajectory)


@pytest.mark.parametrize("mode", ["per-agent", "shards"])
def test_ros_fleet_matches_in_process_rollout_with_the_shield(ros, helpers, tmp_path, mode):
    # The policy nodes send their probabilities, the simulator's episode shields with them:
    # the same executed moves, policy choices and trajectory as the in-process rollout.
    weights = helpers["random_checkpoint"](tmp_path / "random.pt", seed=1)
    n, steps, spec, seed = 12, 30, "random:10x10:0.1", 4
    extra = ["--shards", "0", "--agents-per-process", "6"] if mode == "per-agent" else ["--shards", "2"]
    rc, out, result = helpers["run_fleet"](
        ["--map", spec, "--agents", str(n), "--seed", str(seed), "--max-steps", str(steps),
         "--weights", str(weights), "--greedy", "--shield", "cs-pibt", "--domain-id", str(ros["domain"]),
         *extra], ros["env"], tmp_path / "out.json")
    assert rc == 0, out
    reference = rollout(make_instance(spec, n, seed=seed), Policy(str(weights), greedy=True),
                        max_steps=steps, shield="cs-pibt")
    m = result["metrics"]
    assert (m["missed_actions"], m["rejected_messages"]) == (0, 0), m
    np.testing.assert_array_equal(np.asarray(result["policy_actions"]), reference.policy_actions)
    np.testing.assert_array_equal(np.asarray(result["actions"]), reference.actions)
    np.testing.assert_array_equal(np.asarray(result["trajectory"]), reference.trajectory)
    assert result["shield"].startswith("cs-pibt")
    # The shield must actually have overruled the policy, or equality would prove little.
    assert np.any(reference.actions != reference.policy_actions)


def test_sampled_decisions_match_with_one_shard(ros, helpers, tmp_path):
    # One shard sees all agents in the rollout's order, so the seeded sampler draws the same
    # stream as the in-process policy.
    weights = helpers["random_checkpoint"](tmp_path / "random.pt", seed=2)
    n, steps, spec, seed = 6, 30, "random:10x10:0.1", 5
    rc, out, result = helpers["run_fleet"](
        ["--map", spec, "--agents", str(n), "--seed", str(seed), "--max-steps", str(steps),
         "--weights", str(weights), "--shards", "1", "--domain-id", str(ros["domain"])],
        ros["env"], tmp_path / "out.json")
    assert rc == 0, out
    reference = rollout(make_instance(spec, n, seed=seed), Policy(str(weights), greedy=False, seed=seed),
                        max_steps=steps)
    np.testing.assert_array_equal(np.asarray(result["actions"]), reference.actions)
    np.testing.assert_array_equal(np.asarray(result["trajectory"]), reference.trajectory)


def test_hot_reload_mid_episode(ros, helpers, watcher, tmp_path):
    from mapf_gpt_ros.reload import reload_fleet

    wait = helpers["biased_checkpoint"](tmp_path / "wait.pt", action=0)
    down = helpers["biased_checkpoint"](tmp_path / "down.pt", action=2)
    broken = tmp_path / "broken.pt"
    broken.write_bytes(down.read_bytes()[:1000])  # a truncated file
    wait_id, down_id = Policy(str(wait)).checkpoint_id, Policy(str(down)).checkpoint_id
    n = 4
    fleet = helpers["Fleet"](
        ["--map", "empty:16x16", "--agents", str(n), "--max-steps", "100", "--step-period", "0.12",
         "--weights", str(wait), "--greedy", "--shards", "0", "--agents-per-process", "2",
         "--domain-id", str(ros["domain"])], ros["env"], tmp_path / "out.json")
    watcher.wait_step(5, timeout=120)
    results = reload_fleet(watcher.node, watcher.executor, str(down), expect=n, discovery=20, timeout=20)
    assert len(results) == n and all(r["success"] for r in results), results
    assert {r["checkpoint_id"] for r in results} == {down_id}
    effective = {int(r["node"].rsplit("_", 1)[1]): r["effective_step"] for r in results}
    # A bad file, through the command and the broadcast topic: every node says why and
    # keeps the weights it has; the command reports it and fails.
    cli = subprocess.run([sys.executable, "-m", "mapf_gpt_core.cli", "reload", "--weights", str(broken),
                          "--broadcast", "--expect", str(n), "--discovery", "20", "--timeout", "20"],
                         env=ros["env"], capture_output=True, text=True, timeout=90)
    assert cli.returncode == 1, cli.stdout + cli.stderr
    assert f"0/{n} policy nodes took" in cli.stdout
    assert cli.stdout.count("truncated or corrupt") == n
    rc, out = fleet.wait()
    assert rc == 0, out
    result = fleet.result()
    used = checkpoint_per_step(result)
    actions = np.asarray(result["actions"])
    for agent in range(n):
        switch = effective[agent]
        # Mid-episode, from the node's next step: the request came once state 5 was out.
        assert 5 <= switch < 100, effective
        assert set(used[:switch, agent]) == {wait_id}
        assert set(used[switch:, agent]) == {down_id}  # and the broken file changed nothing
        assert set(actions[:switch, agent]) == {0} and set(actions[switch:, agent]) == {2}
    assert result["metrics"]["missed_actions"] == 0


@pytest.mark.parametrize("restart", [False, True], ids=["no-restart", "restart"])
def test_killed_policy_node_is_survived(ros, helpers, process_watcher, tmp_path, restart):
    watcher = process_watcher
    weights = helpers["random_checkpoint"](tmp_path / "random.pt", seed=1)
    # With restarts the episode must outlast the new process's start-up (torch + rclpy
    # imports, several seconds on a loaded 2-core machine; 13 s at load 11) plus the 3 s DDS
    # lease during which the dead node still counts as connected, plus its 2 s look for a
    # taken name (name_guard.py): 45, then 70 steps of 0.1 s left too little margin once.
    n, steps = 4, (120 if restart else 45)
    fleet = helpers["Fleet"](
        ["--map", "empty:10x10", "--agents", str(n), "--max-steps", str(steps), "--step-period", "0.1",
         "--action-timeout", "1.0", "--weights", str(weights), "--greedy", "--shards", "0",
         "--domain-id", str(ros["domain"])] + (["--restart-policy-nodes"] if restart else []),
        ros["env"], tmp_path / "out.json")
    watcher.wait_step(5, timeout=120)
    victims = [pid for pid, cmd in helpers["children_of"](fleet.proc.pid)
               if "mapf_gpt_ros.policy_node" in cmd and "--agent-id 1 " in cmd]
    assert len(victims) == 1
    os.kill(victims[0], signal.SIGKILL)
    rc, out = fleet.wait()
    result = fleet.result()
    assert result["metrics"]["ep_length"] == steps  # the episode ran to its end
    missed = np.asarray(result["action_checkpoints"]) < 0
    assert missed[:, [0, 2, 3]].sum() == 0 and missed[:, 1].sum() > 0, np.argwhere(missed).tolist()
    assert result["metrics"]["missed_actions"] == missed.sum()
    if restart:
        assert rc == 0, out
        assert result["fleet"]["restarts"] == {"policy_agent_1": 1}
        assert not missed[-5:, 1].any()  # the restarted node answers again
    else:
        assert rc == 1 and "policy_agent_1 exited" in out
        first = int(np.argmax(missed[:, 1]))
        assert missed[first:, 1].all()
    assert not helpers["children_of"](fleet.proc.pid)


def test_ctrl_c_stops_everything(ros, helpers, process_watcher, tmp_path):
    watcher = process_watcher
    weights = helpers["random_checkpoint"](tmp_path / "random.pt", seed=1)
    fleet = helpers["Fleet"](
        ["--map", "empty:10x10", "--agents", "3", "--max-steps", "200", "--step-period", "0.1",
         "--weights", str(weights), "--greedy", "--shards", "0", "--domain-id", str(ros["domain"])],
        ros["env"], tmp_path / "out.json")
    watcher.wait_step(3, timeout=120)
    pids = [pid for pid, _ in helpers["children_of"](fleet.proc.pid)]
    assert len(pids) >= 4
    os.kill(fleet.proc.pid, signal.SIGINT)
    rc, out = fleet.wait(timeout=60)
    assert rc == 130, out
    assert fleet.result()["status"] == "aborted"

    def running():
        return [p for p in pids if os.path.exists(f"/proc/{p}") and
                "Z" not in open(f"/proc/{p}/stat").read().rsplit(")", 1)[1].split()[0]]
    gone_by = time.monotonic() + 10.0  # the launcher has exited; its children go with it
    while running() and time.monotonic() < gone_by:
        time.sleep(0.05)
    alive = running()
    assert not alive, f"orphans left running: {alive}"
