"""The planners an episode can be driven by, by name (`--planner` of `mapf-gpt run` and
`fleet`, one-shot or lifelong):

- `policy`: the MAPF-GPT policy from its observations, under the chosen collision shield
  (none / naive / cs-pibt), mapf_gpt_core.rollout;
- `pibt`: PIBT alone (Okumura et al.), the project's kernel with its goal-distance ranking and
  no model: the cs-pibt shield ranking by distance over waits. In lifelong episodes it gets
  each new goal on arrival (its distance table row is recomputed); `--shield-patience K` adds
  the stall rule (mapf_gpt_core.expert.stall);
- `search`: windowed PIBT + LNS (mapf_gpt_core.search over
  mapf_gpt_core.expert.lifelong_search.WindowedSearch).

Other layers add planners with `register(name, run)`; a planner is
`run(instance, max_steps, *, policy, shield, seed, keep_trajectory, progress) -> RolloutResult`.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from mapf_gpt_core.errors import OptionError
from mapf_gpt_core.config import option
from mapf_gpt_core.episode import Episode, RolloutResult, drive
from mapf_gpt_core.shield import ShieldConfig, shield_config

PLANNERS: dict[str, Callable[..., RolloutResult]] = {}
NEEDS_POLICY = {"policy"}


def register(name: str, run: Callable[..., RolloutResult], needs_policy: bool = False) -> None:
    PLANNERS[name] = run
    if needs_policy:
        NEEDS_POLICY.add(name)


def _policy(instance, max_steps, *, policy, shield, seed, keep_trajectory, progress):
    from mapf_gpt_core.rollout import rollout

    return rollout(instance, policy, max_steps=max_steps, keep_trajectory=keep_trajectory,
                   progress=progress, shield=shield)


def pibt_config(seed: int = 0, distances: str = "auto", patience: int = 0) -> ShieldConfig:
    return ShieldConfig("cs-pibt", shield_ranking="distance", shield_distances=distances,
                        shield_seed=seed, shield_patience=patience)


def _pibt(instance, max_steps, *, policy=None, shield=None, seed=0, keep_trajectory=True,
          progress=False):
    # PIBT is the cs-pibt shield ranking by distance: of the shield options only the stall rule's
    # patience applies
    patience = shield_config(shield).shield_patience
    episode = Episode(instance, max_steps, keep_trajectory, shield=pibt_config(seed, patience=patience))
    waits = np.zeros(episode.num_agents, dtype=np.int64)
    window = episode.shield.distances == "window"   # ranks by the observation's windows

    def advance():
        if window:
            episode.observe()
        episode.step(waits)
    return drive(episode, advance, max_steps, progress, "pibt")


def _search(instance, max_steps, **kwargs):
    from mapf_gpt_core.search import search_episode

    return search_episode(instance, max_steps, **kwargs)


register("policy", _policy, needs_policy=True)
register("pibt", _pibt)
register("search", _search)


def planner_names() -> list[str]:
    """Every registered planner."""
    return sorted(PLANNERS)


def run_planner(name: str, instance, max_steps, **kwargs) -> RolloutResult:
    planner_names()
    if name not in PLANNERS:
        raise ValueError(f"unknown planner {name!r}; choose one of {', '.join(sorted(PLANNERS))}")
    kwargs.setdefault("policy", None)
    kwargs.setdefault("shield", None)
    kwargs.setdefault("seed", 0)
    kwargs.setdefault("keep_trajectory", True)
    kwargs.setdefault("progress", False)
    return PLANNERS[name](instance, max_steps, **kwargs)


@dataclass(frozen=True)
class PlannerOptions:
    """`--planner` of `mapf-gpt run` / `fleet`."""

    planner: str = option("policy", "what chooses the moves: policy (the MAPF-GPT model, with "
                                    "--shield), pibt (PIBT alone, no model), or another "
                                    "registered planner (search: see mapf_gpt_core.planners)")

    def __post_init__(self):
        names = planner_names()
        if self.planner not in names:
            raise OptionError(f"unknown planner {self.planner!r}; choose one of {', '.join(names)}")

    @property
    def needs_policy(self) -> bool:
        return self.planner in NEEDS_POLICY
