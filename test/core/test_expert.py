"""Expert solvers: every returned plan is checked by validate_plan and, where it matters, by
executing it in the Simulator (POGEMA soft rules), whose metrics must match pogema_soc."""
from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mapf_gpt_core import cli
from mapf_gpt_core.baseline import ShortestPathPolicy
from mapf_gpt_core.expert import PlanError, paths_to_actions, solve, validate_plan
from mapf_gpt_core.instances import generate_instance, make_instance
from mapf_gpt_core.maps import connected_components
from mapf_gpt_core.simulator import Simulator


def grid_from(rows):
    return np.array([[c == "#" for c in r] for r in rows], dtype=bool)


def execute(grid, starts, goals, paths, max_steps=10_000, sim=None):
    """Run a plan through the simulator; returns the simulator after the last step."""
    if sim is None:
        sim = Simulator(grid, starts, goals, max_episode_steps=max_steps)
    for actions in paths_to_actions(paths):
        sim.step(actions)
    return sim


@st.composite
def small_instances(draw):
    h = draw(st.integers(3, 8))
    w = draw(st.integers(3, 8))
    seed = draw(st.integers(0, 10_000))
    rng = np.random.default_rng(seed)
    grid = rng.random((h, w)) < draw(st.sampled_from([0.0, 0.1, 0.2, 0.3]))
    free = np.argwhere(~grid)
    if len(free) < 2:
        grid[:] = False
        free = np.argwhere(~grid)
    n = draw(st.integers(1, min(8, len(free) // 2)))
    pick = rng.permutation(len(free))
    starts = free[pick[:n]]
    goals = free[rng.permutation(len(free))[:n]]  # may hit other starts, other components
    return grid, starts, goals, seed


@settings(max_examples=60, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(small_instances(), st.sampled_from(["lacam", "lacam*", "pibt"]))
def test_random_small_instances_give_valid_plans(inst, algorithm):
    grid, starts, goals, seed = inst
    sol = solve(grid, starts, goals, time_limit=0.3, seed=seed, algorithm=algorithm, max_steps=200)
    labels, _ = connected_components(grid)
    shared_goal = len({tuple(g) for g in goals.tolist()}) < len(goals)
    cut_off = any(labels[tuple(s)] != labels[tuple(g)] for s, g in zip(starts, goals))
    if shared_goal or cut_off:  # no plan can exist, whatever the solver
        assert sol.status == "infeasible"
    if sol.status == "solved":
        validate_plan(grid, starts, goals, sol.paths)
        assert sol.soc >= sol.lower_bound
        assert sol.makespan == len(sol.paths) - 1
        sim = execute(grid, starts, goals, sol.paths)
        assert np.array_equal(sim.history, sol.paths)  # the simulator lets every move through
        if sol.makespan > 0:
            assert sim.terminated and sim.metrics()["SoC"] == sol.pogema_soc
            assert sim.metrics()["makespan"] == sol.stats["pogema_makespan"]
    elif sol.status == "timeout":
        # LaCAM is complete, so it only times out while proving a big instance unsolvable
        assert algorithm == "pibt" or "time limit" in sol.stats["reason"]
        validate_plan(grid, starts, goals, sol.paths, require_goals=False)
    else:
        assert algorithm != "pibt" or "reason" in sol.stats
        assert sol.stats["reason"]


def test_corridor_swap_is_infeasible():
    # two agents must pass each other in a corridor without a siding: LaCAM exhausts the search
    grid = grid_from(["....."])
    sol = solve(grid, [[0, 0], [0, 4]], [[0, 4], [0, 0]], time_limit=5.0, algorithm="lacam")
    assert sol.status == "infeasible"
    assert "no plan exists" in sol.stats["reason"]
    assert sol.runtime < 1.0


def test_different_components_and_shared_goals_are_infeasible_quickly():
    grid = grid_from(["..#..", "..#.."])
    sol = solve(grid, [[0, 0], [1, 4]], [[0, 1], [0, 0]], time_limit=5.0)
    assert sol.status == "infeasible"
    assert "agent 0" in sol.stats["reason"] or "agent 1" in sol.stats["reason"]
    assert "reachable" in sol.stats["reason"]
    sol = solve(grid, [[0, 0], [1, 0]], [[0, 1], [0, 1]], time_limit=5.0)
    assert sol.status == "infeasible" and "share the goal" in sol.stats["reason"]


def test_siding_makes_the_swap_solvable():
    grid = grid_from([".....", "##.##"])
    for algorithm in ("pibt", "lacam", "lacam*"):
        sol = solve(grid, [[0, 0], [0, 4]], [[0, 4], [0, 0]], time_limit=0.5, algorithm=algorithm)
        assert sol.status == "solved", algorithm
        validate_plan(grid, [[0, 0], [0, 4]], [[0, 4], [0, 0]], sol.paths)


@pytest.mark.parametrize("spec,n", [("random:20x20:0.2", 32), ("warehouse", 64), ("maze:21x21", 16)])
def test_lacam_star_never_worse_than_its_first_solution(spec, n):
    inst = make_instance(spec, n, seed=7)
    first = solve(inst.grid, inst.starts, inst.goals, time_limit=2.0, seed=3, algorithm="lacam")
    best = solve(inst.grid, inst.starts, inst.goals, time_limit=1.0, seed=3, algorithm="lacam*")
    assert first.status == best.status == "solved"
    validate_plan(inst.grid, inst.starts, inst.goals, first.paths)
    validate_plan(inst.grid, inst.starts, inst.goals, best.paths)
    # LaCAM* walks the same search as LaCAM up to its first goal, then only improves
    assert best.stats["first_soc"] == first.soc
    assert best.soc <= first.soc
    assert best.lower_bound == first.lower_bound <= best.soc


def test_same_seed_same_plan():
    inst = make_instance("random:16x16:0.2", 24, seed=5)
    for algorithm in ("pibt", "lacam"):
        a = solve(inst.grid, inst.starts, inst.goals, time_limit=2.0, seed=11, algorithm=algorithm)
        b = solve(inst.grid, inst.starts, inst.goals, time_limit=2.0, seed=11, algorithm=algorithm)
        assert a.status == "solved"
        assert np.array_equal(a.paths, b.paths)
    a = solve(inst.grid, inst.starts, inst.goals, time_limit=0.3, seed=11)
    b = solve(inst.grid, inst.starts, inst.goals, time_limit=0.3, seed=11)
    assert a.stats["first_soc"] == b.stats["first_soc"]


def test_solve_from_mid_episode_continues_the_same_world():
    inst = generate_instance("random:20x20:0.2", 24, seed=2)
    sim = Simulator(inst.grid, inst.starts, inst.goals, max_episode_steps=256)
    policy = ShortestPathPolicy(inst.grid, inst.goals)
    for _ in range(6):
        sim.step(policy.act_from_positions(sim.positions))
    assert not sim.done
    here = sim.positions.copy()
    on_goal_now = sim.on_goal.copy()
    sol = solve(inst.grid, here, inst.goals, time_limit=1.0, seed=0, steps_taken=sim.step_count,
                max_steps=256)
    assert sol.status == "solved"
    validate_plan(inst.grid, here, inst.goals, sol.paths)
    execute(inst.grid, here, inst.goals, sol.paths, sim=sim)
    assert sim.terminated
    assert np.array_equal(sim.positions, inst.goals)
    assert np.array_equal(sim.history[6:], sol.paths)
    metrics = sim.metrics()
    assert metrics["ep_length"] == 6 + sol.makespan
    # agents resting on their goal at the switch are counted as arrived at step 6 (an upper
    # bound); every other agent's POGEMA cost follows from the plan exactly
    assert metrics["SoC"] <= sol.pogema_soc
    if not on_goal_now.any():
        assert metrics["SoC"] == sol.pogema_soc


def test_max_steps_cuts_the_plan():
    inst = make_instance("random:20x20:0.2", 16, seed=1)
    full = solve(inst.grid, inst.starts, inst.goals, time_limit=1.0, algorithm="lacam")
    assert full.makespan > 5
    cut = solve(inst.grid, inst.starts, inst.goals, time_limit=1.0, algorithm="lacam",
                max_steps=15, steps_taken=10)
    assert cut.status == "timeout" and cut.makespan == 5
    validate_plan(inst.grid, inst.starts, inst.goals, cut.paths, require_goals=False)


def test_pibt_deadlock_returns_a_partial_plan():
    grid = grid_from(["....."])
    sol = solve(grid, [[0, 0], [0, 4]], [[0, 4], [0, 0]], time_limit=0.5, algorithm="pibt",
                max_steps=20)
    assert sol.status == "timeout" and sol.time_to_first_solution is None
    assert len(sol.paths) == 21
    validate_plan(grid, [[0, 0], [0, 4]], [[0, 4], [0, 0]], sol.paths, require_goals=False)


def test_bad_input_raises_clear_errors():
    grid = grid_from(["..#", "..."])
    with pytest.raises(ValueError, match="obstacle"):
        solve(grid, [[0, 2]], [[1, 1]])
    with pytest.raises(ValueError, match="share the start"):
        solve(grid, [[0, 0], [0, 0]], [[1, 1], [1, 2]])
    with pytest.raises(ValueError, match="outside"):
        solve(grid, [[5, 0]], [[1, 1]])
    with pytest.raises(ValueError, match="unknown algorithm"):
        solve(grid, [[0, 0]], [[1, 1]], algorithm="cbs")


def test_validate_plan_names_agent_step_and_conflict():
    grid = grid_from(["...", ".#.", "..."])
    starts = np.array([[0, 0], [0, 2]])
    goals = np.array([[0, 2], [0, 0]])
    good = np.array([[[0, 0], [0, 2]], [[1, 0], [1, 2]], [[2, 0], [2, 2]], [[2, 1], [2, 1]]])
    cases = {
        "vertex": (good, 3, 0),
        "swap": (np.array([[[0, 0], [0, 2]], [[0, 1], [0, 1]]]), 1, 0),
        "start": (np.array([[[0, 1], [0, 2]]]), 0, 0),
        "obstacle": (np.array([[[0, 0], [0, 2]], [[0, 1], [1, 2]], [[1, 1], [2, 2]]]), 2, 0),
        "move": (np.array([[[0, 0], [0, 2]], [[2, 0], [1, 2]]]), 1, 0),
        "outside": (np.array([[[0, 0], [0, 2]], [[-1, 0], [1, 2]]]), 1, 0),
    }
    # a real swap: agents on adjacent cells exchange them
    cases["swap"] = (np.array([[[0, 0], [0, 1]], [[0, 1], [0, 0]]]), 1, 0)
    for kind, (paths, step, agent) in cases.items():
        s = paths[0]
        with pytest.raises(PlanError) as e:
            validate_plan(grid, s if kind != "start" else starts, goals, paths)
        assert e.value.kind == kind, (kind, str(e.value))
        assert e.value.step == step and e.value.agent == agent, (kind, str(e.value))
    with pytest.raises(PlanError, match="not at its goal") as e:
        validate_plan(grid, starts, goals, good[:3])
    assert e.value.kind == "goal"
    # following and a 4-cycle rotation are allowed
    ring = grid_from(["..", ".."])
    rot = np.array([[[0, 0], [0, 1], [1, 1], [1, 0]], [[0, 1], [1, 1], [1, 0], [0, 0]]])
    validate_plan(ring, rot[0], rot[1], rot)


def test_paths_to_actions_round_trip():
    paths = np.array([[[1, 1]], [[0, 1]], [[1, 1]], [[1, 0]], [[1, 1]], [[1, 1]]])
    assert paths_to_actions(paths)[:, 0].tolist() == [1, 2, 3, 4, 0]
    with pytest.raises(ValueError, match="not an action"):
        paths_to_actions(np.array([[[0, 0]], [[1, 1]]]))


def test_cli_writes_the_plan(tmp_path, capsys):
    out = tmp_path / "plan.json"
    rc = cli.main(["solve", "--map", "random:12x12:0.2", "--agents", "10", "--time-limit", "0.5",
                   "--seed", "3", "--output", str(out)])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "soc" in printed and "solved" in printed
    data = json.loads(out.read_text())
    for key in ("status", "soc", "pogema_soc", "makespan", "lower_bound", "time_to_first_solution",
                "runtime", "paths"):
        assert key in data
    paths = np.array(data["paths"]).transpose(1, 0, 2)  # per agent -> (T+1, N, 2)
    inst = make_instance("random:12x12:0.2", 10, 3)
    validate_plan(inst.grid, inst.starts, inst.goals, paths)
    assert data["soc"] >= data["lower_bound"]


def test_cli_scen_and_errors(tmp_path, capsys):
    (tmp_path / "m.map").write_text("type octile\nheight 3\nwidth 4\nmap\n....\n.@@.\n....\n")
    (tmp_path / "a.scen").write_text("version 1\n0\tm.map\t4\t3\t0\t0\t3\t2\t5\n"
                                     "0\tm.map\t4\t3\t3\t2\t0\t0\t5\n0\tm.map\t4\t3\t1\t0\t2\t2\t3\n")
    out = tmp_path / "o.json"
    assert cli.main(["solve", "--scen", str(tmp_path / "a.scen"), "--agents", "2",
                     "--output", str(out)]) == 0
    assert len(json.loads(out.read_text())["paths"]) == 2
    capsys.readouterr()
    assert cli.main(["solve", "--map", str(tmp_path / "missing.map")]) == 2
    assert "error:" in capsys.readouterr().err
    (tmp_path / "bad.scen").write_text("version 1\nnot a scen line\n")
    assert cli.main(["solve", "--scen", str(tmp_path / "bad.scen"), "--map", str(tmp_path / "m.map")]) == 2
    assert "error:" in capsys.readouterr().err
    # a corridor swap: no plan exists
    (tmp_path / "c.map").write_text("type octile\nheight 1\nwidth 4\nmap\n....\n")
    (tmp_path / "c.scen").write_text("version 1\n0\tc.map\t4\t1\t0\t0\t3\t0\t3\n"
                                     "0\tc.map\t4\t1\t3\t0\t0\t0\t3\n")
    rc = cli.main(["solve", "--scen", str(tmp_path / "c.scen"), "--algorithm", "lacam"])
    assert rc == 3
    assert "no plan exists" in capsys.readouterr().err


def test_numba_cache_key_covers_every_source_compiled_into_the_kernels():
    # grid.py's cached kernel compiles distances.py's BFS in: an edit there must drop the cache
    from mapf_gpt_core.numba_cache import STAMPS

    names = {p.name for p in STAMPS["kernels"][2]}
    assert {"pibt.py", "lacam.py", "refine.py", "grid.py", "distances.py"} <= names
    assert all(p.is_file() for _, _, sources in STAMPS.values() for p in sources)
    assert all("pibt.py" in {p.name for p in STAMPS[n][2]} for n in ("shield", "lacam_policy"))
