"""In-process episodes: instance + policy + simulator + tokenizer, stepped until done.

One step: the tokenizer turns (positions, goals, last intended actions) into (N, 256) tokens,
the policy maps them to actions, the simulator applies them under POGEMA's soft collisions.
The tokenizer's history gets the *intended* actions, not the executed ones (MAPF-GPT keeps a
copy of what it chose; fixtures README quirk 9).

A policy is anything with `.act(tokens) -> (N,) actions`. If it also has `.reset()` (like
mapf_gpt_core.policy.Policy, whose reset re-seeds its sampler, as the reference does per
episode) it is called at the start, so the same seed, weights and instance give the same
trajectory every time.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from mapf_gpt_core.instances import Instance
from mapf_gpt_core.simulator import Simulator
from mapf_gpt_core.tokenizer import NUM_TOKENS, Tokenizer


@dataclass
class RolloutResult:
    """metrics: POGEMA's ISR, CSR, SoC, makespan, ep_length. trajectory: (T+1, N, 2) int64
    positions, actions: (T, N) int64 intended actions (both None without keep_trajectory).
    timings: seconds spent in the tokenizer, the policy and the simulator."""

    metrics: dict
    trajectory: np.ndarray | None
    actions: np.ndarray | None
    timings: dict = field(default_factory=dict)


def _checked_actions(actions, n: int) -> np.ndarray:
    actions = np.asarray(actions)
    if actions.shape != (n,):
        raise ValueError(f"policy returned actions of shape {actions.shape}, expected ({n},)")
    if not np.issubdtype(actions.dtype, np.integer):
        raise ValueError(f"policy returned non-integer actions (dtype {actions.dtype})")
    return actions.astype(np.int64, copy=False)


def _reset_policy(policy, reset_policy: bool) -> None:
    if reset_policy and callable(getattr(policy, "reset", None)):
        policy.reset()


class _Episode:
    """One episode's simulator, tokenizer and bookkeeping."""

    def __init__(self, instance: Instance, max_steps: int, keep_trajectory: bool):
        if not isinstance(instance, Instance):
            raise TypeError(f"expected an Instance, got {type(instance).__name__}")
        n = instance.num_agents
        self.sim = Simulator(instance.grid, instance.starts, instance.goals, max_steps,
                             keep_history=keep_trajectory)
        self.tokenizer = Tokenizer(instance.grid)
        self.tokenizer.reset(instance.starts, instance.goals)
        self.last_actions = np.full(n, -1, dtype=np.int64)
        self.actions = np.empty((max_steps, n), np.int64) if keep_trajectory else None
        self.timings = {"tokenizer_s": 0.0, "policy_s": 0.0, "simulator_s": 0.0}
        self.n = n

    def observe(self, out: np.ndarray) -> np.ndarray:
        t0 = time.perf_counter()
        tokens = self.tokenizer.update(self.sim.positions, self.sim.goals, self.last_actions,
                                       out=out)
        self.timings["tokenizer_s"] += time.perf_counter() - t0
        return tokens

    def step(self, actions: np.ndarray) -> None:
        t0 = time.perf_counter()
        if self.actions is not None:
            self.actions[self.sim.step_count] = actions
        self.sim.step(actions)
        self.last_actions = actions.copy()  # intended, not sim.executed_actions
        self.timings["simulator_s"] += time.perf_counter() - t0

    def result(self) -> RolloutResult:
        sim = self.sim
        trajectory = None if sim.history is None else np.array(sim.history)
        actions = None if self.actions is None else self.actions[: sim.step_count].copy()
        return RolloutResult(sim.metrics(), trajectory, actions, dict(self.timings))


def _check_max_steps(max_steps) -> int:
    if int(max_steps) != max_steps or max_steps < 1:
        raise ValueError(f"max_steps must be a positive integer, got {max_steps!r}")
    return int(max_steps)


def rollout(instance: Instance, policy, max_steps: int = 256, keep_trajectory: bool = True,
            progress: bool = False, reset_policy: bool = True,
            callback: Callable[[int, np.ndarray, np.ndarray], None] | None = None
            ) -> RolloutResult:
    """Run one episode to termination (all agents on goal) or truncation (max_steps).

    callback(step, tokens, actions), if given, sees every step's observations and chosen
    actions before the simulator applies them (the tokens buffer is reused: copy to keep)."""
    max_steps = _check_max_steps(max_steps)
    episode = _Episode(instance, max_steps, keep_trajectory)
    _reset_policy(policy, reset_policy)
    buffer = np.empty((episode.n, NUM_TOKENS), dtype=np.uint8)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=max_steps, unit="step", desc="rollout", leave=False)
    try:
        while not episode.sim.done:
            tokens = episode.observe(buffer)
            t0 = time.perf_counter()
            actions = _checked_actions(policy.act(tokens), episode.n)
            episode.timings["policy_s"] += time.perf_counter() - t0
            if callback is not None:
                callback(episode.sim.step_count, tokens, actions)
            episode.step(actions)
            if bar is not None:
                m = episode.sim.metrics()
                bar.update(1)
                bar.set_postfix(on_goal=f"{m['ISR']:.0%}", refresh=False)
    finally:
        if bar is not None:
            bar.close()
    return episode.result()


def rollout_many(instances: Sequence[Instance], policy, max_steps: int = 256,
                 keep_trajectory: bool = True, progress: bool = False,
                 reset_policy: bool = True) -> list[RolloutResult]:
    """Run many episodes side by side: one `policy.act` call per step for the agents of all
    episodes still running (what makes evaluation and DDG data collection fast on a batched
    model). With a sampling policy the random stream is shared, so the episodes differ from
    separate `rollout` calls; with a greedy policy they are identical."""
    max_steps = _check_max_steps(max_steps)
    episodes = [_Episode(inst, max_steps, keep_trajectory) for inst in instances]
    if not episodes:
        return []
    _reset_policy(policy, reset_policy)
    buffer = np.empty((sum(e.n for e in episodes), NUM_TOKENS), dtype=np.uint8)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=max_steps, unit="step", desc=f"{len(episodes)} episodes", leave=False)
    try:
        running = [e for e in episodes if not e.sim.done]
        while running:
            spans, offset = [], 0
            for e in running:
                e.observe(buffer[offset:offset + e.n])
                spans.append((offset, offset + e.n))
                offset += e.n
            t0 = time.perf_counter()
            actions = _checked_actions(policy.act(buffer[:offset]), offset)
            elapsed = time.perf_counter() - t0
            for e, (a, b) in zip(running, spans):
                e.timings["policy_s"] += elapsed * (b - a) / offset
                e.step(actions[a:b].copy())
            running = [e for e in running if not e.sim.done]
            if bar is not None:
                bar.update(1)
                bar.set_postfix(running=len(running), refresh=False)
    finally:
        if bar is not None:
            bar.close()
    return [e.result() for e in episodes]
