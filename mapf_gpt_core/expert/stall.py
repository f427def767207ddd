"""The stall rule over PIBT's lifelong priorities (`--shield-patience`, `--planner-patience`).

PIBT's priority grows by one every step an agent is away from its goal, so the order of two
agents on their way never changes: in a dead end or a corridor the same agent can block
another for ever (PIBT is complete only where every two cells lie on a cycle). The rule: an
agent whose distance to its goal has not improved for `patience` steps draws a fresh random
tie-breaker priority in [0, 1), as if it had just reached a goal. It then yields to every
agent still on its way, and stalled agents among themselves change order at random.
Patience 4 was chosen on generated maps (benchmarks/bench_patience.py).
"""
from __future__ import annotations

import numpy as np

_NONE = np.iinfo(np.int64).max


class StallRule:
    """`StallRule(n, patience, seed)`; `.apply(distances, priorities)` once a step with every
    agent's distance to its goal where it stands; `.reset(agents)` when they get new goals."""

    def __init__(self, num_agents: int, patience: int, seed: int = 0):
        self.patience = int(patience)
        self.best = np.full(num_agents, _NONE, dtype=np.int64)
        self.stalled = np.zeros(num_agents, dtype=np.int64)
        self.rng = np.random.default_rng([int(seed), 1])

    def reset(self, agents) -> None:
        self.best[agents] = _NONE
        self.stalled[agents] = 0

    def apply(self, distances, priorities: np.ndarray) -> np.ndarray:
        """Redraw the priorities (in place) of the agents stalled for `patience` steps; returns
        their indices."""
        d = np.asarray(distances, dtype=np.int64)
        better = d < self.best
        self.best[better] = d[better]
        self.stalled = np.where(better, 0, self.stalled + 1)
        stalled = np.flatnonzero((self.stalled >= self.patience) & (d > 0))
        if stalled.size:
            priorities[stalled] = self.rng.random(stalled.size)
            self.stalled[stalled] = 0
            self.best[stalled] = d[stalled]
        return stalled


def check_patience(value, what: str, error: type[Exception] = ValueError) -> None:
    """`error` naming `what` unless `value` is an integer >= 0."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise error(f"{what} must be an integer >= 0, got {value!r}")
