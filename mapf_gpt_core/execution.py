"""Delay-tolerant execution of a multi-robot plan: an action dependency graph.

After Hoenig et al., "Persistent and robust execution of MAPF schedules in warehouses"
(RA-L 2019): instead of stepping every robot in lockstep, each robot's moves are released one
by one, each only when the moves it depends on have been *reported* done. Two kinds of edges:

- type 1, a robot's own moves in order: it is sent its next cell only after it reported
  arriving at the last one;
- type 2, per cell, the plan's order of visitors: a move into cell c waits until the robot
  that was in c before it (earlier in the plan) has reported arriving at the cell after c,
  i.e. has left c.

A robot that has not reported arrival keeps both its last reported cell and its target
reserved, so the *reported* positions never share a cell and never swap, whatever the delays:
a cell's next visitor is released only after its previous visitor's departure was reported.
A robot that lags holds back only the robots whose moves depend on it (transitively), never
the whole fleet.

The graph is built online, one joint step at a time (`append`), which covers a whole plan given
up front (append its steps in order) and a policy that decides step by step from the reported
state alike. A move is admitted into the graph only when its cell's last visitor has a
departure in the graph already (or there is none): then every edge points to a move admitted
earlier or in the same step, and the graph has no cycle. Within one step, admission runs to a
fixed point, so a chain of robots that follow each other is admitted whole, while a rotation
(every robot of a cycle entering the next one's cell: no physical robot can do that without
two of them sharing a cell) and a swap are never admitted: those robots wait, which a policy
re-decides in its next step. Moves off the map or into obstacles are not admitted either.

Lost robots (no report for longer than `timeout`): a lost robot's cells stay blocked (its
reported cell, and its target if it was sent one: it may be anywhere between them), and
`cancel_blocked()` withdraws the moves that have not been sent yet and wait on it
(transitively, newest first, restoring the graph exactly), so those robots are ready for a new
decision and can route around it. A lost robot rejoins with its next accepted report.

Reports (`report`): a robot's report of the cell it was sent to is its arrival; a report of its
current cell is a heartbeat (a repeat, or a rejoin after being lost); any other cell is refused
and counted (`refused`), the robot's last good state kept.

Cells are flat indices `row * W + col`. The hot paths (admission, reports, release) are compiled
(Numba) or vectorized (NumPy); no Python loop per robot.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from mapf_gpt_core.errors import MapfGptError
from mapf_gpt_core.expert.grid import build_neighbors

NONE = -1


class ExecutionError(MapfGptError, ValueError):
    """Starts or a plan that the executor cannot take (shape, cells off the map, duplicates)."""


@njit(cache=True)
def _admit(nbr, plan_cell, actions, last_visitor, departure, n_planned, moves, dep_robot,
           dep_move, seq, next_seq, lost, admitted):
    """Admit this step's moves to a fixed point (module docstring). `actions[i]` is a move from
    the robot's last planned cell (0: none). Writes `admitted`; returns the next sequence
    number. `moves` etc. must have room for one more move per robot."""
    n = plan_cell.shape[0]
    # 0: nothing to admit, 1: undecided, 2: admitted, 3: refused
    state = np.zeros(n, dtype=np.int8)
    target = np.full(n, -1, dtype=np.int64)
    for i in range(n):
        admitted[i] = False
        a = actions[i]
        if a <= 0 or a > 4:
            continue
        t = nbr[plan_cell[i], a - 1]
        if t < 0:
            state[i] = 3
            continue
        target[i] = t
        state[i] = 1
    changed = True
    while changed:
        changed = False
        for i in range(n):
            if state[i] != 1:
                continue
            c = target[i]
            v = last_visitor[c]
            if v != NONE and lost[v]:         # a lost robot's cells stay blocked
                state[i] = 3
                changed = True
            elif v == NONE or departure[c] != NONE:
                m = n_planned[i]
                moves[i, m] = c
                dep_robot[i, m] = v
                dep_move[i, m] = departure[c]
                seq[i, m] = next_seq
                next_seq += 1
                a_cell = plan_cell[i]
                departure[a_cell] = m      # the robot leaves its cell with this move
                last_visitor[c] = i
                departure[c] = NONE
                plan_cell[i] = c
                n_planned[i] = m + 1
                state[i] = 2
                admitted[i] = True
                changed = True
            elif state[v] != 1:           # the cell's robot stays (or its move was refused)
                state[i] = 3
                changed = True
            # else: the cell's robot moves this step too, not decided yet: look again
    return next_seq


@njit(cache=True)
def _reports(ids, cells, received, cell, moves, n_done, n_released, n_planned, last_report,
             lost, outcome):
    """Apply reports in order. outcome[k]: 0 heartbeat, 1 arrival, 2 refused (a cell the robot
    was not sent to), 3 rejoin (a lost robot's first report, heartbeat or arrival)."""
    for k in range(ids.shape[0]):
        i = ids[k]
        c = cells[k]
        rejoined = lost[i]
        if c == cell[i]:
            outcome[k] = 0
        elif n_released[i] > n_done[i] and c == moves[i, n_done[i]]:
            cell[i] = c
            n_done[i] += 1
            outcome[k] = 1
        else:
            outcome[k] = 2
            continue
        if received[k] > last_report[i]:
            last_report[i] = received[k]
        if rejoined:
            lost[i] = False
            outcome[k] = 3 if outcome[k] == 0 else 1


class DependencyExecutor:
    """`DependencyExecutor(grid, starts, timeout=inf, now=0.0)`.

    Plan: `append(actions) -> admitted (N,) bool` adds one joint step (POGEMA actions from each
    robot's last planned cell). Execution: `release(now) -> ids` marks and returns the robots
    whose next move may be sent now (`targets(ids)` are their cells); `report(ids, cells, stamps)
    -> outcome per report`; `mark_lost(now) -> newly lost ids`; `cancel_blocked()`.
    State: `cells` (reported, flat), `ready` (no move left to do and not lost: a policy may
    decide for it), `moving`, `lost`, `pending` (moves planned but not done), `finished`."""

    def __init__(self, grid, starts, timeout: float = math.inf, now: float = 0.0):
        grid = np.asarray(grid, dtype=bool)
        if grid.ndim != 2 or 0 in grid.shape:
            raise ExecutionError(f"grid must be a non-empty 2-D array, got shape {grid.shape}")
        starts = np.asarray(starts)
        if starts.ndim != 2 or starts.shape[1] != 2 or len(starts) == 0:
            raise ExecutionError(f"starts must have shape (N, 2), got {starts.shape}")
        h, w = grid.shape
        r, c = starts[:, 0].astype(np.int64), starts[:, 1].astype(np.int64)
        if ((r < 0) | (r >= h) | (c < 0) | (c >= w)).any():
            raise ExecutionError("a start lies outside the map")
        flat = r * w + c
        if grid.ravel()[flat].any():
            raise ExecutionError("a start lies on an obstacle")
        if len(np.unique(flat)) != len(flat):
            raise ExecutionError("two robots start in one cell")
        if not timeout > 0:
            raise ExecutionError(f"timeout must be > 0 seconds, got {timeout!r}")
        n = len(flat)
        self.grid, self.width, self.num_robots, self.timeout = grid, w, n, float(timeout)
        self.nbr = build_neighbors(grid).astype(np.int64)
        self.start_cells = flat.copy()
        self.cells = flat.copy()                       # last reported cell
        self.plan_cell = flat.copy()                   # cell after every planned move
        self.last_visitor = np.full(grid.size, NONE, dtype=np.int64)
        self.last_visitor[flat] = np.arange(n)
        self.departure = np.full(grid.size, NONE, dtype=np.int64)
        self.n_planned = np.zeros(n, dtype=np.int64)
        self.n_done = np.zeros(n, dtype=np.int64)
        self.n_released = np.zeros(n, dtype=np.int64)
        self.last_report = np.full(n, float(now))
        self.released_at = np.full(n, np.nan)
        self.lost = np.zeros(n, dtype=bool)
        self._capacity = 0
        self._grow(16)
        self._next_seq = 0
        self.refused = 0
        self.cancelled = 0

    # ------------------------------------------------------------------ plan
    def _grow(self, capacity: int) -> None:
        n = self.num_robots
        new = {name: np.full((n, capacity), NONE, dtype=np.int64)
               for name in ("moves", "dep_robot", "dep_move", "seq")}
        if self._capacity:
            for name, arr in new.items():
                arr[:, :self._capacity] = getattr(self, name)
        for name, arr in new.items():
            setattr(self, name, arr)
        self._capacity = capacity

    def append(self, actions) -> np.ndarray:
        """Add one joint step; actions (N,) in 0..4 (0: no move). -> admitted (N,) bool."""
        actions = np.asarray(actions)
        if actions.shape != (self.num_robots,) or not np.issubdtype(actions.dtype, np.integer):
            raise ExecutionError(f"actions must be ({self.num_robots},) integers, got "
                                 f"{actions.shape} {actions.dtype}")
        if ((actions < 0) | (actions > 4)).any():
            raise ExecutionError("actions must be in 0..4")
        if int(self.n_planned.max()) + 1 > self._capacity:
            self._grow(2 * self._capacity)
        admitted = np.zeros(self.num_robots, dtype=np.bool_)
        self._next_seq = _admit(self.nbr, self.plan_cell, actions.astype(np.int64),
                                self.last_visitor, self.departure, self.n_planned, self.moves,
                                self.dep_robot, self.dep_move, self.seq, self._next_seq, self.lost,
                                admitted)
        return admitted

    # ------------------------------------------------------------------ state
    @property
    def pending(self) -> np.ndarray:
        return self.n_planned - self.n_done

    @property
    def moving(self) -> np.ndarray:
        """Sent a target, arrival not reported yet."""
        return self.n_released > self.n_done

    @property
    def ready(self) -> np.ndarray:
        return (self.n_planned == self.n_done) & ~self.lost

    @property
    def finished(self) -> bool:
        return bool((self.n_planned == self.n_done).all())

    def positions(self) -> np.ndarray:
        """(N, 2) reported (row, col)."""
        return np.stack([self.cells // self.width, self.cells % self.width], axis=1)

    def planned_positions(self) -> np.ndarray:
        return np.stack([self.plan_cell // self.width, self.plan_cell % self.width], axis=1)

    def targets(self, ids) -> np.ndarray:
        """Flat cells of the moves `release` just sent to robots `ids`."""
        ids = np.asarray(ids, dtype=np.int64)
        return self.moves[ids, self.n_done[ids]]

    # ------------------------------------------------------------------ execution
    def releasable(self) -> np.ndarray:
        """(N,) bool: next move planned, not sent yet, every dependency reported done."""
        m = self.n_done
        candidate = (self.n_released == m) & (self.n_planned > m) & ~self.lost
        idx = np.flatnonzero(candidate)
        mm = m[idx]
        j = self.dep_robot[idx, mm]
        q = self.dep_move[idx, mm]
        ok = (j == NONE) | (self.n_done[np.maximum(j, 0)] > q)
        out = np.zeros(self.num_robots, dtype=bool)
        out[idx[ok]] = True
        return out

    def release(self, now: float) -> np.ndarray:
        """Mark every releasable move sent at `now`; -> the robots' ids (send them `targets`)."""
        ids = np.flatnonzero(self.releasable())
        self.n_released[ids] += 1
        self.released_at[ids] = now
        return ids

    def resend(self) -> np.ndarray:
        """Robots that were sent a target and have not arrived (a lost robot that rejoined, or
        a target message that may have been lost): their targets can be sent again."""
        return np.flatnonzero(self.moving & ~self.lost)

    def report(self, ids, cells, stamps, now: float | None = None) -> np.ndarray:
        """Apply reports in order (robot ids, flat cells, stamps in seconds; `now` the time they
        were received, which keeps a robot alive: default the stamps). -> (K,) outcome:
        0 heartbeat, 1 arrival, 2 refused, 3 rejoin. Ids must be valid robots (the caller
        checks what came over the wire)."""
        ids = np.asarray(ids, dtype=np.int64).reshape(-1)
        cells = np.asarray(cells, dtype=np.int64).reshape(-1)
        stamps = np.asarray(stamps, dtype=np.float64).reshape(-1)
        if not ids.shape == cells.shape == stamps.shape:
            raise ExecutionError("ids, cells and stamps must have the same length")
        if ids.size and (ids.min() < 0 or ids.max() >= self.num_robots):
            raise ExecutionError("a report names a robot that does not exist")
        outcome = np.zeros(ids.shape[0], dtype=np.int8)
        received = stamps if now is None else np.full(ids.shape[0], float(now))
        _reports(ids, cells, received, self.cells, self.moves, self.n_done, self.n_released,
                 self.n_planned, self.last_report, self.lost, outcome)
        self.refused += int((outcome == 2).sum())
        return outcome

    def mark_lost(self, now: float) -> np.ndarray:
        """Robots whose last report is older than `timeout` at `now` become lost; -> their ids."""
        newly = ~self.lost & (now - self.last_report > self.timeout)
        self.lost |= newly
        return np.flatnonzero(newly)

    def cancel_blocked(self) -> np.ndarray:
        """Withdraw moves that were not sent yet and wait on a lost robot (a lost robot's own
        unsent move too), transitively, newest first; -> ids of the robots whose move was
        withdrawn (they are ready again). Only a robot's last planned move is withdrawn, and
        only when no move that stays depends on it; moves already sent are never withdrawn.
        Runs only when a robot is lost, not on the hot path."""
        if not self.lost.any():
            return np.zeros(0, dtype=np.int64)
        n = self.num_robots
        rows = np.arange(n)
        last = np.maximum(self.n_planned - 1, 0)
        # exactly one planned move left unsent: that move is the one that may be withdrawn
        withdrawable = (self.n_planned - self.n_released == 1)
        dep_j = self.dep_robot[rows, last]
        dep_q = self.dep_move[rows, last]
        jj = np.maximum(dep_j, 0)
        cancel = withdrawable & self.lost
        while True:  # closure: moves that wait on a lost robot or on a withdrawn move
            blocked = (dep_j >= 0) & (
                (self.lost[jj] & (self.n_done[jj] <= dep_q))
                | (cancel[jj] & (dep_q == last[jj])))
            more = withdrawable & blocked & ~cancel
            if not more.any():
                break
            cancel |= more
        while True:  # keep a move that some move staying in the graph depends on
            live = (self.dep_robot >= 0) & ~np.isin(rows, np.flatnonzero(cancel))[:, None]
            live &= np.arange(self._capacity)[None, :] < self.n_planned[:, None]
            js, qs = self.dep_robot[live], self.dep_move[live]
            needed = np.zeros(n, dtype=bool)
            needed[js[cancel[js] & (qs == last[js])]] = True
            if not (needed & cancel).any():
                break
            cancel &= ~needed
        ids = np.flatnonzero(cancel)
        # undo newest first: each undo restores the cell tables as they were before the move
        order = ids[np.argsort(-self.seq[ids, last[ids]], kind="stable")]
        for i in order:  # only robots whose move is withdrawn (rare, after a loss)
            m = int(last[i])
            c = int(self.moves[i, m])
            a = int(self.start_cells[i]) if m == 0 else int(self.moves[i, m - 1])
            self.last_visitor[c] = self.dep_robot[i, m]
            self.departure[c] = self.dep_move[i, m]
            self.departure[a] = NONE
            self.moves[i, m] = self.dep_robot[i, m] = self.dep_move[i, m] = self.seq[i, m] = NONE
            self.n_planned[i] = m
            self.plan_cell[i] = a
        self.cancelled += len(order)
        return np.sort(ids)


def action_between(a, b, width: int) -> np.ndarray:
    """POGEMA actions that move flat cells a -> b (0 where equal); ExecutionError otherwise."""
    d = np.asarray(b, dtype=np.int64) - np.asarray(a, dtype=np.int64)
    out = np.zeros(d.shape, dtype=np.int64)
    out[d == -width] = 1
    out[d == width] = 2
    out[d == -1] = 3
    out[d == 1] = 4
    if ((out == 0) & (d != 0)).any():
        raise ExecutionError("cells are not neighbours")
    return out


__all__ = ["DependencyExecutor", "ExecutionError", "action_between", "NONE"]
