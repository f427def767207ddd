"""The window values of the cost-to-go observation: the 11x11 window's geometry, the value
tokens, and the two compiled encoders (a distance to its token; the greedy-move bits of an
encoded window) that mapf_gpt_core.costtogo and mapf_gpt_core.goalfields both compile in."""
from __future__ import annotations

import numpy as np
from numba import njit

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
