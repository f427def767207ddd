"""The world as robots report it: observations from reported cells, decisions executed with
delay-tolerant dependencies (mapf_gpt_core.execution).

`RobotWorld` is what the robots world node drives (mapf_gpt_ros.world_node) and what tests and
benchmarks drive in-process. Each step: `observe()` tokenizes every robot at its *reported*
cell with its goal (the same Tokenizer calls as mapf_gpt_core.episode.Episode); `decide(actions,
probabilities)` turns the policies' choices into a conflict-free joint move with the episode's
shield (none: POGEMA's soft collisions, as the simulator would execute them), keeps the moves
of the robots that are *ready* (arrived, not lost) and adds them to the dependency graph; the
robots that are still on their way, or lost, stay where they reported (their choices count
only in the tokenizer's action history, as in Episode). `release(now)` gives the targets that
may be sent now, `report(...)` takes the robots' reports. With robots that report at once,
the trajectory is the in-process Episode's step for step (tested); a rotation (robots that
would enter each other's cells in a cycle) is the one joint move a real fleet cannot execute,
so its robots wait instead. The shield sees lost robots' cells and the targets of robots still
on their way as obstacles, so it routes the ready robots around them.

With a LifelongInstance (mapf_gpt_core.lifelong) the world is lifelong, POGEMA's rule where
robots report: a robot scores when it reports arriving on its goal (or, its new goal being the
cell it stands on, when it stays there for a step) and gets its next goal from the instance's
source at once, so the next observation and the shield see it. With robots that report at once
this is the in-process lifelong Episode step for step (tested). It ends at max_steps only.

Bad reports never reach the graph: `check_report` names what is wrong (outside the map, on an
obstacle, a stamp from the future or too old, older than the robot's last report), the caller
counts and logs it and the robot's last good state stays.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mapf_gpt_core.errors import OptionError
from mapf_gpt_core.config import option
from mapf_gpt_core.execution import DependencyExecutor
from mapf_gpt_core.expert.grid import build_neighbors
from mapf_gpt_core.instances import Instance
from mapf_gpt_core.lifelong import LifelongInstance
from mapf_gpt_core.shield import check_probabilities, make_shield, one_hot, shield_config
from mapf_gpt_core.simulator import soft_step
from mapf_gpt_core.tokenizer import Tokenizer


@dataclass
class ExecutionOptions:
    """How the robots world executes decisions (flags of `mapf-gpt fleet --world robots` and
    parameters of the world node)."""

    robot_timeout: float = option(
        5.0, "seconds without a report after which a robot is lost: its cells stay blocked, "
        "the others route around it, and it rejoins when it reports again")
    report_wait: float = option(
        2.0, "seconds each step waits for the robots it sent to report their arrival; then the "
        "next step is decided without the late ones (they keep their cells)")
    max_report_age: float = option(
        30.0, "a report stamped more than this many seconds before now is refused")
    max_clock_skew: float = option(
        0.5, "a report stamped more than this many seconds after now is refused")
    drain_timeout: float = option(
        30.0, "after the last step, seconds to wait for the robots still on their way")

    def __post_init__(self):
        for name in ("robot_timeout", "report_wait", "max_report_age", "drain_timeout"):
            if not getattr(self, name) > 0:
                raise OptionError(f"{name} must be > 0 seconds, got {getattr(self, name)!r}")
        if not self.max_clock_skew >= 0:
            raise OptionError(f"max_clock_skew must be >= 0 seconds, got {self.max_clock_skew!r}")


# why a report is refused (counted per reason)
OUTSIDE, OBSTACLE, FUTURE, TOO_OLD, OUT_OF_ORDER, UNEXPECTED = (
    "outside the map", "on an obstacle", "stamped in the future", "stamped too far in the past",
    "older than the robot's last report", "a cell the robot was not sent to")


def check_report(grid, options: ExecutionOptions, row: int, col: int, stamp: float, now: float,
                 last_stamp: float) -> str | None:
    """None, or why a report (a cell, its stamp in seconds, now, the robot's last good stamp)
    is refused."""
    h, w = grid.shape
    if not (0 <= row < h and 0 <= col < w):
        return OUTSIDE
    if grid[row, col]:
        return OBSTACLE
    if not math.isfinite(stamp) or stamp > now + options.max_clock_skew:
        return FUTURE
    if stamp < now - options.max_report_age:
        return TOO_OLD
    if stamp < last_stamp:
        return OUT_OF_ORDER
    return None


class RobotWorld:
    """`RobotWorld(instance, max_steps=256, shield=None, options=ExecutionOptions(), now=0.0)`.
    `observe()`, `decide(actions, probabilities=None) -> admitted`, `release(now) -> (ids,
    (K, 2) target cells)`, `check_report(robot, row, col, stamp, now) -> None | reason`,
    `report(ids, cells (K, 2), stamps, now)`, `update(now)` (losses), `done`, `finished`,
    `result()`. Lifelong: `reached` (N,) goals reached per robot, `goal_log` [[step, robot,
    row, col], ...] every goal handed out after the first ones."""

    def __init__(self, instance: Instance | LifelongInstance, max_steps: int = 256, shield=None,
                 options: ExecutionOptions | None = None, now: float = 0.0):
        if not isinstance(instance, (Instance, LifelongInstance)):
            raise TypeError(f"expected an Instance, got {type(instance).__name__}")
        self.instance = instance
        self.lifelong = isinstance(instance, LifelongInstance)
        self.options = options or ExecutionOptions()
        self.max_steps = int(max_steps)
        self.grid = np.asarray(instance.grid, dtype=bool)
        self.width = self.grid.shape[1]
        n = self.num_agents = instance.num_agents
        self.goals = np.array(instance.goals, dtype=np.int64)
        self.goal_cells = self.goals[:, 0] * self.width + self.goals[:, 1]
        self.executor = DependencyExecutor(self.grid, instance.starts, self.options.robot_timeout, now)
        self.tokenizer = Tokenizer(self.grid)
        self.tokenizer.reset(instance.starts, instance.goals)
        self.shield_config = shield_config(shield)
        self.shield = make_shield(self.shield_config, instance)
        self.last_actions = np.full(n, -1, dtype=np.int64)
        self.step_count = 0
        self.started = now
        self.trajectory = [self.executor.positions()]
        self.actions, self.policy_actions, self.ready_log = [], [], []
        self._tokens = None
        self._blocked_key = np.zeros(self.grid.size, dtype=bool).tobytes()
        self._shield_nbr = None
        self.refusals: dict[str, int] = {}
        self.arrival_delays: list[float] = []      # seconds from a target sent to its arrival
        self.late_arrivals = 0                      # arrivals later than report_wait
        self.lost_events: list[dict] = []          # {robot, at, rejoined}
        self.goal_time = np.full(n, np.nan)        # when each robot last reached its goal
        self.goal_step = np.zeros(n, dtype=np.int64)
        self.moves_done = 0
        self.withdrawn = 0
        self.reached = np.zeros(n, dtype=np.int64) if self.lifelong else None
        self.goal_log: list[list[int]] = []
        self._stream = instance.goal_stream() if self.lifelong else None
        self._update_goals(now)

    # ------------------------------------------------------------------ state
    @property
    def positions(self) -> np.ndarray:
        return self.executor.positions()

    @property
    def on_goal(self) -> np.ndarray:
        return self.executor.cells == self.goal_cells

    @property
    def done(self) -> bool:
        """No more decisions: every robot reported on its goal (one-shot), or the step limit."""
        if self.lifelong:
            return self.step_count >= self.max_steps
        return bool(self.on_goal.all()) or self.step_count >= self.max_steps

    @property
    def finished(self) -> bool:
        """Done and nothing left on its way."""
        return self.done and not self.executor.moving.any()

    @property
    def lost(self) -> np.ndarray:
        return self.executor.lost

    # ------------------------------------------------------------------ a step
    def observe(self, out: np.ndarray | None = None) -> np.ndarray:
        tokens = self.tokenizer.update(self.positions, self.goals, self.last_actions, out=out)
        self._tokens = tokens
        return tokens

    def decide(self, actions, probabilities=None) -> np.ndarray:
        """One step's decisions -> admitted (N,) bool (robots whose move entered the graph)."""
        n = self.num_agents
        actions = np.asarray(actions)
        if actions.shape != (n,) or not np.issubdtype(actions.dtype, np.integer):
            raise ValueError(f"actions must be ({n},) integers, got {actions.shape} {actions.dtype}")
        actions = actions.astype(np.int64)
        if ((actions < 0) | (actions > 4)).any():
            i = int(np.flatnonzero((actions < 0) | (actions > 4))[0])
            raise ValueError(f"actions[{i}] = {int(actions[i])} is not an action (0..4)")
        if probabilities is not None:
            probabilities = check_probabilities(probabilities, n)
        ex = self.executor
        ready = ex.ready
        positions = self.positions
        if self.step_count > 0:  # the state this decision is taken on
            self.trajectory.append(positions)
        wanted = np.where(ready, actions, 0)           # the others stay where they reported
        if self.shield is None:  # POGEMA's soft step: waiting robots already block their cells
            _, executed = soft_step(self.grid, positions, wanted, return_executed=True)
        else:
            self._block_for_shield()
            p = one_hot(wanted) if probabilities is None else probabilities.copy()
            p[~ready] = one_hot(np.zeros(int((~ready).sum()), np.int64))
            executed = self.shield.step(positions, wanted, p, self._tokens)
        executed = np.where(ready, executed, 0)
        admitted = ex.append(executed)
        self.actions.append(np.where(admitted, executed, 0))
        self.policy_actions.append(actions.copy())
        self.ready_log.append(ready)
        self.last_actions = actions.copy()                # intended, as Episode keeps them
        self.step_count += 1
        if self.lifelong:  # stayed on a goal that is the cell it stands on: scores this step
            self._score(np.flatnonzero(ready & (self.actions[-1] == 0) & self.on_goal))
        return admitted

    def _score(self, robots: np.ndarray) -> None:
        """Lifelong: `robots` reached their goals; each gets its next one now."""
        if robots.size == 0:
            return
        self.reached[robots] += 1
        new = np.asarray(self._stream.next_goals(robots, self.positions), dtype=np.int64)
        self.goals[robots] = new
        self.goal_cells[robots] = new[:, 0] * self.width + new[:, 1]
        self.goal_log.extend([self.step_count, int(a), int(g[0]), int(g[1])]
                             for a, g in zip(robots, new))
        retarget = getattr(self.shield, "retarget", None)
        if retarget is not None:
            retarget(robots, new)

    def _block_for_shield(self) -> None:
        """The shield sees lost robots' cells and the targets of robots on their way as
        obstacles (its neighbour table without them; distances unchanged), so it routes the
        others around them instead of planning moves the dependency graph would refuse. With
        nobody lost or late the table is the episode's own."""
        ex = self.executor
        blocked = np.zeros(self.grid.size, dtype=bool)
        blocked[ex.cells[ex.lost]] = True
        moving = np.flatnonzero(ex.moving)
        blocked[ex.moves[moving, ex.n_done[moving]]] = True
        key = blocked.tobytes()
        if key == self._blocked_key:
            return
        self._blocked_key = key
        if self._shield_nbr is None:
            self._shield_nbr = self.shield.nbr
        self.shield.nbr = (self._shield_nbr if not blocked.any() else
                           build_neighbors(self.grid | blocked.reshape(self.grid.shape)))

    def release(self, now: float) -> tuple[np.ndarray, np.ndarray]:
        """(ids, (K, 2) cells): targets that may be sent now (their dependencies reported)."""
        ids = self.executor.release(now)
        cells = self.executor.targets(ids)
        return ids, np.stack([cells // self.width, cells % self.width], axis=1)

    def pending_targets(self) -> tuple[np.ndarray, np.ndarray]:
        """(ids, (K, 2) cells) of every robot sent a target it has not reported reaching
        (what a world re-sends to a robot that rejoins or missed its target)."""
        ex = self.executor
        ids = ex.resend()
        cells = ex.moves[ids, ex.n_done[ids]]
        return ids, np.stack([cells // self.width, cells % self.width], axis=1)

    def check_report(self, row: int, col: int, stamp: float, now: float,
                     last_stamp: float) -> str | None:
        return check_report(self.grid, self.options, row, col, stamp, now, last_stamp)

    def refuse(self, reason: str) -> None:
        self.refusals[reason] = self.refusals.get(reason, 0) + 1

    def report(self, ids, cells, stamps, now: float) -> np.ndarray:
        """Checked reports in arrival order -> outcome per report (execution's codes)."""
        ids = np.asarray(ids, dtype=np.int64).reshape(-1)
        cells = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
        flat = cells[:, 0] * self.width + cells[:, 1]
        ex = self.executor
        sent_at = ex.released_at[ids].copy()
        lost_before = ex.lost[ids].copy()
        outcome = ex.report(ids, flat, stamps, now)
        arrived = outcome == 1
        if self.lifelong and arrived.any():
            came = np.unique(ids[arrived])
            self._score(came[self.on_goal[came]])
        if arrived.any():
            delays = np.asarray(stamps, dtype=np.float64)[arrived] - sent_at[arrived]
            self.arrival_delays.extend(delays.tolist())
            self.late_arrivals += int((delays > self.options.report_wait).sum())
            self.moves_done += int(arrived.sum())
        if (outcome == 2).any():
            self.refusals[UNEXPECTED] = self.refusals.get(UNEXPECTED, 0) + int((outcome == 2).sum())
        rejoined = np.unique(ids[lost_before & ~ex.lost[ids]])
        for i in rejoined:
            for event in reversed(self.lost_events):
                if event["robot"] == int(i) and event["rejoined"] is None:
                    event["rejoined"] = round(float(now - self.started), 3)
                    break
        self._update_goals(now)
        return outcome

    def update(self, now: float) -> np.ndarray:
        """Mark robots lost after the timeout, withdraw the moves that wait on them; -> newly lost."""
        newly = self.executor.mark_lost(now)
        for i in newly:
            self.lost_events.append({"robot": int(i), "at": round(float(now - self.started), 3),
                                     "cell": [int(x) for x in self.positions[i]], "rejoined": None})
        if self.executor.lost.any():
            self.withdrawn += len(self.executor.cancel_blocked())
        return newly

    def _update_goals(self, now: float) -> None:
        on = self.on_goal
        arrived = on & np.isnan(self.goal_time)
        self.goal_time[arrived] = now - self.started
        self.goal_step[arrived] = self.step_count
        self.goal_time[~on] = np.nan

    # ------------------------------------------------------------------ results
    def trajectory_array(self) -> np.ndarray:
        """(T+1, N, 2): the reported positions each decision was taken on, then the last ones."""
        return np.stack(self.trajectory + [self.executor.positions()])

    def metrics(self, now: float) -> dict:
        on = self.on_goal
        n = self.num_agents
        steps = np.where(on, self.goal_step, self.step_count)
        delays = np.asarray(self.arrival_delays, dtype=np.float64)
        elapsed = max(now - self.started, 1e-9)
        goal_times = self.goal_time[on]
        return {
            "ISR": float(on.mean()), "CSR": float(on.all()),
            "SoC": int(steps.sum()), "makespan": int(steps.max()) if n else 0,
            "ep_length": int(self.step_count),
            "makespan_s": float(goal_times.max()) if on.all() and n else float(elapsed),
            "wall_s": float(elapsed),
            "moves_done": int(self.moves_done),
            "throughput_moves_per_s": float(self.moves_done / elapsed),
            "mean_arrival_delay_s": float(delays.mean()) if delays.size else 0.0,
            "max_arrival_delay_s": float(delays.max()) if delays.size else 0.0,
            "late_arrivals": int(self.late_arrivals),
            "lost_robots": len({e["robot"] for e in self.lost_events}),
            "refused_reports": int(sum(self.refusals.values())),
            "withdrawn_moves": int(self.withdrawn),
            **({} if not self.lifelong else {
                "goals_reached": int(self.reached.sum()),
                "avg_throughput": float(self.reached.sum() / self.max_steps)}),
        }

    def execution_summary(self) -> dict:
        """What the episode result states about delays, losses and refused reports."""
        delays = np.asarray(self.arrival_delays, dtype=np.float64)
        return {
            "arrival_delay_s": {"count": int(delays.size),
                                "mean": float(delays.mean()) if delays.size else 0.0,
                                "p95": float(np.percentile(delays, 95)) if delays.size else 0.0,
                                "max": float(delays.max()) if delays.size else 0.0},
            "late_arrivals": int(self.late_arrivals),
            "lost": list(self.lost_events),
            "lost_now": np.flatnonzero(self.executor.lost).tolist(),
            "refused_reports": dict(self.refusals),
            "withdrawn_moves": int(self.withdrawn),
            "options": {k: getattr(self.options, k) for k in self.options.__dataclass_fields__},
        }


__all__ = ["ExecutionOptions", "RobotWorld", "check_report", "OUTSIDE", "OBSTACLE", "FUTURE", "TOO_OLD",
           "OUT_OF_ORDER", "UNEXPECTED"]
