"""The `search` planner of `mapf-gpt run --planner search` and `fleet --planner search`:
windowed PIBT + LNS (mapf_gpt_core.expert.lifelong_search.WindowedSearch, whose docstring
gives the method) driving an Episode, one-shot or lifelong, with its default settings."""
from __future__ import annotations

from mapf_gpt_core.episode import Episode


def search_episode(instance, max_steps, *, policy=None, shield=None, seed=0, keep_trajectory=True,
                   progress=False):
    from mapf_gpt_core.expert.lifelong_search import SearchConfig, WindowedSearch

    episode = Episode(instance, max_steps, keep_trajectory)
    planner = WindowedSearch(instance.grid, SearchConfig(seed=seed))
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=max_steps, unit="step", desc="search", leave=False)
    try:
        while not episode.done:
            episode.step(planner.step(episode.positions, episode.goals))
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    result = episode.result()
    result.policy_actions = None
    return result

