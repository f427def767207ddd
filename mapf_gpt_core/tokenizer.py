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

from .constants import NUM_TOKENS, VOCAB_SIZE  # noqa: F401  (re-exported: tokenizer.NUM_TOKENS)
from .costtogo import PARALLEL_MIN_AGENTS, WINDOW_RADIUS, CostToGo
from .costtogo_values import WINDOW_CELLS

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


# Occupancy is kept twice: agent index per cell, and a bit per cell (rows of uint64 words,
# shifted by _BIT_PAD columns so that the 11 columns of a square never start off the row).
_BIT_PAD = 8


def _bitmap_shape(h: int, w: int):
    return h, (w + 2 * _BIT_PAD + 63) // 64 + 1


@njit(cache=True)
def _place_agents(occupancy, bitmap, positions, order):
    """Mark agents in the occupancy grid (value = rank in `order`, -1 = empty) and bitmap.
    Positions are already known to be free map cells. Returns the first agent found on a cell
    that is already taken, or -1."""
    for k in range(order.shape[0]):
        i = order[k]
        r, c = positions[i, 0], positions[i, 1]
        if occupancy[r, c] >= 0:
            _clear_agents(occupancy, bitmap, positions, order[:k])
            return i
        occupancy[r, c] = k
        p = c + _BIT_PAD
        bitmap[r, p >> 6] |= np.uint64(1) << np.uint64(p & 63)
    return -1


@njit(cache=True)
def _clear_agents(occupancy, bitmap, positions, agents):
    for k in range(agents.shape[0]):
        r, c = positions[agents[k], 0], positions[agents[k], 1]
        occupancy[r, c] = -1
        p = c + _BIT_PAD
        bitmap[r, p >> 6] &= ~(np.uint64(1) << np.uint64(p & 63))


@njit(cache=True, inline="always")
def _clamp(v, lim):
    if v > lim:
        return lim
    if v < -lim:
        return -lim
    return v


@njit(cache=True)
def _row_order(positions, h):
    """Agents sorted by row (counting sort): consecutive agents then share cache lines."""
    n = positions.shape[0]
    start = np.zeros(h + 1, dtype=np.int64)
    for i in range(n):
        start[positions[i, 0] + 1] += 1
    for r in range(h):
        start[r + 1] += start[r]
    order = np.empty(n, dtype=np.int64)
    for i in range(n):
        r = positions[i, 0]
        order[start[r]] = i
        start[r] += 1
    return order


_CHUNK = 512


@njit(cache=True, inline="always")
def _square_bits(bitmap, r, c):
    """11-bit mask of occupied columns c-5..c+5 in row r (bit k = column c-5+k)."""
    p = c - AGENTS_RADIUS + _BIT_PAD
    word, off = p >> 6, np.uint64(p & 63)
    bits = bitmap[r, word] >> off
    if off > 0:
        bits |= bitmap[r, word + 1] << (np.uint64(64) - off)
    return bits & np.uint64((1 << (2 * AGENTS_RADIUS + 1)) - 1)


@njit(cache=True, inline="always")
def _fill_blocks_of(k, order, occupancy, bitmap, positions, goals, history, bits, masks, keys,
                    found, out):
    """Agent blocks of the observer of rank k: the agents in the Chebyshev square, ordered by
    Manhattan distance then agent index. positions and goals are rank-ordered copies
    (neighbours are near in rank, so near in memory), history and bits are by agent.
    The square's occupancy is read once as 11 row masks; cells are then visited ring by
    ring (Manhattan distance d), each ring's agents sorted by index (key: index << 29 | rank),
    stopping after the ring that completes 13."""
    h, w = occupancy.shape
    i = order[k]
    r, c = positions[k, 0], positions[k, 1]
    for a in range(2 * AGENTS_RADIUS + 1):
        rr = r - AGENTS_RADIUS + a
        masks[a] = _square_bits(bitmap, rr, c) if 0 <= rr < h else np.uint64(0)
    count = 0
    for d in range(2 * AGENTS_RADIUS + 1):
        g = 0
        for dr in range(-min(d, AGENTS_RADIUS), min(d, AGENTS_RADIUS) + 1):
            rem = d - abs(dr)
            if rem > AGENTS_RADIUS:
                continue
            row_mask = masks[dr + AGENTS_RADIUS]
            if row_mask == 0:
                continue
            for dc in (-rem, rem):
                if (row_mask >> np.uint64(dc + AGENTS_RADIUS)) & np.uint64(1):
                    q = occupancy[r + dr, c + dc]
                    key = (order[q] << 29) | q
                    p = g  # insertion sort of this ring, ascending
                    while p > 0 and keys[p - 1] > key:
                        keys[p] = keys[p - 1]
                        p -= 1
                    keys[p] = key
                    g += 1
                if rem == 0:
                    break
        p = 0
        while p < g and count < NUM_NEIGHBOURS:
            found[count] = keys[p] & _RANK_MASK
            count += 1
            p += 1
        if count >= NUM_NEIGHBOURS:
            break
    for b in range(NUM_NEIGHBOURS):
        base = _FIRST_BLOCK + BLOCK * b
        if b < count:
            j = found[b]
            agent = order[j]
            out[i, base + 0] = positions[j, 0] - r + GOAL_LIMIT
            out[i, base + 1] = positions[j, 1] - c + GOAL_LIMIT
            out[i, base + 2] = _clamp(goals[j, 0] - r, GOAL_LIMIT) + GOAL_LIMIT
            out[i, base + 3] = _clamp(goals[j, 1] - c, GOAL_LIMIT) + GOAL_LIMIT
            for t in range(HISTORY):
                out[i, base + 4 + t] = history[agent, t]
            out[i, base + 9] = TOKEN_BITS + bits[agent]
        else:
            for t in range(BLOCK):
                out[i, base + t] = TOKEN_PAD
    for t in range(_FIRST_BLOCK + BLOCK * NUM_NEIGHBOURS, NUM_TOKENS):
        out[i, t] = TOKEN_PAD


_RANK_MASK = (1 << 29) - 1
MAX_AGENTS = 1 << 29  # the sort key packs agent index and rank into 29 bits each


@njit(cache=True, parallel=True)
def _fill_agent_blocks_parallel(occupancy, bitmap, order, positions, goals, history, bits, out):
    n = order.shape[0]
    for chunk in prange((n + _CHUNK - 1) // _CHUNK):
        found = np.empty(NUM_NEIGHBOURS, dtype=np.int64)
        keys = np.empty(4 * (2 * AGENTS_RADIUS + 1), dtype=np.int64)
        masks = np.empty(2 * AGENTS_RADIUS + 1, dtype=np.uint64)
        for k in range(chunk * _CHUNK, min(n, (chunk + 1) * _CHUNK)):
            _fill_blocks_of(k, order, occupancy, bitmap, positions, goals, history, bits, masks,
                            keys, found, out)


@njit(cache=True)
def _fill_agent_blocks_serial(occupancy, bitmap, order, positions, goals, history, bits, out):
    found = np.empty(NUM_NEIGHBOURS, dtype=np.int64)
    keys = np.empty(4 * (2 * AGENTS_RADIUS + 1), dtype=np.int64)
    masks = np.empty(2 * AGENTS_RADIUS + 1, dtype=np.uint64)
    for k in range(order.shape[0]):
        _fill_blocks_of(k, order, occupancy, bitmap, positions, goals, history, bits, masks,
                        keys, found, out)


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
    actions are the last intended actions (-1 = none, e.g. all -1 right after reset). Goals
    may change between steps. Agents must be on distinct free cells.

    memory_budget_bytes bounds the cost-to-go patch pool (default 512 MiB); tokens never
    depend on it, only the amount of recomputation does.
    """

    def __init__(self, grid: np.ndarray, memory_budget_bytes: int | None = None):
        grid = np.asarray(grid)
        if grid.ndim != 2 or grid.shape[0] < 1 or grid.shape[1] < 1:
            raise ValueError(f"grid must be a non-empty 2-D array, got shape {grid.shape}")
        self.grid = np.ascontiguousarray(grid, dtype=bool)
        self._free = ~self.grid
        self._occupancy = np.full(self.grid.shape, -1, dtype=np.int32)
        self._bitmap = np.zeros(_bitmap_shape(*self.grid.shape), dtype=np.uint64)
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

    def reset(self, positions, goals, history=None) -> None:
        """Start an episode: history set to 'no action' for every agent.

        history: (N, k) action codes (-1..4, oldest first) already passed to update() in an
        episode being resumed; the tokenizer then continues as if it had made those updates
        (only the last HISTORY matter), without tokenizing the states they came from."""
        positions = _as_cells("positions", positions, None)
        goals = _as_cells("goals", goals, positions.shape[0])
        self._check_cells("positions", positions)
        self._check_cells("goals", goals)
        if positions.shape[0] > MAX_AGENTS:
            raise ValueError(f"at most {MAX_AGENTS} agents are supported")
        self.num_agents = positions.shape[0]
        self._history = np.full((self.num_agents, HISTORY), TOKEN_NO_ACTION, dtype=np.uint8)
        if history is not None:
            history = np.asarray(history)
            if history.ndim != 2 or history.shape[0] != self.num_agents:
                raise ValueError(f"history must have shape ({self.num_agents}, k), got {history.shape}")
            if history.size and (not np.issubdtype(history.dtype, np.integer)
                                 or history.min() < -1 or history.max() > 4):
                raise ValueError("history must hold action codes -1..4")
            recent = history[:, history.shape[1] - min(HISTORY, history.shape[1]):]
            if recent.shape[1]:
                self._history[:, -recent.shape[1]:] = (recent + (TOKEN_NO_ACTION + 1)).astype(np.uint8)
        self._goals = goals
        self._bits = np.zeros(self.num_agents, dtype=np.uint8)
        self._costtogo.reset(self.num_agents)

    def update(self, positions, goals, actions, out: np.ndarray | None = None) -> np.ndarray:
        """Record this step's actions and return the (N, 256) uint8 observations (written into
        `out` when given, e.g. to reuse one buffer across steps)."""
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
        self._check_cells("positions", positions)
        order = _row_order(positions, self.grid.shape[0])
        bad_i = _place_agents(self._occupancy, self._bitmap, positions, order)
        if bad_i >= 0:
            raise ValueError(f"positions[{bad_i}] = {tuple(positions[bad_i])} is shared with "
                             "another agent")
        try:
            if out is None:
                out = np.empty((n, NUM_TOKENS), dtype=np.uint8)
            elif out.shape != (n, NUM_TOKENS) or out.dtype != np.uint8:
                raise ValueError(f"out must be a ({n}, {NUM_TOKENS}) uint8 array")
            self._history[:, :-1] = self._history[:, 1:]
            self._history[:, -1] = (actions + (TOKEN_NO_ACTION + 1)).astype(np.uint8)
            self._goals = goals
            # rank-ordered copies (written by the cost-to-go pass): agents near on the map are
            # then near in memory
            pos_s, goals_s = np.empty((n, 2), np.int64), np.empty((n, 2), np.int64)
            self._costtogo.fill(positions, goals, out, self._bits, order, (pos_s, goals_s))
            blocks = (_fill_agent_blocks_parallel if n >= PARALLEL_MIN_AGENTS
                      else _fill_agent_blocks_serial)
            blocks(self._occupancy, self._bitmap, order, pos_s, goals_s, self._history,
                   self._bits, out)
        finally:
            _clear_agents(self._occupancy, self._bitmap, positions, order)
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
        if not np.all((blk[4:9] >= TOKEN_NO_ACTION) & (blk[4:9] < TOKEN_BITS)):
            raise ValueError(f"agent block {b}: history tokens must lie in 44..49")
        if not TOKEN_BITS <= blk[9] < TOKEN_PAD:
            raise ValueError(f"agent block {b}: next-action token must lie in 50..65")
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
