"""Collision shields: turn the policy's wishes into a joint move with no vertex and no swap
conflict, every step.

- `naive`: the policy's chosen actions, except that agents that would collide wait (a move
  into an obstacle or off the map, two agents wanting one cell, two agents swapping, and
  then every agent that wanted the cell of a waiting agent, transitively).
- `cs-pibt`: CS-PIBT (Veerapaneni et al., ICAPS 2024) with LaCAM3's swap operation: PIBT
  (mapf_gpt_core.expert.pibt, the same compiled kernel the expert runs) where every agent
  ranks its five candidate cells by a score made of the policy's probabilities and the
  distance heuristic. Agents are served in PIBT's dynamic priority order (+1 per step away
  from the goal, back to the initial tie-breaker on it; ties by index); an agent that wants
  an occupied cell makes the occupant inherit its priority and move first, and tries its
  next candidate when that fails; waiting is always a candidate.

Rankings of cs-pibt (the key is sorted ascending; "PIBT's key" is the distance to the goal
after the move, +0.5 when someone stands there now, plus a random tie-break below 0.5):

- `blend` (default): PIBT's key - weight * p(move). The weight was chosen on our own draw of
  maze:21x21 instances (benchmarks/results/shield.md, never the benchmark maps).
- `policy`: -p(move) alone (the paper's CS-PIBT; distances only decide swaps).
- `distance`: PIBT's key alone: the expert's PIBT, whatever the policy says.

Orders: `greedy` ranks by p itself; `sampled` puts the policy's own (sampled) action first
and orders the rest by sampling without replacement from p (Gumbel top-k, seeded), so with
the `policy` ranking an agent that meets nobody does what the policy sampled. With `blend`,
`sampled` replaces p by the one-hot of the chosen action.

Distances: `table` holds each agent's full goal-distance field (4 * N * H * W bytes, made
once per episode), the expert's own; `window` reads the 11 x 11 cost-to-go window the
policy already sees in its tokens (no tables, linear memory), where the swap check looks at
most 5 cells down a corridor; `auto` takes `table` while it fits TABLE_BUDGET_BYTES.

Errors: OptionError (a ValueError) for a shield, ranking or order that does not exist
(naming the choices); ValueError for probabilities that are not distributions
(`check_probabilities`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from mapf_gpt_core import NUM_ACTIONS
from mapf_gpt_core.config import option
from mapf_gpt_core.costtogo import TOKEN_UNDEFINED, TOKEN_ZERO, VALUE_LIMIT, WINDOW_RADIUS, WINDOW_SIDE
from mapf_gpt_core.errors import OptionError
from mapf_gpt_core.expert.grid import build_neighbors, goal_distance_table, to_cells
from mapf_gpt_core.expert.pibt import (UNREACHABLE, initial_priorities, make_rng, ranked_config,
                                       update_priorities)
from mapf_gpt_core.expert.stall import StallRule, check_patience
from mapf_gpt_core.numba_cache import drop_stale

SHIELDS = ("none", "naive", "cs-pibt")
RANKINGS = ("blend", "policy", "distance")
ORDERS = ("greedy", "sampled")
DISTANCES = ("auto", "table", "window")
# the blend's weight and order, chosen on our own selection draw (bench_shield.py select)
DEFAULT_WEIGHT = 1.0
DEFAULT_ORDER = "greedy"
TABLE_BUDGET_BYTES = 256 * 2**20
PROBABILITY_TOLERANCE = 1e-3  # |sum - 1| a row may have (float32 softmax, ROS float32 fields)

drop_stale("shield")  # this module compiles pibt.py's kernels into its own


def _choice(value, choices, what):
    if value not in choices:
        raise OptionError(f"unknown {what} {value!r}; choose one of {', '.join(choices)}")
    return value


@dataclass(frozen=True)
class ShieldConfig:
    """Which shield and how it ranks: `mapf-gpt run/evaluate --shield ...` and the simulator
    node's parameters take these fields."""

    shield: str = option("none", "collision shield over the policy's choices: none (POGEMA's "
                                 "soft collisions, the paper's setting), naive (colliding agents "
                                 "wait) or cs-pibt (PIBT over the policy's probabilities)")
    shield_ranking: str = option("blend", "how cs-pibt ranks an agent's moves: blend (distance "
                                          "- weight * p), policy (p alone) or distance (PIBT's)")
    shield_weight: float = option(DEFAULT_WEIGHT, "weight of p(move) in the blend ranking")
    shield_order: str = option(DEFAULT_ORDER, "greedy (rank by p) or sampled (the policy's "
                                              "own choice first, the rest sampled from p)")
    shield_distances: str = option("auto", "distances cs-pibt ranks and swaps by: table (full "
                                           "goal-distance fields), window (the policy's 11x11 "
                                           "window) or auto (table while it fits 256 MiB)")
    shield_seed: int = option(0, "seed of cs-pibt's tie-breaks and sampled orders")
    shield_patience: int = option(0, "cs-pibt: an agent that has not come closer to its goal "
                                     "for this many steps draws a fresh random priority below "
                                     "every agent still on its way (breaks PIBT's livelocks in "
                                     "dead ends); 0: PIBT's priorities alone; needs table distances")

    def __post_init__(self):
        _choice(self.shield, SHIELDS, "shield")
        _choice(self.shield_ranking, RANKINGS, "shield ranking")
        _choice(self.shield_order, ORDERS, "shield order")
        _choice(self.shield_distances, DISTANCES, "shield distances")
        if not np.isfinite(self.shield_weight) or self.shield_weight < 0:
            raise OptionError(f"shield weight must be a finite number >= 0, got "
                              f"{self.shield_weight!r}")
        check_patience(self.shield_patience, "shield patience", OptionError)

    def describe(self) -> str:
        """One line that names the shield and the ranking it uses."""
        if self.shield != "cs-pibt":
            return self.shield
        rank = self.shield_ranking
        if rank == "blend":
            rank = f"blend, weight {self.shield_weight:g}"
        order = "" if rank == "distance" else f", {self.shield_order} order"
        patience = f", patience {self.shield_patience}" if self.shield_patience else ""
        return f"cs-pibt ({rank}{order}, {self.shield_distances} distances{patience})"


def shield_config(value) -> ShieldConfig:
    """None, a shield name or a ShieldConfig -> ShieldConfig (ValueError for unknown names)."""
    if value is None:
        return ShieldConfig()
    if isinstance(value, ShieldConfig):
        return value
    if isinstance(value, str):
        return ShieldConfig(shield=value)
    raise TypeError(f"a shield is a name or a ShieldConfig, got {type(value).__name__}")


# ------------------------------------------------------------------------- probabilities

def check_probabilities(probabilities, num_agents: int) -> np.ndarray:
    """(num_agents, 5) float64 copy of `probabilities`, or a ValueError that says what is
    wrong (shape, NaN / infinite, negative, rows that do not sum to 1) and for which agent.
    The simulator node calls it on each message and counts a ValueError as a rejection."""
    p = np.asarray(probabilities)
    if p.shape != (num_agents, NUM_ACTIONS):
        raise ValueError(f"probabilities must have shape ({num_agents}, {NUM_ACTIONS}), got "
                         f"{p.shape}")
    if not (np.issubdtype(p.dtype, np.floating) or np.issubdtype(p.dtype, np.integer)):
        raise ValueError(f"probabilities must be numbers, got dtype {p.dtype}")
    p = p.astype(np.float64)
    bad = ~np.isfinite(p).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"agent {i}: probabilities {p[i].tolist()} are not all finite")
    bad = (p < 0).any(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"agent {i}: probabilities {p[i].tolist()} have a negative entry")
    bad = np.abs(p.sum(axis=1) - 1.0) > PROBABILITY_TOLERANCE
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"agent {i}: probabilities {p[i].tolist()} sum to {p[i].sum():.6g}, "
                         "not 1")
    return p


def one_hot(actions) -> np.ndarray:
    """(N,) actions -> (N, 5) float64 distributions: what a policy that gives no
    probabilities is taken to mean (certain of its choice)."""
    a = np.asarray(actions, dtype=np.int64)
    out = np.zeros((a.shape[0], NUM_ACTIONS), dtype=np.float64)
    out[np.arange(a.shape[0]), a] = 1.0
    return out


def _window_table() -> np.ndarray:
    """token -> relative distance (UNREACHABLE where the token holds none)."""
    table = np.full(256, UNREACHABLE, dtype=np.int32)
    values = np.arange(-VALUE_LIMIT, VALUE_LIMIT + 1)
    table[values + TOKEN_ZERO] = values
    table[TOKEN_UNDEFINED] = UNREACHABLE
    return table


_WINDOW_VALUES = _window_table()


def windows_from_tokens(tokens) -> np.ndarray:
    """(N, 256) observations -> (N, 121) int32 distances relative to each agent's own, read
    from the cost-to-go window (UNREACHABLE where the token holds none: obstacles, off the map,
    other components, or more than 20 away from the agent's own value)."""
    return _WINDOW_VALUES[np.asarray(tokens)[:, :WINDOW_SIDE * WINDOW_SIDE]]


def ranking_bias(config: ShieldConfig, actions, probabilities, rng: np.random.Generator):
    """(bias (N, 5) or (0, 5), dist_weight) that make PIBT's candidate keys the configured
    ranking's (module docstring); probabilities None = the one-hot of `actions`; `rng` draws
    the sampled order's Gumbel noise."""
    if config.shield_ranking == "distance":
        return np.zeros((0, NUM_ACTIONS), dtype=np.float64), 1.0
    actions = np.asarray(actions, dtype=np.int64)
    p = one_hot(actions) if probabilities is None else probabilities
    if config.shield_order == "sampled":
        if config.shield_ranking == "blend":
            p = one_hot(actions)
        else:
            with np.errstate(divide="ignore"):
                score = np.log(p) + rng.gumbel(size=p.shape)
            score[np.arange(len(actions)), actions] = np.inf
            return np.ascontiguousarray(-score), 0.0
    if config.shield_ranking == "policy":
        return np.ascontiguousarray(-p, dtype=np.float64), 0.0
    return np.ascontiguousarray(-config.shield_weight * p, dtype=np.float64), 1.0


# ------------------------------------------------------------------------- kernels

@njit(cache=True)
def _naive_step(nbr, q, actions, occ, claims, claimant, stack, out):
    """out = actions with every agent that would collide set to wait (module docstring).
    occ / claims / claimant are cell tables, all -1 / 0 on entry and again on return."""
    n = q.shape[0]
    target = np.empty(n, dtype=np.int64)
    for i in range(n):
        occ[q[i]] = i
        a = actions[i]
        target[i] = q[i]
        if a != 0:
            u = nbr[q[i], a - 1]
            if u >= 0:
                target[i] = u
                claims[u] += 1
                claimant[u] = i
    sp = 0
    for i in range(n):
        t = target[i]
        out[i] = actions[i]
        waits = t == q[i]
        if not waits:
            j = occ[t]
            waits = claims[t] > 1 or (j != -1 and target[j] == q[i])
        if waits:
            out[i] = 0
            stack[sp] = i
            sp += 1
    # whoever wanted the cell of an agent that waits must wait too
    while sp > 0:
        sp -= 1
        k = stack[sp]
        c = q[k]
        if claims[c] == 1:
            m = claimant[c]
            if out[m] != 0:
                out[m] = 0
                stack[sp] = m
                sp += 1
    for i in range(n):
        occ[q[i]] = -1
        if target[i] != q[i]:
            claims[target[i]] = 0
            claimant[target[i]] = -1


@njit(cache=True)
def _cs_pibt_step(q_from, goals, prio, nbr, dist, view, bias, dist_weight, width, occ_now,
                  occ_next, cand, ncand, ci, stack, swap_with, rng, out):
    """One PIBT step in priority order with the ranking bias; writes the actions into out and
    advances the priorities. occ_now / occ_next are -1 cell tables on entry and on return."""
    n = q_from.shape[0]
    q_to = np.full(n, -1, dtype=np.int32)
    order = np.argsort(-prio, kind="mergesort")
    for i in range(n):
        occ_now[q_from[i]] = i
    ranked_config(q_from, q_to, order, nbr, dist, view, bias, dist_weight, goals, occ_now,
                  occ_next, cand, ncand, ci, stack, swap_with, True, rng)
    for i in range(n):
        occ_now[q_from[i]] = -1
    nxt = np.empty(n, dtype=np.float64)
    update_priorities(prio, q_to, goals, nxt)
    prio[:] = nxt
    for i in range(n):
        d = q_to[i] - q_from[i]
        if d == 0:
            out[i] = 0
        elif d == -width:
            out[i] = 1
        elif d == width:
            out[i] = 2
        elif d == -1:
            out[i] = 3
        else:
            out[i] = 4


# ------------------------------------------------------------------------- shields

class NaiveShield:
    """`NaiveShield(grid)`; `.step(positions, actions) -> (N,) int64`: colliding agents wait."""

    config = ShieldConfig(shield="naive")

    def __init__(self, grid: np.ndarray):
        grid = np.asarray(grid, dtype=bool)
        self.width = grid.shape[1]
        self.nbr = build_neighbors(grid)
        cells = grid.size
        self._occ = np.full(cells, -1, dtype=np.int32)
        self._claims = np.zeros(cells, dtype=np.int32)
        self._claimant = np.full(cells, -1, dtype=np.int64)

    def step(self, positions, actions, probabilities=None, tokens=None) -> np.ndarray:
        q = to_cells(positions, self.width)
        actions = np.asarray(actions, dtype=np.int64)
        out = np.empty(q.shape[0], dtype=np.int64)
        _naive_step(self.nbr, q, actions, self._occ, self._claims, self._claimant,
                    np.empty(q.shape[0], dtype=np.int64), out)
        return out


class CSPIBTShield:
    """`CSPIBTShield(grid, starts, goals, config)`; `.step(positions, actions, probabilities=None,
    tokens=None) -> (N,) int64` executes PIBT's next configuration as actions. `probabilities`
    (N, 5) defaults to the one-hot of `actions`; `tokens` (this step's observations) are needed
    with window distances. One object per episode: it keeps PIBT's priorities and random
    stream, so the same seed and inputs give the same joint moves."""

    def __init__(self, grid: np.ndarray, starts, goals, config: ShieldConfig | None = None):
        config = config or ShieldConfig(shield="cs-pibt")
        grid = np.asarray(grid, dtype=bool)
        self.config = config
        h, w = grid.shape
        self.width = w
        self.grid = grid
        self.nbr = build_neighbors(grid)
        self.goals = to_cells(goals, w)
        n = self.goals.shape[0]
        mode = config.shield_distances
        if mode == "auto":
            mode = "table" if 4 * n * h * w <= TABLE_BUDGET_BYTES else "window"
        self.distances = mode
        if config.shield_patience and mode == "window":
            why = ("window distances have none" if config.shield_distances == "window" else
                   f"they would take {4 * n * h * w / 2**20:.0f} MiB here, more than the "
                   f"{TABLE_BUDGET_BYTES // 2**20} MiB budget")
            raise OptionError(f"shield patience measures progress on the goal-distance tables and "
                              f"{why}; use table distances or patience 0")
        start_cells = to_cells(starts, w)
        self.priorities = np.empty(n, dtype=np.float64)
        if mode == "table":
            self.dist = goal_distance_table(grid, goals)
            self.view = np.zeros((0, 2), dtype=np.int64)
            initial_priorities(start_cells, self.dist, self.priorities)
        else:
            self.dist = None
            self.view = np.empty((n + 1, 2), dtype=np.int64)
            self.view[n] = (w, WINDOW_SIDE)
            # PIBT's tie-breaker from the start distance; Manhattan here (no tables)
            s = np.asarray(starts, dtype=np.int64)
            g = np.asarray(goals, dtype=np.int64)
            manhattan = np.abs(s - g).sum(axis=1)
            self.priorities[:] = manhattan / (manhattan.max(initial=0) + 1.0)
        self.rng = make_rng(config.shield_seed)
        self._gumbel = np.random.default_rng(config.shield_seed)
        self._occ_now = np.full(h * w, -1, dtype=np.int32)
        self._occ_next = np.full(h * w, -1, dtype=np.int32)
        self._cand = np.empty((n, 5), dtype=np.int32)
        self._ncand = np.zeros(n, dtype=np.int32)
        self._ci = np.zeros(n, dtype=np.int32)
        self._stack = np.empty(n + 1, dtype=np.int32)
        self._swap_with = np.full(n, -1, dtype=np.int32)
        self._stall = (StallRule(n, config.shield_patience, config.shield_seed)
                       if config.shield_patience else None)
        self._move = np.array([0, -w, w, -1, 1], dtype=np.int64)  # cell offset of each action

    def step(self, positions, actions, probabilities=None, tokens=None) -> np.ndarray:
        n = self.goals.shape[0]
        q = to_cells(positions, self.width)
        actions = np.asarray(actions, dtype=np.int64)
        if q.shape[0] != n or actions.shape != (n,):
            raise ValueError(f"the shield was made for {n} agents, got positions "
                             f"{np.shape(positions)} and actions {actions.shape}")
        if probabilities is not None:
            probabilities = check_probabilities(probabilities, n)
        if self.distances == "table":
            dist = self.dist
        else:
            if tokens is None:
                raise ValueError("window distances need this step's observation tokens")
            dist = windows_from_tokens(tokens)
            self.view[:n] = np.asarray(positions, dtype=np.int64) - WINDOW_RADIUS
        bias, dist_weight = ranking_bias(self.config, actions, probabilities, self._gumbel)
        out = np.empty(n, dtype=np.int64)
        _cs_pibt_step(q, self.goals, self.priorities, self.nbr, dist, self.view,
                      bias, dist_weight, self.width,
                      self._occ_now, self._occ_next, self._cand, self._ncand, self._ci,
                      self._stack, self._swap_with, self.rng, out)
        if self._stall is not None:  # the stall rule (mapf_gpt_core.expert.stall), after the move
            self._stall.apply(self.dist[np.arange(n), q + self._move[out]], self.priorities)
        return out


    def retarget(self, agents, goals) -> None:
        """New goals (k, 2) for `agents` (k,) in a lifelong episode: PIBT's goal cells and,
        with table distances, those agents' distance rows (one BFS per new goal)."""
        agents = np.asarray(agents, dtype=np.int64)
        goals = np.asarray(goals, dtype=np.int64).reshape(-1, 2)
        self.goals[agents] = to_cells(goals, self.width)
        if self.distances == "table":
            self.dist[agents] = goal_distance_table(self.grid, goals)
        if self._stall is not None:
            self._stall.reset(agents)


def make_shield(config, instance):
    """The shield object for one episode of `instance`, or None for `none`."""
    config = shield_config(config)
    if config.shield == "none":
        return None
    if config.shield == "naive":
        return NaiveShield(instance.grid)
    return CSPIBTShield(instance.grid, instance.starts, instance.goals, config)


__all__ = ["SHIELDS", "RANKINGS", "ORDERS", "DISTANCES", "DEFAULT_WEIGHT", "DEFAULT_ORDER",
           "ShieldConfig",
           "shield_config", "check_probabilities", "one_hot", "windows_from_tokens", "ranking_bias",
           "NaiveShield", "CSPIBTShield", "make_shield"]
