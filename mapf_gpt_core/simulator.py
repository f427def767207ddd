"""The grid world: POGEMA's `soft` collision system with `on_target="nothing"`, exactly.

One joint step is decided from the positions at its start (see the fixtures' README):
a wait, a move off the map or into an obstacle stays; an edge swap stays (both agents);
in a vertex conflict only the lowest-index mover may take the cell; an agent whose target
is occupied by an agent that stays also stays (chains propagate); everything else moves,
following and rotations of 3 or more included. Agents on their goals stay active.

The kernel is linear in N with no Python loop per agent: three compiled passes over the
agents (claim targets, resolve chains and cycles, move) with a cell table over the grid
(occupant, claim mark) allocated once per simulator. Occupants are updated only at the
cells movers leave and enter; claims are marked with the step number, so they expire
without being cleared. A step costs O(N), never O(H*W).

Metrics follow POGEMA's wrappers: ISR, CSR, SoC, makespan, ep_length, with the SoC quirk
of its bookkeeping (README "on_target='nothing'").
"""
from __future__ import annotations

import threading

import numpy as np
from numba import njit

from .instances import check_cells, check_distinct

# Agent states inside one step.
_UNRESOLVED, _MOVES, _STAYS, _VISITING = 0, 1, 2, 3
_NO_AGENT = -1
_UNCLAIMED = -1
_OBSTACLE = -2      # permanent claim mark of obstacle cells: one table read answers both


def _new_table(grid: np.ndarray) -> np.ndarray:
    """(H*W, 2) int32 cell table: column 0 the occupant (-1 none), column 1 the number of the
    last step that claimed the cell (-1 never, -2 obstacle). Interleaved so that one cache
    line serves both reads; claims expire by themselves when the step number changes, so they
    are never cleared."""
    table = np.empty((grid.size, 2), dtype=np.int32)
    table[:, 0] = _NO_AGENT
    table[:, 1] = _UNCLAIMED
    table[np.flatnonzero(grid), 1] = _OBSTACLE
    return table


@njit(cache=True, inline="always")
def _claim(h, w, pos, actions, target, occupant, state, table, epoch):
    """Pass 1: each agent's target cell and its current occupant; claim it for step `epoch`
    (lowest index first, so a later claimant has lost the vertex conflict). Returns -1, or the
    index of the first agent with an action outside 0..4, in which case every claim made is
    undone."""
    for i in range(pos.shape[0]):
        a = actions[i]
        r = pos[i, 0]
        c = pos[i, 1]
        if a == 1:
            r -= 1
        elif a == 2:
            r += 1
        elif a == 3:
            c -= 1
        elif a == 4:
            c += 1
        elif a != 0:
            for j in range(i):
                if target[j] >= 0:
                    table[target[j], 1] = _UNCLAIMED
            return i
        target[i] = -1
        state[i] = _STAYS
        if a == 0 or r < 0 or r >= h or c < 0 or c >= w:
            continue
        t = r * w + c
        mark = table[t, 1]
        if mark == _OBSTACLE:
            continue
        target[i] = t
        if mark != epoch:
            table[t, 1] = epoch
            occupant[i] = table[t, 0]
            state[i] = _UNRESOLVED
    return -1


@njit(cache=True, inline="always")
def _resolve(occupant, state, stack):
    """Pass 2: every claim winner moves iff its target's occupant moves (or there is none).
    Winners form chains and cycles (each cell has at most one winner); a cycle of 3 or more
    rotates, a cycle of 2 is an edge swap and stays."""
    for i in range(state.shape[0]):
        if state[i] != _UNRESOLVED:
            continue
        top = 0
        k = i
        while True:
            state[k] = _VISITING
            stack[top] = k
            top += 1
            j = occupant[k]
            if j < 0:
                result = _MOVES
                break
            s = state[j]
            if s == _MOVES or s == _STAYS:
                result = s
                break
            if s == _VISITING:
                # Only the walk's start can be re-entered (in-degree <= 1): a cycle of `top`.
                result = _STAYS if top == 2 else _MOVES
                break
            k = j
        for m in range(top):
            state[stack[m]] = result


@njit(cache=True, inline="always")
def _vacate(w, pos, state, table):
    """Pass 3a: movers leave their cells. A separate store-only loop: fusing it with pass 3b
    makes each agent's table load wait on the previous agents' stores (4-5x slower)."""
    for i in range(pos.shape[0]):
        if state[i] == _MOVES:
            table[pos[i, 0] * w + pos[i, 1], 0] = _NO_AGENT


@njit(cache=True)
def _soft_step_kernel(h, w, pos, actions, table, target, occupant, state, stack, executed, epoch):
    """One soft-collision step in place. `table[:, 0]` must hold the current occupants and no
    cell of `table[:, 1]` may be marked `epoch` yet; `epoch` must differ from every earlier
    step's. Returns -1 or the index of an agent with a bad action (then nothing changed)."""
    bad = _claim(h, w, pos, actions, target, occupant, state, table, epoch)
    if bad >= 0:
        return bad
    _resolve(occupant, state, stack)
    _vacate(w, pos, state, table)
    _occupy(w, pos, actions, target, state, table, executed)
    return -1


@njit(cache=True, inline="always")
def _occupy(w, pos, actions, target, state, table, executed):
    """Pass 3b: movers occupy their targets; executed actions (blocked -> 0)."""
    for i in range(pos.shape[0]):
        if state[i] == _MOVES:
            t = np.int64(target[i])
            table[t, 0] = i
            r = t // w
            pos[i, 0] = r
            pos[i, 1] = t - r * w
            executed[i] = actions[i]
        else:
            executed[i] = 0


@njit(cache=True)
def _step_and_account(h, w, pos, actions, table, target, occupant, state, stack, executed,
                      goals, on_goal, arrival, step_index):
    """A soft step plus POGEMA's on-goal bookkeeping, fused into the last pass.

    `arrival[i]` is POGEMA's per-agent step index k_i (-1 = unset) under the non-final rule.
    Returns (bad_agent, agents_on_goal, soc_if_final, makespan_if_final): the last two are
    what POGEMA would report if this step ended the episode."""
    bad = _claim(h, w, pos, actions, target, occupant, state, table, step_index)
    if bad >= 0:
        return bad, 0, 0, 0
    _resolve(occupant, state, stack)
    _vacate(w, pos, state, table)
    n_on = 0
    soc = 0
    makespan = 0
    # Pass 3b as in _occupy, written out here: a per-agent helper call in this loop was 5x
    # slower in measurements (numba inlining), so the loop body is spelled out.
    for i in range(pos.shape[0]):
        if state[i] == _MOVES:
            t = np.int64(target[i])
            table[t, 0] = i
            r = t // w
            pos[i, 0] = r
            pos[i, 1] = t - r * w
            executed[i] = actions[i]
        else:
            executed[i] = 0
        now = pos[i, 0] == goals[i, 0] and pos[i, 1] == goals[i, 1]
        on_goal[i] = now
        k = arrival[i]
        # Final rule: keep k if set (even if the agent just left), else this step.
        cost = (k if k >= 0 else step_index) + 1
        soc += cost
        if cost > makespan:
            makespan = cost
        # Non-final rule: set on arrival, unset when off the goal.
        if now:
            n_on += 1
            if k < 0:
                arrival[i] = step_index
        else:
            arrival[i] = -1
    return -1, n_on, soc, makespan


@njit(cache=True)
def _fill_occupants(pos, table, w):
    """Write the occupants; returns -1 or the index of an agent on an already-taken cell."""
    for i in range(pos.shape[0]):
        cell = pos[i, 0] * w + pos[i, 1]
        if table[cell, 0] != _NO_AGENT:
            return i
        table[cell, 0] = i
    return -1


def _as_grid(grid) -> np.ndarray:
    g = np.asarray(grid)
    if g.ndim != 2 or 0 in g.shape:
        raise ValueError(f"grid must be a non-empty 2-D array, got shape {g.shape}")
    return np.ascontiguousarray(g.astype(bool, copy=False))


def _as_positions(cells, what: str) -> np.ndarray:
    a = np.asarray(cells)
    if a.ndim != 2 or a.shape[1] != 2:
        raise ValueError(f"{what} must have shape (N, 2), got {a.shape}")
    if not np.issubdtype(a.dtype, np.integer):
        if a.dtype == bool or not np.all(a == np.round(a)):
            raise ValueError(f"{what} must be integer (row, col) cells, got dtype {a.dtype}")
    return np.ascontiguousarray(a, dtype=np.int64)


def _as_actions(actions, n: int) -> np.ndarray:
    a = np.asarray(actions)
    if a.ndim != 1 or a.shape[0] != n:
        raise ValueError(f"actions must be a vector of {n} entries (one per agent), got shape {a.shape}")
    if not np.issubdtype(a.dtype, np.integer):
        if a.dtype == bool or not np.all(np.isfinite(a)) or not np.all(a == np.round(a)):
            raise ValueError(f"actions must be integers 0..4, got dtype {a.dtype}")
    return np.ascontiguousarray(a, dtype=np.int64)


def _read_only(a: np.ndarray) -> np.ndarray:
    v = a.view()
    v.flags.writeable = False
    return v


class Simulator:
    """N agents on a grid under POGEMA's soft collisions and on_target="nothing".

    `positions`, `goals`, `on_goal` and `executed_actions` are read-only views of live state
    (they change with every step: copy one to keep it). Goals may repeat or be unreachable,
    as in POGEMA; starts must be distinct free cells. The episode terminates when all agents are on their goals at once and truncates when
    `step_count` reaches `max_episode_steps`; stepping after that raises ValueError. A bad
    step (wrong length, action outside 0..4) raises before anything changes."""

    def __init__(self, grid, starts, goals, max_episode_steps: int = 256, keep_history: bool = True):
        self.grid = _as_grid(grid)
        h, w = self.grid.shape
        starts = _as_positions(starts, "starts")
        goals = _as_positions(goals, "goals")
        if len(starts) == 0:
            raise ValueError("need at least one agent")
        if len(starts) != len(goals):
            raise ValueError(f"{len(starts)} starts but {len(goals)} goals")
        if int(max_episode_steps) != max_episode_steps or max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be a positive integer, got {max_episode_steps!r}")
        check_cells(self.grid, starts, "start")
        check_cells(self.grid, goals, "goal")
        n = len(starts)
        self.num_agents = n
        self.max_episode_steps = int(max_episode_steps)
        self._table = _new_table(self.grid)
        self._pos = starts.copy()
        dup = _fill_occupants(self._pos, self._table, w)
        if dup >= 0:
            check_distinct(self.grid.shape, starts, "start")  # names both agents
            raise ValueError(f"agent {dup} starts on an occupied cell")
        self._goals = goals.copy()
        self._target = np.empty(n, np.int32)
        self._occupant = np.empty(n, np.int32)
        self._state = np.empty(n, np.int8)
        self._stack = np.empty(n, np.int32)
        self._executed = np.zeros(n, np.int64)
        self._on_goal = np.all(self._pos == self._goals, axis=1)
        self._arrival = np.full(n, -1, np.int64)
        self._n_on = int(self._on_goal.sum())
        self._soc = 0
        self._makespan = 0
        self.step_count = 0
        self.terminated = False
        self.truncated = False
        self.positions = _read_only(self._pos)
        self.goals = _read_only(self._goals)
        self.on_goal = _read_only(self._on_goal)
        self.executed_actions = _read_only(self._executed)
        self.keep_history = bool(keep_history)
        if self.keep_history:
            cap = min(self.max_episode_steps + 1, 64)
            self._history = np.empty((cap, n, 2), np.int64)
            self._history[0] = self._pos
        else:
            self._history = None

    @property
    def done(self) -> bool:
        return self.terminated or self.truncated

    @property
    def history(self):
        """(step_count + 1, N, 2) positions so far (a view), or None without keep_history."""
        if self._history is None:
            return None
        return _read_only(self._history[: self.step_count + 1])

    def step(self, actions) -> None:
        """Apply one joint action (N,) of 0..4 (0 wait, 1 up, 2 down, 3 left, 4 right)."""
        if self.done:
            raise ValueError(f"the episode is over (step {self.step_count}, "
                             f"{'terminated' if self.terminated else 'truncated'}); make a new Simulator")
        acts = _as_actions(actions, self.num_agents)
        h, w = self.grid.shape
        bad, n_on, soc, makespan = _step_and_account(
            h, w, self._pos, acts, self._table, self._target, self._occupant, self._state,
            self._stack, self._executed, self._goals, self._on_goal, self._arrival, self.step_count)
        if bad >= 0:
            raise ValueError(f"agent {bad}: action {int(acts[bad])} is not one of 0..4")
        self.step_count += 1
        self._n_on, self._soc, self._makespan = int(n_on), int(soc), int(makespan)
        self.terminated = self._n_on == self.num_agents
        self.truncated = self.step_count >= self.max_episode_steps
        if self._history is not None:
            if self.step_count >= len(self._history):
                grown = np.empty((min(2 * len(self._history), self.max_episode_steps + 1),
                                  self.num_agents, 2), np.int64)
                grown[: len(self._history)] = self._history
                self._history = grown
            self._history[self.step_count] = self._pos

    def metrics(self) -> dict:
        """POGEMA's metrics: ISR, CSR, SoC, makespan, ep_length. Exact at the end of the episode;
        before it, what POGEMA would report if the episode were cut at this step."""
        return {
            "ISR": self._n_on / self.num_agents,
            "CSR": float(self._n_on == self.num_agents),
            "SoC": self._soc,
            "makespan": self._makespan,
            "ep_length": self.step_count,
        }



@njit(cache=True)
def _clear_occupants(pos, table, w):
    for i in range(pos.shape[0]):
        table[pos[i, 0] * w + pos[i, 1], 0] = _NO_AGENT


# soft_step keeps the cell table of the last grid it saw (rebuilding one costs O(H*W), a
# step only O(N)); the grid is compared by value, so mutating a grid in place is safe.
_SCRATCH_LOCK = threading.Lock()
_scratch = {"grid": None, "table": None, "epoch": 0}


def soft_step(grid, positions, actions, return_executed: bool = False):
    """One soft-collision step as a pure function: new (N, 2) positions (and, with
    `return_executed`, the executed actions, blocked moves as 0). Same kernel as Simulator."""
    g = _as_grid(grid)
    pos = _as_positions(positions, "positions").copy()
    check_cells(g, pos, "position")
    acts = _as_actions(actions, len(pos))
    h, w = g.shape
    n = len(pos)
    executed = np.zeros(n, np.int64)
    with _SCRATCH_LOCK:
        old = _scratch["grid"]
        if old is not None and old.shape == g.shape and np.array_equal(old, g):
            table = _scratch["table"]
            epoch = _scratch["epoch"] + 1
        else:
            table = _new_table(g)
            _scratch.update(grid=g.copy(), table=table)
            epoch = 0
        _scratch["epoch"] = epoch
        dup = _fill_occupants(pos, table, w)
        if dup >= 0:
            _clear_occupants(pos[:dup], table, w)
            check_distinct(g.shape, pos, "position")
        bad = _soft_step_kernel(h, w, pos, acts, table, np.empty(n, np.int32), np.empty(n, np.int32),
                                np.empty(n, np.int8), np.empty(n, np.int32), executed, epoch)
        _clear_occupants(pos, table, w)   # the kernel left the table matching `pos`
    if bad >= 0:
        raise ValueError(f"agent {bad}: action {int(acts[bad])} is not one of 0..4")
    return (pos, executed) if return_executed else pos
