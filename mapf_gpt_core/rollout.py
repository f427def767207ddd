"""In-process episodes: a policy drives an Episode until it is done.

One step: the episode's tokenizer turns the state into (N, 256) tokens, the policy maps them
to actions, the episode's simulator applies them under POGEMA's soft collisions
(mapf_gpt_core.episode holds that wiring, shared with the ROS simulator node).

A policy is anything with `.act(tokens) -> (N,) actions`. If it also has `.reset()` (like
mapf_gpt_core.policy.Policy, whose reset re-seeds its sampler, as the reference does per
episode) it is called at the start, so the same seed, weights and instance give the same
trajectory every time.

With `shield` ("naive", "cs-pibt" or a ShieldConfig) a policy that has `.decide(tokens) ->
(actions, probabilities)` (Policy does) is asked for both, and the episode's shield ranks by
the probabilities; a policy with only `act` counts as certain of its choice. Without a
shield the policy's `act` is called exactly as before.
"""
from __future__ import annotations

import time
from typing import Callable, Sequence

import numpy as np

from mapf_gpt_core.episode import Episode, RolloutResult, check_max_steps, checked_actions
from mapf_gpt_core.instances import Instance
from mapf_gpt_core.shield import ShieldConfig
from mapf_gpt_core.tokenizer import NUM_TOKENS


def _reset_policy(policy, reset_policy: bool) -> None:
    if reset_policy and callable(getattr(policy, "reset", None)):
        policy.reset()


def _decider(policy, shielded: bool):
    """tokens -> (actions, probabilities or None): `decide` where a shield can use it."""
    decide = getattr(policy, "decide", None)
    if shielded and callable(decide):
        return decide
    return lambda tokens: (policy.act(tokens), None)


def rollout(instance: Instance, policy, max_steps: int = 256, keep_trajectory: bool = True,
            progress: bool = False, reset_policy: bool = True,
            callback: Callable[[int, np.ndarray, np.ndarray], None] | None = None,
            shield: str | ShieldConfig | None = None) -> RolloutResult:
    """Run one episode to termination (all agents on goal) or truncation (max_steps).

    callback(step, tokens, actions), if given, sees every step's observations and chosen
    actions (the policy's, before any shield) before the simulator applies them (the tokens
    buffer is reused: copy to keep)."""
    episode = Episode(instance, max_steps, keep_trajectory, shield=shield)
    decide = _decider(policy, episode.shield is not None)
    _reset_policy(policy, reset_policy)
    buffer = np.empty((episode.num_agents, NUM_TOKENS), dtype=np.uint8)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=episode.sim.max_episode_steps, unit="step", desc="rollout", leave=False)
    try:
        while not episode.done:
            tokens = episode.observe(buffer)
            t0 = time.perf_counter()
            actions, probabilities = decide(tokens)
            actions = checked_actions(actions, episode.num_agents)
            episode.timings["policy_s"] += time.perf_counter() - t0
            if callback is not None:
                callback(episode.step_count, tokens, actions)
            episode.step(actions, probabilities)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(on_goal=f"{episode.metrics()['ISR']:.0%}", refresh=False)
    finally:
        if bar is not None:
            bar.close()
    return episode.result()


def rollout_many(instances: Sequence[Instance], policy, max_steps: int = 256,
                 keep_trajectory: bool = True, progress: bool = False,
                 reset_policy: bool = True,
                 shield: str | ShieldConfig | None = None) -> list[RolloutResult]:
    """Run many episodes side by side: one `policy.act` call per step for the agents of all
    episodes still running (what makes evaluation and DDG data collection fast on a batched
    model). With a sampling policy the random stream is shared, so the episodes differ from
    separate `rollout` calls; with a greedy policy they are identical."""
    max_steps = check_max_steps(max_steps)
    episodes = [Episode(inst, max_steps, keep_trajectory, shield=shield) for inst in instances]
    if not episodes:
        return []
    decide = _decider(policy, episodes[0].shield is not None)
    _reset_policy(policy, reset_policy)
    buffer = np.empty((sum(e.num_agents for e in episodes), NUM_TOKENS), dtype=np.uint8)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=max_steps, unit="step", desc=f"{len(episodes)} episodes", leave=False)
    try:
        running = [e for e in episodes if not e.done]
        while running:
            spans, offset = [], 0
            for e in running:
                e.observe(buffer[offset:offset + e.num_agents])
                spans.append((offset, offset + e.num_agents))
                offset += e.num_agents
            t0 = time.perf_counter()
            actions, probabilities = decide(buffer[:offset])
            actions = checked_actions(actions, offset)
            elapsed = time.perf_counter() - t0
            for e, (a, b) in zip(running, spans):
                e.timings["policy_s"] += elapsed * (b - a) / offset
                e.step(actions[a:b].copy(), None if probabilities is None else probabilities[a:b])
            running = [e for e in running if not e.done]
            if bar is not None:
                bar.update(1)
                bar.set_postfix(running=len(running), refresh=False)
    finally:
        if bar is not None:
            bar.close()
    return [e.result() for e in episodes]
