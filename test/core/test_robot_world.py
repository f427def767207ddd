"""The robots world (mapf_gpt_core.robot_world) driven in-process with fake robots: the same
trajectory as the in-process Episode when robots report at once, and safe, complete episodes
when they are late, drop and repeat reports, or stop."""
import numpy as np
import pytest

from mapf_gpt_core.commands.options import DEFAULT_WEIGHTS
from mapf_gpt_core.fake_robots import FakeRobotOptions, FakeRobots
from mapf_gpt_core.instances import make_instance
from mapf_gpt_core.model import random_model
from mapf_gpt_core.policy import Policy
from mapf_gpt_core.robot_rollout import robot_rollout
from mapf_gpt_core.robot_world import (FUTURE, OBSTACLE, OUT_OF_ORDER, OUTSIDE, TOO_OLD,
                                       ExecutionOptions, RobotWorld)
from mapf_gpt_core.rollout import rollout


def has_rotation(before, after):
    """Did a joint move (positions before -> after) contain a cycle of robots entering each
    other's cells (the one move the robots world replaces by waiting)?"""
    where = {tuple(p): i for i, p in enumerate(before)}
    nxt = {i: where.get(tuple(after[i])) for i in range(len(before))
           if tuple(after[i]) != tuple(before[i])}
    for start in nxt:
        seen, k = set(), start
        while k is not None and k in nxt and k not in seen:
            seen.add(k)
            k = nxt[k]
        if k == start:
            return True
    return False


@pytest.mark.parametrize("shield", ["none", "naive", "cs-pibt"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_on_time_robots_follow_the_episode_step_for_step(shield, seed):
    instance = make_instance("random:10x10:0.15", 10, seed)
    reference = rollout(instance, Policy(random_model("tiny", 0), device="cpu", greedy=True),
                        max_steps=24, shield=shield)
    robots = FakeRobots(instance.starts, FakeRobotOptions(move_time=0.0, heartbeat=0.0))
    world = robot_rollout(instance, Policy(random_model("tiny", 0), device="cpu", greedy=True),
                          robots, max_steps=24, shield=shield)
    ours = world.trajectory_array()
    ref = reference.trajectory
    rotations = [t for t in range(len(ref) - 1) if has_rotation(ref[t], ref[t + 1])]
    upto = (rotations[0] + 1) if rotations else len(ref)
    assert ours.shape[1:] == ref.shape[1:]
    np.testing.assert_array_equal(ours[:upto], ref[:upto])
    if not rotations:
        assert ours.shape == ref.shape
    assert world.metrics(world.clock)["refused_reports"] == 0


def unique_reported(world, *_):
    cells = world.executor.cells
    assert len(np.unique(cells)) == len(cells), "two reported positions in one cell"


@pytest.mark.parametrize("delay_prob", [0.1, 0.3])
def test_late_dropping_repeating_robots_reach_every_goal_safely(delay_prob):
    instance = make_instance("random:12x12:0.1", 12, 5)
    options = FakeRobotOptions(delay_prob=delay_prob, delay_min=0.2, delay_max=2.0,
                               drop_prob=0.1, repeat_prob=0.1, move_time=0.05)
    robots = FakeRobots(instance.starts, options, seed=7)
    positions = []

    def observer(world, ids, cells, stamps):
        unique_reported(world)
        positions.append(world.executor.cells.copy())

    world = robot_rollout(instance, Policy(DEFAULT_WEIGHTS, device="cpu", greedy=True), robots,
                          max_steps=128, shield="cs-pibt",
                          options=ExecutionOptions(report_wait=0.5), observer=observer)
    m = world.metrics(world.clock)
    assert m["CSR"] == 1.0, m
    assert robots.delayed > 0 and robots.dropped > 0 and robots.repeated > 0
    assert m["late_arrivals"] > 0 and m["max_arrival_delay_s"] > 0.2
    for a, b in zip(positions, positions[1:]):   # no swap between two snapshots
        moved = np.flatnonzero(a != b)
        for i in moved:
            j = np.flatnonzero(a == b[i])
            assert not (len(j) and b[j[0]] == a[i])


def test_stopped_robots_are_lost_then_rejoin_and_the_others_carry_on():
    instance = make_instance("random:12x12:0.1", 12, 6)
    options = FakeRobotOptions(stop_prob=0.05, stop_seconds=3.0, move_time=0.05)
    robots = FakeRobots(instance.starts, options, seed=3)
    world = robot_rollout(instance, Policy(DEFAULT_WEIGHTS, device="cpu", greedy=True), robots,
                          max_steps=160, shield="cs-pibt",
                          options=ExecutionOptions(robot_timeout=1.0, report_wait=0.5),
                          observer=unique_reported)
    summary = world.execution_summary()
    assert robots.stops > 0
    assert summary["lost"], "a robot silent past the timeout must be lost"
    assert all(e["rejoined"] is not None for e in summary["lost"])
    assert world.metrics(world.clock)["CSR"] == 1.0


def test_bad_reports_are_named():
    instance = make_instance("empty:4x4", 2, 0)
    grid = instance.grid.copy()
    grid[3, 3] = True
    from mapf_gpt_core.instances import Instance
    starts = np.array([[0, 0], [1, 1]])
    world = RobotWorld(Instance(grid, starts, np.array([[2, 2], [0, 3]])),
                       options=ExecutionOptions(max_report_age=10.0, max_clock_skew=0.5))
    assert world.check_report(5, 0, 1.0, 1.0, -1) == OUTSIDE
    assert world.check_report(-1, 0, 1.0, 1.0, -1) == OUTSIDE
    assert world.check_report(3, 3, 1.0, 1.0, -1) == OBSTACLE
    assert world.check_report(0, 0, 2.0, 1.0, -1) == FUTURE
    assert world.check_report(0, 0, float("nan"), 1.0, -1) == FUTURE
    assert world.check_report(0, 0, -20.0, 1.0, -1) == TOO_OLD
    assert world.check_report(0, 0, 0.5, 1.0, 0.8) == OUT_OF_ORDER
    assert world.check_report(0, 0, 1.0, 1.0, 0.8) is None
    world.report([0], [[1, 0]], [1.0], 1.0)        # a cell robot 0 was never sent to
    assert world.refusals and world.positions[0].tolist() == [0, 0]


@pytest.mark.parametrize("shield", ["naive", "cs-pibt"])
def test_the_shield_routes_around_a_lost_robot(shield):
    """Robot 1 goes silent in a corridor cell and is lost: the shield sees its cell as an
    obstacle (no plan of a ready robot enters it), and the world never sends anyone there."""
    from mapf_gpt_core.instances import Instance

    grid = np.zeros((3, 5), dtype=bool)
    starts = np.array([[1, 0], [1, 2]])
    goals = np.array([[1, 4], [0, 2]])
    world = RobotWorld(Instance(grid, starts, goals), shield=shield,
                       options=ExecutionOptions(robot_timeout=1.0))
    world.report([0], [[1, 0]], [1.5], 1.5)          # robot 0 alive, robot 1 silent
    assert list(world.update(2.0)) == [1]
    lost_cell = 1 * 5 + 2
    for step in range(6):
        world.observe()
        world.decide(np.array([4, 0]))             # robot 0 wants to go right, through (1,2)
        ids, cells = world.release(2.0 + step)
        assert lost_cell not in (cells[:, 0] * 5 + cells[:, 1]).tolist()
        if len(ids):
            world.report(ids, cells, np.full(len(ids), 2.0 + step), 2.0 + step)
        world.report([0], [world.positions[0]], [2.0 + step], 2.0 + step)
        assert (world.shield.nbr[:, :] != lost_cell).all()   # nobody's neighbour any more
    assert world.positions[1].tolist() == [1, 2]


@pytest.mark.parametrize("shield", ["none", "cs-pibt"])
@pytest.mark.parametrize("seed", [0, 1])
def test_on_time_robots_follow_the_lifelong_episode_step_for_step(shield, seed):
    """Lifelong: the same moves, the same goals handed out at the same steps, the same
    throughput as the in-process lifelong Episode (POGEMA's rule)."""
    from mapf_gpt_core.lifelong import GoalGenerator, lifelong_instance

    instance = lifelong_instance(make_instance("random:8x8:0.1", 8, seed), GoalGenerator(seed))
    policy = lambda: Policy(DEFAULT_WEIGHTS, device="cpu", greedy=True)  # noqa: E731
    reference = rollout(instance, policy(), max_steps=40, shield=shield)
    robots = FakeRobots(instance.starts, FakeRobotOptions(move_time=0.0, heartbeat=0.0))
    world = robot_rollout(instance, policy(), robots, max_steps=40, shield=shield)
    ours, ref = world.trajectory_array(), reference.trajectory
    rotations = [t for t in range(len(ref) - 1) if has_rotation(ref[t], ref[t + 1])]
    upto = (rotations[0] + 1) if rotations else len(ref)
    np.testing.assert_array_equal(ours[:upto], ref[:upto])
    assert sorted(c for c in world.goal_log if c[0] < upto) == \
        sorted(c for c in reference.goal_changes if c[0] < upto)   # (robots report in any order)
    assert reference.metrics["goals_reached"] > 8, "robots must reach goals, some more than once"
    if not rotations:
        assert sorted(world.goal_log) == sorted(reference.goal_changes)
        metrics = world.metrics(world.clock)
        assert metrics["goals_reached"] == reference.metrics["goals_reached"]
        assert metrics["avg_throughput"] == pytest.approx(reference.metrics["avg_throughput"])


def test_a_lifelong_world_ends_at_its_step_limit_only():
    """One robot shuttling between the ends of a corridor scores on every arrival and the
    world goes on until its step limit."""
    from mapf_gpt_core.lifelong import GoalSequences, LifelongInstance

    grid = np.zeros((1, 4), dtype=bool)
    instance = LifelongInstance(grid, [[0, 0]], None, GoalSequences([[[0, 3], [0, 0]]]))
    world = RobotWorld(instance, 12)
    now = 0.0
    while not world.done:
        world.observe()
        world.decide(np.array([4 if world.goals[0, 1] > world.positions[0, 1] else 3]))
        now += 1.0
        ids, cells = world.release(now)
        world.report(ids, cells, np.full(len(ids), now), now)
    assert world.step_count == 12
    assert world.reached.tolist() == [4]          # 3 steps a leg: 0->3, 3->0, 0->3, 3->0
    assert [c[0] for c in world.goal_log] == [3, 6, 9, 12]
    assert world.metrics(now)["avg_throughput"] == pytest.approx(4 / 12)
