"""One episode of a policy driving robots in-process, on a simulated clock.

`robot_rollout(instance, policy, robots, ...)` drives a RobotWorld the way the robots world node
does over ROS (observe, decide, send what may be sent, take the reports, wait up to
`report_wait` for the robots sent this step, mark losses), with FakeRobots in place of the
robots and time advanced in ticks of `dt` simulated seconds. Tests use it for the parity with
the in-process Episode (robots that report at once) and for the dependency rule under delays;
benchmarks/bench_robots.py uses it for throughput and makespan against delay probability.
"""
from __future__ import annotations

import math

import numpy as np

from mapf_gpt_core.fake_robots import FakeRobots
from mapf_gpt_core.robot_world import ExecutionOptions, RobotWorld


def check_reports(world: RobotWorld, ids, cells, stamps, now: float, last_stamp) -> np.ndarray:
    """(K,) bool: which reports pass world.check_report (the refused ones are counted)."""
    ok = np.ones(len(ids), dtype=bool)
    for k in range(len(ids)):  # what a node does per message; here a handful per tick
        why = world.check_report(int(cells[k, 0]), int(cells[k, 1]), float(stamps[k]), now,
                                 float(last_stamp[ids[k]]))
        if why is not None:
            world.refuse(why)
            ok[k] = False
        else:
            last_stamp[ids[k]] = stamps[k]
    return ok


def robot_rollout(instance, policy, robots: FakeRobots, max_steps: int = 256, shield=None,
                  options: ExecutionOptions | None = None, dt: float = 0.02,
                  observer=None) -> RobotWorld:
    """Run the episode to its end (or `max_steps` decisions, then drain); -> the RobotWorld
    (its `metrics(now)`, `trajectory_array()`, `execution_summary()`; `world.clock` is the
    simulated time at the end). `observer(world, ids, cells, stamps)` sees every accepted
    batch of reports (tests check the reported positions with it)."""
    options = options or ExecutionOptions()
    world = RobotWorld(instance, max_steps, shield, options, now=0.0)
    n = world.num_agents
    last_stamp = np.full(n, -math.inf)
    clock = {"now": 0.0}

    def pump():
        now = clock["now"]
        ids, cells = world.release(now)
        robots.command(ids, cells, now)
        ids, cells = world.pending_targets()       # a rejoined robot gets its target again
        robots.command(ids, cells, now)
        ids, cells, stamps = robots.poll(now)
        ok = check_reports(world, ids, cells, stamps, now, last_stamp)
        world.report(ids[ok], cells[ok], stamps[ok], now)
        if observer is not None:
            observer(world, ids[ok], cells[ok], stamps[ok])
        world.update(now)

    pump()
    while not world.done:
        tokens = world.observe()
        if hasattr(policy, "decide"):
            actions, probabilities = policy.decide(tokens)
        else:
            actions, probabilities = policy.act(tokens), None
        world.decide(np.asarray(actions, dtype=np.int64), probabilities)
        step_start = clock["now"]
        while True:
            pump()
            ex = world.executor
            if not ex.moving.any() and not ex.releasable().any():
                break
            if clock["now"] - step_start >= options.report_wait:
                break
            clock["now"] += dt
    end = clock["now"] + options.drain_timeout
    while world.executor.moving.any() and clock["now"] < end:
        clock["now"] += dt
        pump()
    world.clock = clock["now"]
    return world


__all__ = ["robot_rollout", "check_reports"]
