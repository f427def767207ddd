"""The lifelong planners: conflict-free moves, the window DP against brute force, LNS never
making the window worse, and the planners driving the lifelong simulator."""
import itertools

import numpy as np
import pytest

from mapf_gpt_core.expert.grid import build_neighbors, goal_distance_table
from mapf_gpt_core.expert.lifelong_search import (
    LifelongPIBT, SearchConfig, SearchError, WindowedSearch, _plan_agent, make_rng, search_step)
from mapf_gpt_core.instances import make_instance
from mapf_gpt_core.lifelong import GoalGenerator, LifelongSimulator, lifelong_instance

MOVES = np.array([[0, 0], [-1, 0], [1, 0], [0, -1], [0, 1]])


def _check_joint_move(before, actions, grid):
    after = before + MOVES[actions]
    assert (after >= 0).all() and (after[:, 0] < grid.shape[0]).all() and (after[:, 1] < grid.shape[1]).all()
    assert not grid[after[:, 0], after[:, 1]].any()
    assert len({tuple(p) for p in after}) == len(after), "vertex conflict"
    b = {tuple(p): i for i, p in enumerate(before)}
    for i, p in enumerate(after):
        j = b.get(tuple(p))
        if j is not None and j != i:
            assert tuple(after[j]) != tuple(before[i]), "edge swap"
    return after


@pytest.mark.parametrize("planner", ["pibt", "search"])
@pytest.mark.parametrize("patience", [0, 2])
@pytest.mark.parametrize("spec,n", [("maze:15x15", 24), ("random:12x12:0.25", 30), ("warehouse:2x2", 20)])
def test_planners_drive_the_lifelong_simulator_without_conflicts(planner, patience, spec, n):
    inst = lifelong_instance(make_instance(spec, n, seed=7), GoalGenerator(11))
    p = (LifelongPIBT(inst.grid, seed=3, patience=patience) if planner == "pibt"
         else WindowedSearch(inst.grid, SearchConfig(window=4, iterations=8, neighbourhood=4,
                                                     patience=patience)))
    sim = LifelongSimulator(inst, 40, keep_history=False)
    while not sim.done:
        before = sim.positions.copy()
        actions = p.step(sim.positions, sim.goals)
        expected = _check_joint_move(before, actions, inst.grid)
        sim.step(actions)
        np.testing.assert_array_equal(sim.positions, expected)  # every move executed
    assert sim.metrics()["avg_throughput"] > 0


def _brute_force_cost(start, goal, dist, nbr, res, w):
    best = None
    for moves in itertools.product(range(5), repeat=w):
        path = [start]
        ok = True
        for t, a in enumerate(moves):
            v = path[-1]
            u = v if a == 4 else nbr[v, a]
            if u < 0 or res[t + 1, u] != -1:
                ok = False
                break
            o = res[t, u]
            if u != v and o != -1 and res[t + 1, v] == o:
                ok = False
                break
            path.append(u)
        if not ok:
            continue
        hit = [t for t in range(1, w + 1) if path[t] == goal]
        c = hit[0] if hit else w + dist[path[w]]
        best = c if best is None else min(best, c)
    return -1 if best is None else best


def test_window_dp_equals_brute_force_against_reservations():
    rng = np.random.default_rng(0)
    for trial in range(40):
        grid = rng.random((5, 5)) < 0.2
        free = np.flatnonzero(~grid.ravel())
        if free.size < 8:
            continue
        nbr = build_neighbors(grid)
        w = 4
        cells = rng.choice(free, size=6, replace=False)
        start, goal = int(cells[0]), int(cells[1])
        dist = goal_distance_table(grid, np.array([divmod(goal, 5)]))[0]
        if dist[start] == np.iinfo(np.int32).max:
            continue
        res = np.full((w + 1, 25), -1, np.int32)
        # other agents: random walks of length w (they may even be inconsistent; the DP must
        # just respect them)
        for k, c in enumerate(cells[2:]):
            v = int(c)
            for t in range(w + 1):
                if res[t, v] == -1:
                    res[t, v] = k
                opts = [u for u in nbr[v] if u >= 0] + [v]
                v = int(opts[rng.integers(len(opts))])
        res[0, start] = -1
        c = 2 * 25
        out = np.empty(w + 1, np.int32)
        got = _plan_agent(start, goal, dist, nbr, res, w, np.zeros((w + 1, c), np.int64), 1,
                          np.zeros((w + 1, c), np.int32), np.zeros((w + 1, c), np.int32),
                          np.zeros((w + 1, c), np.int32), np.zeros(w + 1, np.int64), out)
        assert got == _brute_force_cost(start, goal, dist, nbr, res, w), trial
        if got >= 0:  # the path it wrote is valid and costs what it says
            assert out[0] == start
            for t in range(w):
                assert out[t + 1] == out[t] or out[t + 1] in nbr[out[t]]
                assert res[t + 1, out[t + 1]] == -1


def _window_costs(P, goals, dist):
    w = P.shape[0] - 1
    out = []
    for i in range(P.shape[1]):
        hit = [t for t in range(1, w + 1) if P[t, i] == goals[i]]
        out.append(hit[0] if hit else w + dist[i, P[w, i]])
    return np.array(out)


def _run_step(inst, iterations, w=6, k=6):
    grid = inst.grid
    h, wd = grid.shape
    nbr = build_neighbors(grid)
    q = (inst.starts[:, 0] * wd + inst.starts[:, 1]).astype(np.int32)
    g = (inst.goals[:, 0] * wd + inst.goals[:, 1]).astype(np.int32)
    dist = goal_distance_table(grid, inst.goals)
    n, c = len(q), h * wd
    P = np.empty((w + 1, n), np.int32)
    cost = np.empty(n, np.int64)
    prio = np.linspace(0.1, 0.9, n)
    search_step(q, g, nbr, dist, prio, P, False, w, iterations, k, make_rng(5),
                np.full(c, -1, np.int32), np.full(c, -1, np.int32), np.full((w + 1, c), -1, np.int32),
                np.zeros((w + 1, 2 * c), np.int64), np.zeros((w + 1, 2 * c), np.int32),
                np.zeros((w + 1, 2 * c), np.int32), np.zeros((w + 1, 2 * c), np.int32),
                np.zeros(w + 1, np.int64), 0, P, cost)
    return P, cost, g, dist, nbr


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lns_keeps_the_window_conflict_free_and_never_worse_than_pibt(seed):
    inst = make_instance("maze:17x17", 40, seed=seed)
    P0, cost0, g, dist, nbr = _run_step(inst, 0)
    P1, cost1, _, _, _ = _run_step(inst, 60)
    np.testing.assert_array_equal(cost0, _window_costs(P0, g, dist))
    np.testing.assert_array_equal(cost1, _window_costs(P1, g, dist))
    assert cost1.sum() <= cost0.sum()
    for t in range(P1.shape[0] - 1):
        a, b = P1[t], P1[t + 1]
        assert len(set(b.tolist())) == len(b)
        for i in range(len(a)):
            assert b[i] == a[i] or b[i] in nbr[a[i]]
        pos = {int(v): i for i, v in enumerate(a)}
        for i in range(len(a)):
            j = pos.get(int(b[i]))
            if j is not None and j != i:
                assert b[j] != a[i]


def test_search_outscores_pibt_in_a_crowded_maze():
    """A generated maze (not a benchmark map): the window search reaches more goals."""
    inst = lifelong_instance(make_instance("maze:15x15", 40, seed=21), GoalGenerator(3))
    scores = {}
    for name, p in (("pibt", LifelongPIBT(inst.grid, 0)),
                    ("search", WindowedSearch(inst.grid, SearchConfig(window=8, iterations=32)))):
        sim = LifelongSimulator(inst, 64, keep_history=False)
        while not sim.done:
            sim.step(p.step(sim.positions, sim.goals))
        scores[name] = sim.goals_reached
    assert scores["search"] > scores["pibt"]


@pytest.mark.parametrize("bad,message", [
    (dict(window=0), "window"), (dict(iterations=-1), "iterations"),
    (dict(neighbourhood=0), "neighbourhood"), (dict(patience=-1), "patience"),
    (dict(patience=1.5), "patience")])
def test_bad_settings_are_named(bad, message):
    with pytest.raises(SearchError, match=message):
        SearchConfig(**bad)
    if "patience" in bad:
        with pytest.raises(SearchError, match=message):
            LifelongPIBT(np.zeros((3, 3), bool), patience=bad["patience"])


def test_the_stall_rule_redraws_only_agents_that_stopped_improving():
    from mapf_gpt_core.expert.stall import StallRule

    rule = StallRule(3, patience=2, seed=0)
    prio = np.array([5.5, 7.25, 0.5])
    # agent 0 comes closer every step, agent 1 stands still, agent 2 stays on its goal
    for step, d0 in enumerate((5, 4, 3)):
        redrawn = rule.apply(np.array([d0, 6, 0]), prio)
        prio[:2] += 1.0
        assert list(redrawn) == ([1] if step == 2 else [])
    assert prio[0] == 8.5 and 0 <= prio[1] < 2 and prio[2] == 0.5
    rule.reset([0])                      # a new goal: agent 0 counts afresh
    for _ in range(2):
        assert 0 not in rule.apply(np.array([9, 6, 0]), prio)
    assert 0 in rule.apply(np.array([9, 6, 0]), prio)


def test_bad_positions_and_goals_are_named():
    grid = np.zeros((4, 4), bool)
    grid[1, 1] = True
    p = LifelongPIBT(grid)
    with pytest.raises(SearchError, match="outside"):
        p.step([[0, 0], [4, 0]], [[0, 1], [2, 2]])
    with pytest.raises(SearchError, match="obstacle"):
        p.step([[0, 0], [3, 3]], [[1, 1], [2, 2]])
    with pytest.raises(SearchError, match="one cell"):
        p.step([[0, 0], [0, 0]], [[0, 1], [2, 2]])
    split = np.zeros((3, 3), bool)
    split[:, 1] = True
    with pytest.raises(SearchError, match="not reachable"):
        WindowedSearch(split).step([[0, 0]], [[0, 2]])
