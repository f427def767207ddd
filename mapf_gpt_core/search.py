"""The `search` planner of `mapf-gpt run --planner search` and `fleet --planner search`:
windowed PIBT + LNS (mapf_gpt_core.expert.lifelong_search.WindowedSearch, whose docstring
gives the method) driving an Episode, one-shot or lifelong, with its default settings."""
from __future__ import annotations

from mapf_gpt_core.episode import Episode, drive


def search_episode(instance, max_steps, *, policy=None, shield=None, seed=0, keep_trajectory=True,
                   progress=False):
    from mapf_gpt_core.expert.lifelong_search import SearchConfig, WindowedSearch

    episode = Episode(instance, max_steps, keep_trajectory)
    planner = WindowedSearch(instance.grid, SearchConfig(seed=seed))
    return drive(episode, lambda: episode.step(planner.step(episode.positions, episode.goals)),
                 max_steps, progress, "search")
