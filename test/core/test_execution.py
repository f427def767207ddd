"""The dependency rule of delay-tolerant execution (mapf_gpt_core.execution), checked on random
plans and random delay patterns against the physical picture: every robot is somewhere, moves
only when sent, and reports (or fails to report) what it did."""
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from mapf_gpt_core.execution import DependencyExecutor, ExecutionError


def random_world(rng, h, w, n, density=0.15):
    grid = rng.random((h, w)) < density
    free = np.flatnonzero(~grid.ravel())
    if len(free) < n:
        grid[:] = False
        free = np.arange(h * w)
    cells = rng.choice(free, size=n, replace=False)
    return grid, np.stack([cells // w, cells % w], axis=1)


class Robots:
    """The physical robots: where each really is, and the reports it sends."""

    def __init__(self, ex: DependencyExecutor):
        self.ex = ex
        self.where = ex.cells.copy()
        self.target = np.full(ex.num_robots, -1)

    def check(self):
        """Reported cells distinct; no robot sent into a cell that is reported or sent to."""
        ex = self.ex
        assert len(np.unique(ex.cells)) == ex.num_robots, "two reported positions in one cell"
        moving = np.flatnonzero(self.target >= 0)
        targets = self.target[moving]
        assert len(np.unique(targets)) == len(targets), "two robots sent into one cell"
        assert not np.isin(targets, ex.cells).any(), "a robot sent into a reported cell"
        assert not np.isin(targets, self.where[np.setdiff1d(np.arange(ex.num_robots), moving)]).any()

    def release(self, now):
        ids = self.ex.release(now)
        self.target[ids] = self.ex.targets(ids)
        self.check()
        return ids

    def step(self, rng, now, p_arrive, p_drop, p_repeat, silent):
        """Each moving robot that is not silent arrives with probability p_arrive (its report
        dropped with p_drop); every robot that is not silent may repeat its last report."""
        n = self.ex.num_robots
        before = self.ex.cells.copy()
        order = rng.permutation(n)
        for i in order:  # one report at a time, so every intermediate state is checked
            if silent[i]:
                continue
            if self.target[i] >= 0 and rng.random() < p_arrive[i]:
                self.where[i] = self.target[i]
                self.target[i] = -1
                if rng.random() < p_drop:
                    continue
                out = self.ex.report([i], [self.where[i]], [now])
                assert out[0] == 1, "an arrival at the cell the robot was sent to"
                self.check()
            if rng.random() < p_repeat:
                out = self.ex.report([i], [self.where[i]], [now])
                assert out[0] in (0, 1, 3)
                self.check()
        # no swap between two snapshots of the reported positions
        after = self.ex.cells
        moved = np.flatnonzero(before != after)
        for i in moved:
            j = np.flatnonzero(before == after[i])
            assert not (len(j) and after[j[0]] == before[i]), "a swap of reported positions"

    def heartbeat(self, now, silent):
        ids = np.flatnonzero(~silent)
        self.ex.report(ids, self.where[ids], np.full(len(ids), now))
        self.check()


def run(ex, robots, rng, ticks, p_arrive, p_drop, p_repeat, plan_online=None, loss=None):
    now = 0.0
    silent = np.zeros(ex.num_robots, dtype=bool)
    for tick in range(ticks):
        now = float(tick)
        if loss is not None:
            silent = loss(tick)
        if plan_online is not None:
            plan_online(ex, now)
        robots.release(now)
        robots.step(rng, now, p_arrive, p_drop, p_repeat, silent)
        robots.heartbeat(now, silent)
        ex.mark_lost(now)
        if plan_online is not None:
            ex.cancel_blocked()
        robots.check()
        if plan_online is None and ex.finished and (robots.target < 0).all():
            return tick
    return None


@settings(max_examples=40, deadline=None)
@given(st.integers(3, 9), st.integers(3, 9), st.integers(0, 10**9), st.floats(0.1, 1.0),
       st.floats(0, 0.5), st.integers(1, 30))
def test_a_whole_plan_runs_to_its_end_under_any_delays(h, w, seed, slowest, p_drop, steps):
    """A plan given up front (random moves, the executor admits the safe ones) runs to its last
    cell for every robot, whatever the delays and dropped reports; reported positions never
    share a cell or swap."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, max(2, h * w // 3)))
    grid, starts = random_world(rng, h, w, n)
    ex = DependencyExecutor(grid, starts)
    for _ in range(steps):
        ex.append(rng.integers(0, 5, size=n))
    final = ex.plan_cell.copy()
    robots = Robots(ex)
    p_arrive = rng.uniform(slowest * 0.2, 1.0, size=n)
    done = run(ex, robots, rng, 5000, p_arrive, p_drop, 0.2)
    assert done is not None, "the plan did not finish"
    assert (ex.cells == final).all() and (robots.where == final).all()


@settings(max_examples=30, deadline=None)
@given(st.integers(3, 8), st.integers(3, 8), st.integers(0, 10**9), st.floats(0, 0.5),
       st.integers(1, 40))
def test_online_decisions_on_reported_state_are_safe_and_always_drain(h, w, seed, p_drop, ticks):
    """Decisions taken for ready robots only, from the reported state (as the world node
    does; here random moves): reported positions never collide, and whatever was admitted
    always runs to its end once decisions stop (nothing waits forever on a robot that
    reports)."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, max(2, h * w // 3)))
    grid, starts = random_world(rng, h, w, n)
    ex = DependencyExecutor(grid, starts)
    robots = Robots(ex)
    p_arrive = rng.uniform(0.2, 1.0, size=n)

    def decide(ex, now):
        ex.append(np.where(ex.ready, rng.integers(0, 5, size=n), 0))

    run(ex, robots, rng, ticks, p_arrive, p_drop, 0.2, plan_online=decide)
    assert run(ex, robots, rng, 5000, p_arrive, p_drop, 0.2) is not None, "admitted moves stalled"
    assert (robots.where == ex.plan_cell).all()


@settings(max_examples=30, deadline=None)
@given(st.integers(3, 8), st.integers(3, 8), st.integers(0, 10**9))
def test_lost_robots_block_their_cells_and_rejoin(h, w, seed):
    """Robots go silent for a while (lost after the timeout) and come back: their cells stay
    blocked, moves waiting on them are withdrawn and re-decided, nothing ever collides, and a
    robot that reports again is no longer lost."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, max(3, h * w // 3)))
    grid, starts = random_world(rng, h, w, n)
    ex = DependencyExecutor(grid, starts, timeout=2.5)
    robots = Robots(ex)
    silent_from = rng.integers(0, 40, size=n)
    silent_for = np.where(rng.random(n) < 0.4, rng.integers(3, 15, size=n), 0)
    lost_seen = np.zeros(n, dtype=bool)

    def loss(tick):
        return (tick >= silent_from) & (tick < silent_from + silent_for)

    def plan_online(ex, now):
        lost_seen[:] |= ex.lost
        ex.append(np.where(ex.ready, rng.integers(0, 5, size=n), 0))
        # the shield's view: a ready robot never gets a lost robot's cell
        for i in np.flatnonzero(ex.lost):
            assert ex.last_visitor[ex.cells[i]] == i

    run(ex, robots, rng, 80, rng.uniform(0.3, 1.0, size=n), 0.1, 0.2,
        plan_online=plan_online, loss=loss)
    assert not ex.lost.any(), "a robot that reports again must rejoin"
    assert lost_seen[silent_for >= 4].all(), "a robot silent past the timeout is lost"


def test_a_rotation_and_a_swap_are_never_admitted_a_following_chain_is():
    grid = np.zeros((2, 3), dtype=bool)
    # 2x2 rotation: (0,0)->(0,1)->(1,1)->(1,0)->(0,0)
    ex = DependencyExecutor(grid, [[0, 0], [0, 1], [1, 1], [1, 0]])
    assert not ex.append(np.array([4, 2, 3, 1])).any()
    # swap
    ex = DependencyExecutor(grid, [[0, 0], [0, 1]])
    assert not ex.append(np.array([4, 3])).any()
    # chain: robot 1 follows robot 0 into its cell; sent only after robot 0 reported leaving
    ex = DependencyExecutor(grid, [[0, 1], [0, 0]])
    assert ex.append(np.array([4, 4])).all()
    assert list(ex.release(0.0)) == [0]
    assert list(ex.release(0.0)) == []          # robot 1 waits: robot 0 still reports (0,1)
    assert ex.report([0], [2], [0.5])[0] == 1   # robot 0 arrives at (0,2)
    assert list(ex.release(1.0)) == [1]
    assert ex.targets([1])[0] == 1


def test_reports_of_cells_never_sent_are_refused_and_state_kept():
    grid = np.zeros((3, 3), dtype=bool)
    ex = DependencyExecutor(grid, [[0, 0], [2, 2]])
    assert ex.report([0], [4], [0.1])[0] == 2   # (1,1): never sent there
    assert ex.cells[0] == 0 and ex.refused == 1
    ex.append(np.array([2, 0]))
    ex.release(0.2)
    assert ex.report([0], [5], [0.3])[0] == 2   # not the target either
    assert ex.report([0], [3], [0.4])[0] == 1


def test_a_lost_robot_keeps_both_cells_and_followers_are_withdrawn():
    grid = np.zeros((1, 4), dtype=bool)
    ex = DependencyExecutor(grid, [[0, 1], [0, 0]], timeout=1.0)
    ex.append(np.array([4, 4]))             # robot 0 -> (0,2), robot 1 follows into (0,1)
    assert list(ex.release(0.0)) == [0]
    ex.report([1], [0], [1.5])              # robot 1 heartbeats; robot 0 silent
    assert list(ex.mark_lost(2.0)) == [0]
    assert list(ex.cancel_blocked()) == [1]  # robot 1's unsent move is withdrawn
    assert ex.ready[1] and not ex.ready[0]
    assert not ex.append(np.array([0, 4]))[1]   # (0,1) stays blocked by the lost robot
    assert ex.report([0], [2], [2.5])[0] == 1   # robot 0 reports its arrival: it rejoins
    assert not ex.lost[0]
    assert ex.append(np.array([0, 4]))[1]
    assert list(ex.release(3.0)) == [1]


def test_bad_starts_and_actions_are_refused():
    grid = np.zeros((2, 2), dtype=bool)
    with pytest.raises(ExecutionError, match="one cell"):
        DependencyExecutor(grid, [[0, 0], [0, 0]])
    with pytest.raises(ExecutionError, match="outside"):
        DependencyExecutor(grid, [[2, 0]])
    ex = DependencyExecutor(grid, [[0, 0]])
    with pytest.raises(ExecutionError, match="0..4"):
        ex.append(np.array([7]))
    with pytest.raises(ExecutionError, match="does not exist"):
        ex.report([3], [0], [0.0])
    assert math.isinf(ex.timeout)
