"""MAPF-GPT observation tokenizer: 256 tokens from a vocabulary of 67 per agent.

Layout (identical to the reference ObservationGenerator, see shared/fixtures/README.md):

- 0..120: 11x11 cost-to-go window around the agent, row-major (see costtogo.py);
- 121..250: 13 agent blocks of 10 tokens, [dr, dc, goal_dr, goal_dc, h1..h5, next]: the agents
  inside the 11x11 square around the observer, ordered by Manhattan distance then by index
  (the observer first); dr/dc relative to the observer, goal relative to the observer's cell
  and clamped to [-20, 20] per axis, the last 5 action letters (oldest first) and the
  neighbour's own greedy bits; unused blocks are padding (66);
- 251..255: always padding.

Positions and goals are unpadded (row, col). Off-map cells behave as the reference's
padding: they are never reachable (token 41) and never hold an agent.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

from .costtogo import WINDOW_CELLS, WINDOW_RADIUS, CostToGo

VOCAB_SIZE = 67
NUM_TOKENS = 256
NUM_NEIGHBOURS = 13
BLOCK = 10
HISTORY = 5
AGENTS_RADIUS = 5
GOAL_LIMIT = 20
TOKEN_NO_ACTION = 44  # 'n'; actions 0..4 are 45..49 (w u d l r)
TOKEN_BITS = 50  # + 4-bit greedy mask
TOKEN_PAD = 66
_FIRST_BLOCK = WINDOW_CELLS  # 121

_ACTION_LETTERS = "nwudlr"


def _square_offsets_by_manhattan(radius: int):
    """Offsets of the Chebyshev square, sorted by Manhattan distance; group starts per distance."""
    offs = [(dr, dc) for dr in range(-radius, radius + 1) for dc in range(-radius, radius + 1)]
    offs.sort(key=lambda o: abs(o[0]) + abs(o[1]))
    arr = np.array(offs, dtype=np.int64)
    dist = np.abs(arr).sum(axis=1)
    starts = np.searchsorted(dist, np.arange(2 * radius + 2)).astype(np.int64)
    return arr, starts


_OFFSETS, _GROUP_STARTS = _square_offsets_by_manhattan(AGENTS_RADIUS)


@njit(cache=True)
def _place_agents(free, occupancy, positions):
    """Validate positions and write agent indices into the occupancy grid (-1 = empty).
    Returns -1 on success, else the index of the first bad agent; the kind of error in kind[0]."""
    h, w = free.shape
    n = positions.shape[0]
    for i in range(n):
        r, c = positions[i, 0], positions[i, 1]
        if r < 0 or r >= h or c < 0 or c >= w:
            _clear_agents(occupancy, positions[:i])
            return i, 0
        if not free[r, c]:
            _clear_agents(occupancy, positions[:i])
            return i, 1
        if occupancy[r, c] >= 0:
            _clear_agents(occupancy, positions[:i])
            return i, 2
        occupancy[r, c] = i
    return -1, 0


@njit(cache=True)
def _clear_agents(occupancy, positions):
    h, w = occupancy.shape
    for i in range(positions.shape[0]):
        r, c = positions[i, 0], positions[i, 1]
        if 0 <= r < h and 0 <= c < w:
            occupancy[r, c] = -1


@njit(cache=True, inline="always")
def _clamp(v, lim):
    if v > lim:
        return lim
    if v < -lim:
        return -lim
    return v


@njit(cache=True, parallel=True)
def _fill_agent_blocks(occupancy, positions, goals, history, bits, offsets, group_starts, out):
    h, w = occupancy.shape
    n = positions.shape[0]
    for i in prange(n):
        r, c = positions[i, 0], positions[i, 1]
        found = np.empty(NUM_NEIGHBOURS, dtype=np.int64)
        group = np.empty(offsets.shape[0], dtype=np.int64)
        count = 0
        for d in range(group_starts.shape[0] - 1):
            if count >= NUM_NEIGHBOURS:
                break
            g = 0
            for k in range(group_starts[d], group_starts[d + 1]):
                rr = r + offsets[k, 0]
                cc = c + offsets[k, 1]
                if 0 <= rr < h and 0 <= cc < w:
                    j = occupancy[rr, cc]
                    if j >= 0:
                        # insertion keeps the group sorted by agent index
                        p = g
                        while p > 0 and group[p - 1] > j:
                            group[p] = group[p - 1]
                            p -= 1
                        group[p] = j
                        g += 1
            p = 0
            while p < g and count < NUM_NEIGHBOURS:
                found[count] = group[p]
                count += 1
                p += 1
        for b in range(NUM_NEIGHBOURS):
            base = _FIRST_BLOCK + BLOCK * b
            if b < count:
                j = found[b]
                out[i, base + 0] = positions[j, 0] - r + GOAL_LIMIT
                out[i, base + 1] = positions[j, 1] - c + GOAL_LIMIT
                out[i, base + 2] = _clamp(goals[j, 0] - r, GOAL_LIMIT) + GOAL_LIMIT
                out[i, base + 3] = _clamp(goals[j, 1] - c, GOAL_LIMIT) + GOAL_LIMIT
                for t in range(HISTORY):
                    out[i, base + 4 + t] = history[j, t]
                out[i, base + 9] = TOKEN_BITS + bits[j]
            else:
                for t in range(BLOCK):
                    out[i, base + t] = TOKEN_PAD
        for t in range(_FIRST_BLOCK + BLOCK * NUM_NEIGHBOURS, NUM_TOKENS):
            out[i, t] = TOKEN_PAD


def _as_cells(name: str, values, n: int | None) -> np.ndarray:
    arr = np.asarray(values)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name} must have shape (N, 2), got {arr.shape}")
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        if not np.all(np.equal(np.mod(arr, 1), 0)):
            raise ValueError(f"{name} must be integer (row, col) cells")
    if n is not None and arr.shape[0] != n:
        raise ValueError(f"{name} has {arr.shape[0]} rows but there are {n} agents")
    return np.ascontiguousarray(arr, dtype=np.int64)


class Tokenizer:
    """MAPF-GPT observations for all agents of one grid ((H, W) bool, True = obstacle).

    Call reset(positions, goals) once, then update(positions, goals, actions) every step;
    actions are the last intended actions (-1 = none, e.g. all -1 right after reset).
    """

    def __init__(self, grid: np.ndarray, memory_budget_bytes: int | None = None):
        grid = np.asarray(grid)
        if grid.ndim != 2 or grid.shape[0] < 1 or grid.shape[1] < 1:
            raise ValueError(f"grid must be a non-empty 2-D array, got shape {grid.shape}")
        self.grid = np.ascontiguousarray(grid, dtype=bool)
        self._free = ~self.grid
        self._occupancy = np.full(self.grid.shape, -1, dtype=np.int32)
        self._costtogo = CostToGo(self.grid, memory_budget_bytes)
        self.num_agents = 0
        self._history = np.empty((0, HISTORY), dtype=np.uint8)
        self._goals = None
        self._bits = np.empty(0, dtype=np.uint8)

    # -- validation ------------------------------------------------------------------------
    def _check_cells(self, name: str, cells: np.ndarray) -> None:
        h, w = self.grid.shape
        off = (cells[:, 0] < 0) | (cells[:, 0] >= h) | (cells[:, 1] < 0) | (cells[:, 1] >= w)
        if off.any():
            i = int(np.flatnonzero(off)[0])
            raise ValueError(f"{name}[{i}] = {tuple(cells[i])} is off the {h}x{w} map")
        blocked = self.grid[cells[:, 0], cells[:, 1]]
        if blocked.any():
            i = int(np.flatnonzero(blocked)[0])
            raise ValueError(f"{name}[{i}] = {tuple(cells[i])} is on an obstacle")

    def reset(self, positions, goals) -> None:
        """Start an episode: history set to 'no action' for every agent."""
        positions = _as_cells("positions", positions, None)
        goals = _as_cells("goals", goals, positions.shape[0])
        self._check_cells("positions", positions)
        self._check_cells("goals", goals)
        self.num_agents = positions.shape[0]
        self._history = np.full((self.num_agents, HISTORY), TOKEN_NO_ACTION, dtype=np.uint8)
        self._goals = goals
        self._bits = np.zeros(self.num_agents, dtype=np.uint8)
        self._costtogo.reset(self.num_agents)

    def update(self, positions, goals, actions, out: np.ndarray | None = None) -> np.ndarray:
        """Record this step's actions and return the (N, 256) uint8 observations."""
        if self._goals is None:
            raise ValueError("update() called before reset()")
        n = self.num_agents
        positions = _as_cells("positions", positions, n)
        goals = _as_cells("goals", goals, n)
        actions = np.asarray(actions)
        if actions.shape != (n,):
            raise ValueError(f"actions must have shape ({n},), got {actions.shape}")
        if n and not np.issubdtype(actions.dtype, np.integer):
            raise ValueError(f"actions must be integers, got dtype {actions.dtype}")
        bad = (actions < -1) | (actions > 4)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(f"actions[{i}] = {int(actions[i])} is not an action code (-1..4)")
        self._check_cells("goals", goals)
        bad_i, kind = _place_agents(self._free, self._occupancy, positions)
        if bad_i >= 0:
            what = ("is off the map", "is on an obstacle", "is shared with another agent")[kind]
            raise ValueError(f"positions[{bad_i}] = {tuple(positions[bad_i])} {what}")
        try:
            if out is None:
                out = np.empty((n, NUM_TOKENS), dtype=np.uint8)
            elif out.shape != (n, NUM_TOKENS) or out.dtype != np.uint8:
                raise ValueError(f"out must be a ({n}, {NUM_TOKENS}) uint8 array")
            self._history[:, :-1] = self._history[:, 1:]
            self._history[:, -1] = (actions + (TOKEN_NO_ACTION + 1)).astype(np.uint8)
            self._goals = goals
            self._costtogo.fill(positions, goals, out, self._bits)
            _fill_agent_blocks(self._occupancy, positions, goals, self._history, self._bits,
                               _OFFSETS, _GROUP_STARTS, out)
        finally:
            _clear_agents(self._occupancy, positions)
        return out


def decode(tokens_row) -> dict:
    """Readable form of one observation: cost-to-go values (11x11 ints, -80/-40/40 as in the
    reference vocabulary) and the agent blocks."""
    row = np.asarray(tokens_row)
    if row.shape != (NUM_TOKENS,):
        raise ValueError(f"an observation has {NUM_TOKENS} tokens, got shape {row.shape}")
    if row.min() < 0 or row.max() >= VOCAB_SIZE:
        raise ValueError(f"tokens must lie in 0..{VOCAB_SIZE - 1}")
    row = row.astype(np.int64)

    def value(t: int):
        if t <= 40:
            return t - 20
        if t in (41, 42, 43):
            return {41: -80, 42: -40, 43: 40}[t]
        raise ValueError(f"token {t} is not a value token")

    window = np.array([value(int(t)) for t in row[:WINDOW_CELLS]]).reshape(
        2 * WINDOW_RADIUS + 1, 2 * WINDOW_RADIUS + 1)
    agents = []
    for b in range(NUM_NEIGHBOURS):
        blk = row[_FIRST_BLOCK + BLOCK * b:_FIRST_BLOCK + BLOCK * (b + 1)]
        if np.all(blk == TOKEN_PAD):
            continue
        hist = "".join(_ACTION_LETTERS[int(t) - TOKEN_NO_ACTION] for t in blk[4:9])
        bits = int(blk[9]) - TOKEN_BITS
        agents.append({
            "dr": value(int(blk[0])), "dc": value(int(blk[1])),
            "goal_dr": value(int(blk[2])), "goal_dc": value(int(blk[3])),
            "history": hist,
            "next": {"up": bool(bits & 8), "down": bool(bits & 4),
                     "left": bool(bits & 2), "right": bool(bits & 1)},
        })
    return {"cost_to_go": window, "agents": agents}
