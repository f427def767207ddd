"""One episode of the grid world as the policy sees it: observe -> tokens, step(actions).

The Episode owns the simulator (POGEMA's soft collisions), the tokenizer and the action
history, and is the only place that wires them together. The in-process rollout, evaluation,
DDG collection and the ROS simulator node all drive an Episode, so they make the same
tokenizer and simulator calls in the same order by construction; the node adds only
transport, waiting and timing.

The tokenizer's history gets the actions passed to `step` (the *intended* ones), not the
executed ones: MAPF-GPT keeps a copy of what it chose (fixtures README quirk 9).

With a LifelongInstance (mapf_gpt_core.lifelong) the episode is lifelong: POGEMA's
`on_target="restart"`, every agent on its goal after a step gets its next goal at once (the
tokenizer and the shield see it from the next observation on), `max_steps` None runs without
end (without a trajectory), and the metrics add `avg_throughput`.

With a collision shield (`shield="naive"` or `"cs-pibt"`, mapf_gpt_core.shield) `step` first
turns the policy's choices (and, for cs-pibt, its probabilities) into a conflict-free joint
move, which the simulator then executes exactly; the recorded `actions` are those executed
moves and `policy_actions` the policy's own choices. Without one (`none`, the default)
nothing changes: the same calls in the same order as before shields existed.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from mapf_gpt_core.episode_record import episode_record
from mapf_gpt_core.instances import Instance
from mapf_gpt_core.shield import ShieldConfig, check_probabilities, make_shield, shield_config
from mapf_gpt_core.simulator import Simulator
from mapf_gpt_core.tokenizer import Tokenizer


@dataclass
class RolloutResult:
    """metrics: POGEMA's ISR, CSR, SoC, makespan, ep_length. trajectory: (T+1, N, 2) int64
    positions, actions: (T, N) int64 actions passed to the simulator: the intended ones, or
    with a shield the executed (shielded) ones, which move every agent exactly as written.
    policy_actions: (T, N) the policy's own choices with a shield, else None. (Arrays are
    None without keep_trajectory.) timings: seconds spent in the tokenizer, the policy, the
    simulator (and the shield, with one)."""

    metrics: dict
    trajectory: np.ndarray | None
    actions: np.ndarray | None
    timings: dict = field(default_factory=dict)
    policy_actions: np.ndarray | None = None
    goal_changes: list | None = None   # lifelong: [[step, agent, row, col], ...] (with trajectory)

    def to_record(self, instance: Instance, **context) -> dict:
        """The episode record (mapf_gpt_core.episode_record, with its schema version) of this
        result on `instance`; `context`: map_spec, scen, seed, max_steps, shield, status."""
        return episode_record(self, instance, **context)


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
    """`Episode(instance, max_steps=256, keep_trajectory=True, shield=None)`.

    `observe(out=None) -> (N, 256) uint8` tokens of the current state; `step(actions,
    probabilities=None)` applies one joint action (N,) and returns the executed actions
    (blocked moves set to 0, a read-only view); `done`, `step_count`, `positions`, `goals`,
    `on_goal`; `metrics()`; `result() -> RolloutResult`. `timings` accumulates tokenizer and
    simulator seconds (and the policy's, which the caller adds: the episode does not know who
    chose the actions).

    shield: None / "none", "naive", "cs-pibt" or a ShieldConfig (ValueError for other names).
    probabilities: (N, 5) the policy's distributions, which cs-pibt ranks by (None: the
    one-hot of `actions`); ValueError when they are not distributions, shield or not."""

    def __init__(self, instance: Instance, max_steps: int | None = 256,
                 keep_trajectory: bool = True, shield: str | ShieldConfig | None = None):
        from mapf_gpt_core.lifelong import LifelongInstance, LifelongSimulator

        self.lifelong = isinstance(instance, LifelongInstance)
        if not (self.lifelong or isinstance(instance, Instance)):
            raise TypeError(f"expected an Instance, got {type(instance).__name__}")
        if max_steps is not None or not self.lifelong:
            max_steps = check_max_steps(max_steps)
        self.shield_config = shield_config(shield)
        n = instance.num_agents
        self.instance = instance
        if self.lifelong:
            self.sim = LifelongSimulator(instance, max_steps, keep_history=keep_trajectory)
        else:
            self.sim = Simulator(instance.grid, instance.starts, instance.goals, max_steps,
                                 keep_history=keep_trajectory)
        self.tokenizer = Tokenizer(instance.grid)
        self.tokenizer.reset(instance.starts, instance.goals)
        self.last_actions = np.full(n, -1, dtype=np.int64)
        self.actions = np.empty((max_steps, n), np.int64) if keep_trajectory else None
        self.timings = {"tokenizer_s": 0.0, "policy_s": 0.0, "simulator_s": 0.0}
        self.num_agents = n
        self.shield = make_shield(self.shield_config, instance)
        self.policy_actions = None
        if self.shield is not None:
            self.timings["shield_s"] = 0.0
            if keep_trajectory:
                self.policy_actions = np.empty((max_steps, n), np.int64)
        self._tokens = None  # this step's observation (window distances read it)
        self._tokens_step = -1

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

    @property
    def reached(self) -> np.ndarray | None:
        """Lifelong: (N,) goals reached per agent; None for a one-shot episode."""
        return self.sim.reached if self.lifelong else None

    def observe(self, out: np.ndarray | None = None) -> np.ndarray:
        t0 = time.perf_counter()
        tokens = self.tokenizer.update(self.sim.positions, self.sim.goals, self.last_actions,
                                       out=out)
        self.timings["tokenizer_s"] += time.perf_counter() - t0
        self._tokens, self._tokens_step = tokens, self.step_count
        return tokens

    def step(self, actions, probabilities=None) -> np.ndarray:
        actions = checked_actions(actions, self.num_agents)
        if probabilities is not None:
            probabilities = check_probabilities(probabilities, self.num_agents)
        executed = actions
        if self.shield is not None:
            bad = (actions < 0) | (actions > 4)
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                raise ValueError(f"actions[{i}] = {int(actions[i])} is not an action (0..4)")
            t0 = time.perf_counter()
            tokens = self._tokens if self._tokens_step == self.step_count else None
            executed = self.shield.step(self.sim.positions, actions, probabilities, tokens)
            self.timings["shield_s"] += time.perf_counter() - t0
            if self.policy_actions is not None:
                self.policy_actions[self.sim.step_count] = actions
        t0 = time.perf_counter()
        if self.actions is not None:
            self.actions[self.sim.step_count] = executed
        self.sim.step(executed)
        self.last_moves = executed  # what the simulator was given (the trajectory's actions)
        if self.lifelong and self.sim.arrived.size and self.shield is not None:
            retarget = getattr(self.shield, "retarget", None)
            if retarget is not None:
                retarget(self.sim.arrived, self.sim.goals[self.sim.arrived])
        self.last_actions = actions.copy()  # intended, not sim.executed_actions
        self.timings["simulator_s"] += time.perf_counter() - t0
        return self.sim.executed_actions

    def metrics(self) -> dict:
        return self.sim.metrics()

    def result(self) -> RolloutResult:
        sim = self.sim
        trajectory = None if sim.history is None else np.array(sim.history)
        actions = None if self.actions is None else self.actions[: sim.step_count].copy()
        chosen = (None if self.policy_actions is None
                  else self.policy_actions[: sim.step_count].copy())
        changes = sim.goal_changes() if self.lifelong else None
        return RolloutResult(sim.metrics(), trajectory, actions, dict(self.timings), chosen,
                             changes)


def warm_up(instance: Instance, shield: str | ShieldConfig | None = None) -> None:
    """Compile / load the tokenizer, simulator (and shield) kernels now, on a throwaway
    two-step episode with the same argument kinds as a real one (Numba specializes on them),
    so that the first real step does not pay seconds of start-up."""
    episode = Episode(instance, max_steps=2, keep_trajectory=True, shield=shield)
    episode.observe()
    n = instance.num_agents
    episode.step(np.zeros(n, dtype=np.int64), np.full((n, 5), 0.2, dtype=np.float32))
    episode.observe()


def drive(episode: "Episode", advance, max_steps, progress: bool = False, desc: str = "steps"):
    """Play `episode` to its end with `advance()` making each step (a planner's loop, where no
    policy is asked), with a progress bar when asked; the result, whose policy_actions are None."""
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=max_steps, unit="step", desc=desc, leave=False)
    try:
        while not episode.done:
            advance()
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    result = episode.result()
    result.policy_actions = None
    return result

