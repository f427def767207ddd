"""Cost-to-go windows for the MAPF-GPT observation (the first 121 tokens).

Every agent sees the 11x11 window around its own cell. Each window cell holds the exact
4-connected shortest-path distance D(x) to the agent's goal, relative to the agent's own
distance m, encoded as MAPF-GPT does:

- token 41 (-80): D(x) undefined (obstacle, off the map, or cannot reach the goal);
- token 42 (-40): m undefined (the agent cannot reach its goal) but D(x) is defined, or
  D(x) - m < -20;
- token 43 (+40): D(x) - m > 20;
- token 20 + v otherwise, v = D(x) - m.

This version computes one full-map BFS field per distinct goal (exact, simple, but memory
grows with the number of goals); it is the correctness baseline.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

from .distances import UNREACHABLE, bfs_distances

WINDOW_RADIUS = 5
WINDOW_SIDE = 2 * WINDOW_RADIUS + 1
WINDOW_CELLS = WINDOW_SIDE * WINDOW_SIDE
VALUE_LIMIT = 20
TOKEN_ZERO = 20  # token of the value 0
TOKEN_UNDEFINED = 41  # -80
TOKEN_BELOW = 42  # -40
TOKEN_ABOVE = 43  # +40

# Window positions of the four neighbours of the centre, in greedy-bit order (up, down, left,
# right); the first is the most significant bit.
_UP, _DOWN, _LEFT, _RIGHT = 49, 71, 59, 61


@njit(cache=True, inline="always")
def encode_value(d: int, m: int) -> int:
    """Token of a window cell with distance d (-1 = undefined) seen by an agent at distance m."""
    if d < 0:
        return TOKEN_UNDEFINED
    if m < 0:
        return TOKEN_BELOW  # quirk: the reference subtracts its "unreachable" marker
    v = d - m
    if v > VALUE_LIMIT:
        return TOKEN_ABOVE
    if v < -VALUE_LIMIT:
        return TOKEN_BELOW
    return v + TOKEN_ZERO


@njit(cache=True, inline="always")
def greedy_bits(window: np.ndarray) -> int:
    """4-bit up/down/left/right mask of moves that strictly decrease the distance, read from an
    encoded window row (adjacent cells differ by at most 1, so 'decrease' is token 19)."""
    bits = 0
    if window[_UP] == TOKEN_ZERO - 1:
        bits |= 8
    if window[_DOWN] == TOKEN_ZERO - 1:
        bits |= 4
    if window[_LEFT] == TOKEN_ZERO - 1:
        bits |= 2
    if window[_RIGHT] == TOKEN_ZERO - 1:
        bits |= 1
    return bits


@njit(cache=True, parallel=True)
def _fill_from_fields(fields, field_of_agent, positions, out, bits):
    n = positions.shape[0]
    h, w = fields.shape[1], fields.shape[2]
    for i in prange(n):
        f = fields[field_of_agent[i]]
        r, c = positions[i, 0], positions[i, 1]
        m = f[r, c]
        if m == UNREACHABLE:
            m = -1
        k = 0
        for dr in range(-WINDOW_RADIUS, WINDOW_RADIUS + 1):
            rr = r + dr
            for dc in range(-WINDOW_RADIUS, WINDOW_RADIUS + 1):
                cc = c + dc
                d = -1
                if 0 <= rr < h and 0 <= cc < w:
                    v = f[rr, cc]
                    if v != UNREACHABLE:
                        d = v
                out[i, k] = encode_value(d, m)
                k += 1
        bits[i] = greedy_bits(out[i])


class CostToGo:
    """Fills the cost-to-go part of the tokens for all agents of one grid."""

    def __init__(self, grid: np.ndarray):
        self.grid = np.ascontiguousarray(grid, dtype=bool)

    def reset(self, num_agents: int) -> None:
        pass

    def fill(self, positions: np.ndarray, goals: np.ndarray, goal_changed: np.ndarray,
             out: np.ndarray, bits: np.ndarray) -> None:
        """Write window tokens into out[:, :121] and greedy bits (uint8) into bits."""
        if positions.shape[0] == 0:
            return
        uniq, inverse = np.unique(goals, axis=0, return_inverse=True)
        fields = bfs_distances(self.grid, uniq)
        _fill_from_fields(fields, inverse.reshape(-1).astype(np.int64), positions, out, bits)
