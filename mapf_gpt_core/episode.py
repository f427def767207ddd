"""One episode of the grid world as the policy sees it: observe -> tokens, step(actions).

The Episode owns the simulator (POGEMA's soft collisions), the tokenizer and the action
history, and is the only place that wires them together. The in-process rollout, evaluation,
DDG collection and the ROS simulator node all drive an Episode, so they make the same
tokenizer and simulator calls in the same order by construction; the node adds only
transport, waiting and timing.

The tokenizer's history gets the actions passed to `step` (the *intended* ones), not the
executed ones: MAPF-GPT keeps a copy of what it chose (fixtures README quirk 9).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from mapf_gpt_core.instances import Instance
from mapf_gpt_core.simulator import Simulator
from mapf_gpt_core.tokenizer import Tokenizer


@dataclass
class RolloutResult:
    """metrics: POGEMA's ISR, CSR, SoC, makespan, ep_length. trajectory: (T+1, N, 2) int64
    positions, actions: (T, N) int64 intended actions (both None without keep_trajectory).
    timings: seconds spent in the tokenizer, the policy and the simulator."""

    metrics: dict
    trajectory: np.ndarray | None
    actions: np.ndarray | None
    timings: dict = field(default_factory=dict)


def check_max_steps(max_steps) -> int:
    if int(max_steps) != max_steps or max_steps < 1:
        raise ValueError(f"max_steps must be a positive integer, got {max_steps!r}")
    return int(max_steps)


def checked_actions(actions, n: int) -> np.ndarray:
    """(n,) int64 actions, or a ValueError that names what a policy returned instead."""
    actions = np.asarray(actions)
    if actions.shape != (n,):
        raise ValueError(f"policy returned actions of shape {actions.shape}, expected ({n},)")
    if not np.issubdtype(actions.dtype, np.integer):
        raise ValueError(f"policy returned non-integer actions (dtype {actions.dtype})")
    return actions.astype(np.int64, copy=False)


class Episode:
    """`Episode(instance, max_steps=256, keep_trajectory=True)`.

    `observe(out=None) -> (N, 256) uint8` tokens of the current state; `step(actions)` applies
    one joint action (N,) and returns the executed actions (blocked moves set to 0, a
    read-only view); `done`, `step_count`, `positions`, `goals`, `on_goal`; `metrics()`;
    `result() -> RolloutResult`. `timings` accumulates tokenizer and simulator seconds (and
    the policy's, which the caller adds: the episode does not know who chose the actions)."""

    def __init__(self, instance: Instance, max_steps: int = 256, keep_trajectory: bool = True):
        if not isinstance(instance, Instance):
            raise TypeError(f"expected an Instance, got {type(instance).__name__}")
        max_steps = check_max_steps(max_steps)
        n = instance.num_agents
        self.instance = instance
        self.sim = Simulator(instance.grid, instance.starts, instance.goals, max_steps,
                             keep_history=keep_trajectory)
        self.tokenizer = Tokenizer(instance.grid)
        self.tokenizer.reset(instance.starts, instance.goals)
        self.last_actions = np.full(n, -1, dtype=np.int64)
        self.actions = np.empty((max_steps, n), np.int64) if keep_trajectory else None
        self.timings = {"tokenizer_s": 0.0, "policy_s": 0.0, "simulator_s": 0.0}
        self.num_agents = n

    @property
    def done(self) -> bool:
        return self.sim.done

    @property
    def step_count(self) -> int:
        return int(self.sim.step_count)

    @property
    def positions(self) -> np.ndarray:
        return self.sim.positions

    @property
    def goals(self) -> np.ndarray:
        return self.sim.goals

    @property
    def on_goal(self) -> np.ndarray:
        return self.sim.on_goal

    def observe(self, out: np.ndarray | None = None) -> np.ndarray:
        t0 = time.perf_counter()
        tokens = self.tokenizer.update(self.sim.positions, self.sim.goals, self.last_actions,
                                       out=out)
        self.timings["tokenizer_s"] += time.perf_counter() - t0
        return tokens

    def step(self, actions) -> np.ndarray:
        actions = checked_actions(actions, self.num_agents)
        t0 = time.perf_counter()
        if self.actions is not None:
            self.actions[self.sim.step_count] = actions
        self.sim.step(actions)
        self.last_actions = actions.copy()  # intended, not sim.executed_actions
        self.timings["simulator_s"] += time.perf_counter() - t0
        return self.sim.executed_actions

    def metrics(self) -> dict:
        return self.sim.metrics()

    def result(self) -> RolloutResult:
        sim = self.sim
        trajectory = None if sim.history is None else np.array(sim.history)
        actions = None if self.actions is None else self.actions[: sim.step_count].copy()
        return RolloutResult(sim.metrics(), trajectory, actions, dict(self.timings))


def warm_up(instance: Instance) -> None:
    """Compile / load the tokenizer and simulator kernels now, on a throwaway two-step
    episode with the same argument kinds as a real one (Numba specializes on them), so
    that the first real step does not pay seconds of start-up."""
    episode = Episode(instance, max_steps=2, keep_trajectory=True)
    episode.observe()
    episode.step(np.zeros(instance.num_agents, dtype=np.int64))
    episode.observe()
