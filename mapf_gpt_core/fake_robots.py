"""Robots that behave like real ones, for dry runs: late, silent, repeating, stopping.

`FakeRobots(starts, options, seed, now)` holds N robots on a grid (a start row of -1: not
placed yet; its first target places it). `command(ids, cells, now)` sends
targets; each robot moves there after `move_time` seconds, or with probability `delay_prob`
after an extra random delay in [delay_min, delay_max]; it reports the cell stamped at the
moment it got there. A report is dropped with probability `drop_prob` and sent twice with
probability `repeat_prob`; every `heartbeat` seconds a robot reports where it is anyway (what
real robots do: a pose stream). With probability `stop_prob` per target a robot stops for
`stop_seconds`: no move and no report; then it carries on. `poll(now)` returns the reports
due. The ROS fake-robots node (mapf_gpt_ros.fake_robots) serves them over DDS; tests and the
benchmark drive the same object in-process on a simulated clock. Vectorized over the robots.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mapf_gpt_core.errors import OptionError
from mapf_gpt_core.config import option


@dataclass
class FakeRobotOptions:
    """Behaviour of fake robots (`mapf-gpt fake-robots` options)."""

    delay_prob: float = option(0.0, "probability that a move starts late (by a random delay "
                                    "in [--delay-min, --delay-max] seconds)")
    delay_min: float = option(0.5, "shortest extra delay of a late move, seconds")
    delay_max: float = option(3.0, "longest extra delay of a late move, seconds")
    move_time: float = option(0.05, "seconds a move takes when it is not late")
    drop_prob: float = option(0.0, "probability that a report is never sent")
    repeat_prob: float = option(0.0, "probability that a report is sent twice")
    stop_prob: float = option(0.0, "probability, per target, that the robot stops for "
                                   "--stop-seconds (no move, no report) before carrying on")
    stop_seconds: float = option(8.0, "how long a stopped robot stays silent, seconds")
    heartbeat: float = option(0.5, "seconds between reports of where a robot is (0: only on "
                                   "arrival)")

    def __post_init__(self):
        for name in ("delay_prob", "drop_prob", "repeat_prob", "stop_prob"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise OptionError(f"{name} must be a probability in [0, 1], got {v!r}")
        for name in ("delay_min", "delay_max", "move_time", "stop_seconds", "heartbeat"):
            if not getattr(self, name) >= 0:
                raise OptionError(f"{name} must be >= 0 seconds, got {getattr(self, name)!r}")
        if self.delay_max < self.delay_min:
            raise OptionError(f"delay_max ({self.delay_max}) must be >= delay_min ({self.delay_min})")


class FakeRobots:
    def __init__(self, starts, options: FakeRobotOptions | None = None, seed: int = 0,
                 now: float = 0.0):
        self.options = options or FakeRobotOptions()
        self.cells = np.array(starts, dtype=np.int64).reshape(-1, 2)
        n = self.num_robots = len(self.cells)
        self.rng = np.random.default_rng(seed)
        self.target = np.full((n, 2), -1, dtype=np.int64)
        self.move_at = np.full(n, np.inf)
        self.silent_until = np.full(n, -np.inf)
        self.next_beat = np.full(n, float(now))       # a first report at once
        self.delayed = 0
        self.stops = 0
        self.dropped = 0
        self.repeated = 0

    def command(self, ids, cells, now: float) -> None:
        """New targets for robots `ids` (a repeat of the current target or cell changes
        nothing). A robot not placed yet (start row -1) is put on its first target at once."""
        ids = np.asarray(ids, dtype=np.int64).reshape(-1)
        cells = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
        new = ~(self.target[ids] == cells).all(axis=1) & ~(self.cells[ids] == cells).all(axis=1)
        ids, cells = ids[new], cells[new]
        unplaced = self.cells[ids, 0] < 0
        self.cells[ids[unplaced]] = cells[unplaced]
        self.next_beat[ids[unplaced]] = now
        ids, cells = ids[~unplaced], cells[~unplaced]
        if not ids.size:
            return
        o, k = self.options, len(ids)
        start = np.maximum(now, self.silent_until[ids])
        stop = self.rng.random(k) < o.stop_prob
        self.silent_until[ids[stop]] = now + o.stop_seconds
        start = np.where(stop, now + o.stop_seconds, start)
        late = self.rng.random(k) < o.delay_prob
        extra = np.where(late, self.rng.uniform(o.delay_min, o.delay_max, size=k), 0.0)
        self.target[ids] = cells
        self.move_at[ids] = start + o.move_time + extra
        self.delayed += int(late.sum())
        self.stops += int(stop.sum())

    def poll(self, now: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Reports due at `now`: (ids, (K, 2) cells, stamps), in the order to send them."""
        o = self.options
        awake = (self.silent_until <= now) & (self.cells[:, 0] >= 0)
        arrive = awake & (self.move_at <= now)
        a = np.flatnonzero(arrive)
        self.cells[a] = self.target[a]
        stamps_a = self.move_at[a].copy()
        self.move_at[a] = np.inf
        self.target[a] = -1
        beat = awake & ~arrive & (self.next_beat <= now) if o.heartbeat > 0 else np.zeros_like(awake)
        b = np.flatnonzero(beat)
        ids = np.concatenate([a, b])
        stamps = np.concatenate([stamps_a, np.full(len(b), float(now))])
        if o.heartbeat > 0:
            self.next_beat[ids] = now + o.heartbeat
        keep = self.rng.random(len(ids)) >= o.drop_prob
        self.dropped += int((~keep).sum())
        ids, stamps = ids[keep], stamps[keep]
        twice = self.rng.random(len(ids)) < o.repeat_prob
        self.repeated += int(twice.sum())
        ids = np.concatenate([ids, ids[twice]])
        stamps = np.concatenate([stamps, stamps[twice]])
        return ids, self.cells[ids].copy(), stamps

    def stats(self) -> dict:
        return {"delayed_moves": self.delayed, "stops": self.stops,
                "dropped_reports": self.dropped, "repeated_reports": self.repeated}


__all__ = ["FakeRobotOptions", "FakeRobots"]
