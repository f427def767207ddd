"""The simulator against POGEMA's recorded episodes, an independent slow reference of POGEMA's
claim algorithm, physical invariants, and its error handling."""
from collections import defaultdict

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st, HealthCheck

from mapf_gpt_core import ACTION_MOVES
from mapf_gpt_core.simulator import Simulator, soft_step

FIXTURE = "pogema_soft_steps.jsonl"


def _grid(case):
    return np.array([[ch == "1" for ch in row] for row in case["map"]])


def test_fixture_file_has_all_cases(load_fixture):
    cases = load_fixture(FIXTURE)
    assert len(cases) == 51
    assert sum(len(c["steps"]) for c in cases) == 1229


def test_replays_every_pogema_case_exactly(load_fixture):
    for case in load_fixture(FIXTURE):
        cid = case["case_id"]
        n = case["num_agents"]
        assert case["action_moves"] == ACTION_MOVES.tolist()
        sim = Simulator(_grid(case), case["starts"], case["goals"], case["max_episode_steps"])
        assert sim.history.shape == (1, n, 2)
        for actions, step in zip(case["actions"], case["steps"]):
            assert not sim.done, (cid, step["t"])
            sim.step(actions)
            where = (cid, step["t"])
            assert sim.step_count == step["t"], where
            assert sim.positions.tolist() == step["positions"], where
            assert sim.executed_actions.tolist() == step["executed_actions"], where
            assert sim.on_goal.tolist() == step["on_goal"], where
            assert [sim.terminated] * n == step["terminated"], where
            assert [sim.truncated] * n == step["truncated"], where
            # POGEMA's reward: 1 for everyone at the step when all are on their goals.
            assert [float(sim.terminated)] * n == step["rewards"], where
        assert sim.done, cid
        assert sim.step_count == case["num_steps"], cid
        assert sim.metrics() == case["final_metrics"], cid
        hist = sim.history
        assert hist.shape == (case["num_steps"] + 1, n, 2), cid
        assert hist[0].tolist() == case["starts"], cid
        assert [h.tolist() for h in hist[1:]] == [s["positions"] for s in case["steps"]], cid


def test_soft_step_matches_fixture_steps(load_fixture):
    for case in load_fixture(FIXTURE):
        grid = _grid(case)
        pos = np.array(case["starts"])
        for actions, step in zip(case["actions"], case["steps"]):
            new, executed = soft_step(grid, pos, actions, return_executed=True)
            assert new.tolist() == step["positions"], (case["case_id"], step["t"])
            assert executed.tolist() == step["executed_actions"], (case["case_id"], step["t"])
            pos = new


def test_soc_quirks_of_scripted_cases(load_fixture):
    cases = {c["case_id"]: c for c in load_fixture(FIXTURE)}
    assert cases["S18"]["final_metrics"]["SoC"] == 5 and cases["S18"]["final_metrics"]["makespan"] == 3
    for cid, soc, makespan, isr in (("S18", 5, 3, 1.0), ("S19", 5, 4, 0.5)):
        c = cases[cid]
        sim = Simulator(_grid(c), c["starts"], c["goals"], c["max_episode_steps"])
        for a in c["actions"]:
            sim.step(a)
        m = sim.metrics()
        assert (m["SoC"], m["makespan"], m["ISR"]) == (soc, makespan, isr)


def test_agent_leaving_goal_on_last_step_keeps_earlier_cost():
    # One agent on a corridor: reaches its goal at step index 1, leaves it on the final step.
    grid = np.zeros((1, 5), bool)
    sim = Simulator(grid, [[0, 0], [0, 4]], [[0, 2], [0, 3]], max_episode_steps=4)
    for a in ([4, 0], [4, 0], [0, 0], [4, 0]):
        sim.step(a)
    m = sim.metrics()
    # Agent 0: on goal from step index 1 until index 2, off at the final index 3 -> cost 2.
    # Agent 1: never on its goal -> cost = episode length 4.
    assert sim.positions.tolist() == [[0, 3], [0, 4]]
    assert m["SoC"] == 2 + 4 and m["makespan"] == 4 and m["ISR"] == 0.0


# ---------------------------------------------------------------------------------------------
# An independent, slow reference: POGEMA's descending-index claim algorithm, as described in the
# fixtures' README (claims per cell, an edge table for swaps, recursive reverts).

def reference_soft_step(grid, positions, actions):
    h, w = grid.shape
    pos = [tuple(p) for p in positions]
    n = len(pos)
    target = []
    for i in range(n):
        dr, dc = ACTION_MOVES[actions[i]]
        target.append((pos[i][0] + dr, pos[i][1] + dc))
    claims = defaultdict(list)
    for i in range(n):
        claims[target[i]].append(i)
    moving = [actions[i] != 0 for i in range(n)]

    def blocked(cell):
        r, c = cell
        return not (0 <= r < h and 0 <= c < w) or grid[r, c]

    def revert(i):
        if not moving[i]:
            return
        moving[i] = False
        claims[target[i]].remove(i)
        target[i] = pos[i]
        claims[pos[i]].append(i)
        for j in list(claims[pos[i]]):
            if j != i and moving[j]:
                revert(j)

    edges = {(pos[i], target[i]): i for i in range(n) if moving[i]}
    for i in range(n):
        if moving[i] and (target[i], pos[i]) in edges:
            j = edges[(target[i], pos[i])]
            revert(i)
            revert(j)
    for i in range(n - 1, -1, -1):
        if moving[i] and (len(claims[target[i]]) > 1 or blocked(target[i])):
            revert(i)
    executed = [actions[i] if moving[i] else 0 for i in range(n)]
    return np.array(target, dtype=np.int64).reshape(n, 2), np.array(executed)


def test_reference_itself_reproduces_fixtures(load_fixture):
    for case in load_fixture(FIXTURE):
        grid = _grid(case)
        pos = np.array(case["starts"])
        for actions, step in zip(case["actions"], case["steps"]):
            pos, executed = reference_soft_step(grid, pos, actions)
            assert pos.tolist() == step["positions"], (case["case_id"], step["t"])
            assert executed.tolist() == step["executed_actions"], (case["case_id"], step["t"])


@st.composite
def dense_worlds(draw, max_side=7):
    h = draw(st.integers(1, max_side))
    w = draw(st.integers(1, max_side))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    grid = rng.random((h, w)) < draw(st.sampled_from([0.0, 0.1, 0.25]))
    free = np.flatnonzero(~grid.ravel())
    if free.size == 0:
        grid[0, 0] = False
        free = np.array([0])
    n = draw(st.integers(1, free.size))
    cells = rng.choice(free, n, replace=False)
    positions = np.stack(np.divmod(cells, w), 1)
    steps = draw(st.integers(1, 6))
    # Conflict-seeking actions: mostly moves, some waits.
    actions = rng.choice(5, size=(steps, n), p=[0.1, 0.225, 0.225, 0.225, 0.225])
    return grid, positions, actions


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(dense_worlds())
def test_kernel_matches_reference_on_dense_instances(world):
    grid, positions, actions = world
    pos = positions
    for a in actions:
        ref_pos, ref_exec = reference_soft_step(grid, pos, a)
        new, executed = soft_step(grid, pos, a, return_executed=True)
        np.testing.assert_array_equal(new, ref_pos)
        np.testing.assert_array_equal(executed, ref_exec)
        pos = new


@settings(max_examples=200, deadline=None)
@given(dense_worlds())
def test_physical_invariants(world):
    grid, positions, actions = world
    h, w = grid.shape
    sim = Simulator(grid, positions, positions[::-1], max_episode_steps=len(actions) + 1)
    for a in actions:
        before = sim.positions.copy()
        sim.step(a)
        after = sim.positions
        # Inside the map, never on an obstacle, never two agents on one cell.
        assert ((after >= 0) & (after < [h, w])).all()
        assert not grid[after[:, 0], after[:, 1]].any()
        assert len({tuple(p) for p in after.tolist()}) == len(after)
        # A wait never moves; every agent moves at most one cell, by its own action or not at all.
        moved = (after != before).any(1)
        assert not moved[a == 0].any()
        np.testing.assert_array_equal(after - before, ACTION_MOVES[sim.executed_actions])
        assert (sim.executed_actions[moved] == a[moved]).all()
        # No two agents swap cells.
        cell_before = {tuple(p): i for i, p in enumerate(before.tolist())}
        for i in np.flatnonzero(moved):
            j = cell_before.get(tuple(after[i]))
            if j is not None:
                assert tuple(after[j]) != tuple(before[i])
        if sim.done:
            break


def test_rotations_and_chains():
    grid = np.zeros((2, 2), bool)
    # 2x2 rotation of 4: all move (clockwise).
    pos = [[0, 0], [0, 1], [1, 1], [1, 0]]
    new = soft_step(grid, pos, [4, 2, 3, 1])
    assert new.tolist() == [[0, 1], [1, 1], [1, 0], [0, 0]]
    # Same rotation with one member waiting: nobody moves.
    new = soft_step(grid, pos, [4, 2, 0, 1])
    assert new.tolist() == pos
    # A swap: both stay.
    grid = np.zeros((1, 3), bool)
    assert soft_step(grid, [[0, 0], [0, 1]], [4, 3]).tolist() == [[0, 0], [0, 1]]
    # A train behind a free cell moves together.
    assert soft_step(grid, [[0, 0], [0, 1]], [4, 4]).tolist() == [[0, 1], [0, 2]]
    # Vertex conflict: lowest index wins whatever the geometry.
    grid = np.zeros((1, 3), bool)
    assert soft_step(grid, [[0, 2], [0, 0]], [3, 4]).tolist() == [[0, 1], [0, 0]]
    assert soft_step(grid, [[0, 0], [0, 2]], [4, 3]).tolist() == [[0, 1], [0, 2]]


def test_metrics_mid_episode_are_what_a_cut_here_would_report():
    grid = np.zeros((1, 6), bool)
    sim = Simulator(grid, [[0, 0], [0, 5]], [[0, 1], [0, 3]], max_episode_steps=10)
    assert sim.metrics() == {"ISR": 0.0, "CSR": 0.0, "SoC": 0, "makespan": 0, "ep_length": 0}
    sim.step([4, 3])    # agent 0 arrives at step index 0
    assert sim.metrics() == {"ISR": 0.5, "CSR": 0.0, "SoC": 1 + 1, "makespan": 1, "ep_length": 1}
    sim.step([0, 3])    # agent 1 arrives at step index 1: all on goal, terminated
    assert sim.terminated
    assert sim.metrics() == {"ISR": 1.0, "CSR": 1.0, "SoC": 1 + 2, "makespan": 2, "ep_length": 2}
    # Same instance truncated at 1 step reports exactly the first mid-episode numbers.
    cut = Simulator(grid, [[0, 0], [0, 5]], [[0, 1], [0, 3]], max_episode_steps=1)
    cut.step([4, 3])
    assert cut.truncated and cut.metrics() == {"ISR": 0.5, "CSR": 0.0, "SoC": 2, "makespan": 1, "ep_length": 1}


def test_soft_step_errors_and_reused_scratch():
    grid = np.zeros((2, 3), bool)
    with pytest.raises(ValueError, match=r"agents 0 and 2 share the position \(0, 0\)"):
        soft_step(grid, [[0, 0], [1, 1], [0, 0]], [0, 0, 0])
    with pytest.raises(ValueError, match="agent 1: action 7"):
        soft_step(grid, [[0, 0], [1, 1]], [4, 7])
    with pytest.raises(ValueError, match=r"agent 0: position \(2, 0\) is off the 2x3 map"):
        soft_step(grid, [[2, 0]], [0])
    # Failed calls leave no stale occupants behind: the cells are free for the next call.
    assert soft_step(grid, [[0, 1], [1, 0]], [3, 1]).tolist() == [[0, 0], [1, 0]]
    # The input is never modified, and a grid mutated in place is seen afresh.
    pos = np.array([[0, 0]])
    assert soft_step(grid, pos, [4]).tolist() == [[0, 1]] and pos.tolist() == [[0, 0]]
    grid[0, 1] = True
    assert soft_step(grid, pos, [4]).tolist() == [[0, 0]]


def test_history_grows_and_can_be_off():
    grid = np.zeros((1, 200), bool)
    sim = Simulator(grid, [[0, 0]], [[0, 199]], max_episode_steps=150)
    for _ in range(150):
        sim.step([4])
    assert sim.truncated and not sim.terminated and sim.done
    assert sim.history.shape == (151, 1, 2)
    np.testing.assert_array_equal(sim.history[:, 0, 1], np.arange(151))
    sim = Simulator(grid, [[0, 0]], [[0, 3]], keep_history=False)
    sim.step([4])
    assert sim.history is None


def test_terminates_when_all_on_goal_and_refuses_more_steps():
    grid = np.zeros((1, 3), bool)
    sim = Simulator(grid, [[0, 0]], [[0, 1]], max_episode_steps=10)
    sim.step([4])
    assert sim.terminated and not sim.truncated and sim.done
    assert sim.metrics() == {"ISR": 1.0, "CSR": 1.0, "SoC": 1, "makespan": 1, "ep_length": 1}
    with pytest.raises(ValueError, match="episode is over"):
        sim.step([0])


def test_state_is_read_only():
    sim = Simulator(np.zeros((2, 2), bool), [[0, 0]], [[1, 1]])
    with pytest.raises(ValueError):
        sim.positions[0, 0] = 1
    with pytest.raises(ValueError):
        sim.on_goal[0] = True


@pytest.mark.parametrize("starts, goals, message", [
    ([[0, 0], [0, 0]], [[1, 1], [1, 0]], "share the start"),
    ([[0, 1]], [[1, 1]], r"agent 0: start \(0, 1\) is an obstacle"),
    ([[0, 0]], [[0, 1]], r"agent 0: goal \(0, 1\) is an obstacle"),
    ([[0, 0], [5, 0]], [[1, 1], [1, 0]], r"agent 1: start \(5, 0\) is off the 2x2 map"),
    ([[0, 0]], [[-1, 0]], "off the 2x2 map"),
    ([[0, 0], [1, 0]], [[1, 1]], "2 starts but 1 goals"),
    (np.zeros((0, 2), int), np.zeros((0, 2), int), "at least one agent"),
    ([0, 0], [1, 1], "shape"),
])
def test_bad_construction(starts, goals, message):
    grid = np.array([[False, True], [False, False]])
    with pytest.raises(ValueError, match=message):
        Simulator(grid, starts, goals)


def test_bad_steps_change_nothing():
    grid = np.zeros((3, 3), bool)
    sim = Simulator(grid, [[0, 0], [1, 1], [2, 2]], [[2, 2], [0, 0], [1, 1]])
    before = sim.positions.copy()
    for actions, message in (([1, 2], "vector of 3"), ([[1, 2, 3]], "vector of 3"),
                             ([4, 5, 2], "agent 1: action 5"), ([4, 2, -1], "agent 2: action -1"),
                             ([0.5, 1, 1], "integers")):
        with pytest.raises(ValueError, match=message):
            sim.step(actions)
        np.testing.assert_array_equal(sim.positions, before)
        assert sim.step_count == 0
    # The cell table is intact: a following step behaves normally.
    sim.step([4, 3, 1])
    assert sim.positions.tolist() == [[0, 1], [1, 0], [1, 2]]
    assert sim.history.shape == (2, 3, 2)
    with pytest.raises(ValueError, match="max_episode_steps"):
        Simulator(grid, [[0, 0]], [[1, 1]], max_episode_steps=0)
