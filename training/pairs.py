"""Cleaning one shard's rows: duplicate pairs removed, at-goal waits capped."""
from __future__ import annotations

import numpy as np


def dedupe_pairs(tokens: np.ndarray, actions: np.ndarray, key: str = "pair") -> tuple[np.ndarray, np.ndarray, int]:
    """Drop repeated rows, keeping first occurrences in order.

    key="pair" compares (observation, action); key="observation" compares the 256 tokens only
    (MAPF-GPT's reference keeps the first action seen for an observation).
    Returns (tokens, actions, number_removed)."""
    if len(tokens) == 0:
        return tokens, actions, 0
    if key == "pair":
        rows = np.concatenate([tokens, actions[:, None]], axis=1)
    elif key == "observation":
        rows = tokens
    else:
        raise ValueError(f"dedupe key must be 'pair' or 'observation', got {key!r}")
    rows = np.ascontiguousarray(rows)
    view = rows.view(np.dtype((np.void, rows.shape[1])))[:, 0]
    _, first = np.unique(view, return_index=True)
    first.sort()
    return tokens[first], actions[first], len(tokens) - len(first)


# Observer block of the tokens: [dr, dc, goal_dr, goal_dc, ...] at 121..; value = token - 20.
_OWN_GOAL_DR, _OWN_GOAL_DC, _ZERO = 123, 124, 20


def on_goal_mask(tokens: np.ndarray) -> np.ndarray:
    """Rows whose observer stands on its goal (its relative goal is (0, 0))."""
    return (tokens[:, _OWN_GOAL_DR] == _ZERO) & (tokens[:, _OWN_GOAL_DC] == _ZERO)


def balance_waits(tokens: np.ndarray, actions: np.ndarray, max_fraction: float, seed) -> tuple[np.ndarray, np.ndarray, int]:
    """Drop random 'wait on my goal' rows until waits are at most `max_fraction` of the rows.

    Expert plans end with most agents parked on their goals, so about half of all raw pairs
    are waits; MAPF-GPT's reference likewise caps waits at 1/5 of a file by discarding
    at-goal waits. Waits away from the goal (yielding to others) are always kept.
    Returns (tokens, actions, number_dropped); the order of kept rows is unchanged."""
    if max_fraction >= 1.0 or len(actions) == 0:
        return tokens, actions, 0
    waits = actions == 0
    parked = np.flatnonzero(waits & on_goal_mask(tokens))
    n, w = len(actions), int(waits.sum())
    # dropping k parked rows: (w - k) / (n - k) <= f  <=>  k >= (w - f n) / (1 - f)
    need = int(np.ceil((w - max_fraction * n) / (1.0 - max_fraction))) if w > max_fraction * n else 0
    k = min(max(need, 0), len(parked))
    if k == 0:
        return tokens, actions, 0
    drop = np.random.default_rng(seed).choice(parked, size=k, replace=False)
    keep = np.ones(n, bool)
    keep[drop] = False
    return tokens[keep], actions[keep], k

