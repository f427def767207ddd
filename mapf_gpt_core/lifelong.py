"""Lifelong MAPF: goals that keep coming, under POGEMA 1.4's `on_target="restart"` rules.

After the joint move (POGEMA's soft collisions, mapf_gpt_core.simulator) every agent standing
on its goal scores one and gets its next goal in the same step; the episode never terminates,
it ends by truncation at `max_episode_steps` (or never, with None). `avg_throughput` is goals
reached / max_episode_steps (POGEMA's LifeLongAverageThroughputMetric); unbounded runs report
goals reached / steps so far.

Where the next goal comes from (an agent's *goal source*):

- `GoalSequences`: one explicit sequence per agent (POGEMA's `targets_xy` lists). The first
  entry is the first goal; on arrival the next entry, cycling to the first after the last.
- `GoalGenerator(seed)`: POGEMA's seeded generator. `default_rng(seed)` draws one seed per
  agent (`integers(2**31 - 1, size=N)`); each agent's own `default_rng(that seed)` picks, with
  `choice(cells, 1)` and redrawing while it equals the agent's cell, a cell of the agent's
  connected component, the component's cells listed in row-major order. The first goals are
  the instance's (POGEMA places them with `default_rng(seed)` too: `generate_instance` with
  the same seed reproduces them).
- `GoalQueue`: per-agent queues that a user fills at run time (the ROS fleet), falling back
  to another source for an agent whose queue is empty.

Sources are lazy: a stream produces each goal only on the arrival that needs it, so an episode
can run without end in bounded memory. A source is a spec; `source.stream(grid, starts,
labels)` makes the stateful stream of one episode, so every episode of the same instance
replays the same goals.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from mapf_gpt_core.errors import MapfGptError
from mapf_gpt_core.maps import connected_components
from mapf_gpt_core.simulator import Simulator, _as_positions

UNBOUNDED = None  # max_episode_steps of an episode that never ends


class GoalError(MapfGptError, ValueError):
    """A goal the lifelong rules cannot accept (off the map, on an obstacle, unreachable from
    the agent, an empty sequence, an agent that does not exist). The message names it."""


# ----------------------------------------------------------------------------- components

@dataclass(eq=False)
class Components:
    """The free cells of a grid grouped by 4-connected component, each group in row-major
    order: `cells[offsets[k]:offsets[k + 1]]` are the flat cells (row * W + col) of component
    k, `labels` (H, W) int32 the component of each cell (-1 obstacle)."""

    labels: np.ndarray
    cells: np.ndarray
    offsets: np.ndarray

    @classmethod
    def of(cls, grid) -> "Components":
        labels, count = connected_components(grid)
        flat = labels.ravel()
        free = np.flatnonzero(flat >= 0)
        order = free[np.argsort(flat[free], kind="stable")]  # stable: row-major inside a component
        sizes = np.bincount(flat[free], minlength=count)
        offsets = np.zeros(count + 1, dtype=np.int64)
        np.cumsum(sizes, out=offsets[1:])
        return cls(labels, order.astype(np.int64), offsets)

    def members(self, label: int) -> np.ndarray:
        return self.cells[self.offsets[label]:self.offsets[label + 1]]


def check_goal_cells(grid: np.ndarray, labels: np.ndarray, cells: np.ndarray,
                     agent_labels: np.ndarray, what) -> None:
    """GoalError for the first cell off the map, on an obstacle or outside its agent's
    component. `what(i)` names entry i (e.g. "agent 3: goal 2 of its sequence")."""
    h, w = grid.shape
    off = (cells[:, 0] < 0) | (cells[:, 0] >= h) | (cells[:, 1] < 0) | (cells[:, 1] >= w)
    if off.any():
        i = int(np.flatnonzero(off)[0])
        raise GoalError(f"{what(i)} {tuple(int(v) for v in cells[i])} is off the {h}x{w} map")
    blocked = grid[cells[:, 0], cells[:, 1]]
    if blocked.any():
        i = int(np.flatnonzero(blocked)[0])
        raise GoalError(f"{what(i)} {tuple(int(v) for v in cells[i])} is an obstacle")
    other = labels[cells[:, 0], cells[:, 1]] != agent_labels
    if other.any():
        i = int(np.flatnonzero(other)[0])
        raise GoalError(f"{what(i)} {tuple(int(v) for v in cells[i])} is not reachable from the "
                        f"agent's start (another connected component)")


def _as_goal_cells(cells, what: str) -> np.ndarray:
    a = np.asarray(cells)
    if a.ndim != 2 or a.shape[1] != 2:
        raise GoalError(f"{what} must be a list of [row, col] cells, got shape {a.shape}")
    if a.dtype == bool or not (np.issubdtype(a.dtype, np.integer)
                               or (np.all(np.isfinite(a)) and np.all(a == np.round(a)))):
        raise GoalError(f"{what} must hold integer [row, col] cells")
    return np.ascontiguousarray(a, dtype=np.int64)


# ----------------------------------------------------------------------------- sources

class GoalSequences:
    """One goal sequence per agent (POGEMA's `targets_xy`): `GoalSequences([[(r, c), ...],
    ...])`. The first entry is the agent's first goal; after it the next, cycling."""

    def __init__(self, sequences):
        seqs = list(sequences)
        if not seqs:
            raise GoalError("no goal sequences given")
        arrays = []
        for k, seq in enumerate(seqs):
            a = np.asarray(seq) if len(seq) else np.zeros((0, 2), np.int64)
            if len(a) == 0:
                raise GoalError(f"agent {k}: its goal sequence is empty")
            arrays.append(_as_goal_cells(a, f"agent {k}: goal sequence"))
        self.lengths = np.array([len(a) for a in arrays], dtype=np.int64)
        self.offsets = np.zeros(len(arrays), dtype=np.int64)
        np.cumsum(self.lengths[:-1], out=self.offsets[1:])
        self.flat = np.concatenate(arrays).astype(np.int64)

    @property
    def num_agents(self) -> int:
        return len(self.lengths)

    def sequence(self, agent: int) -> np.ndarray:
        o = self.offsets[agent]
        return self.flat[o:o + self.lengths[agent]]

    def first_goals(self) -> np.ndarray:
        return self.flat[self.offsets].copy()

    def validate(self, grid, starts, components: Components) -> None:
        if self.num_agents != len(starts):
            raise GoalError(f"{self.num_agents} goal sequences for {len(starts)} agents")
        owner = np.repeat(np.arange(self.num_agents), self.lengths)
        start_labels = components.labels[starts[:, 0], starts[:, 1]]
        index = np.arange(len(self.flat)) - np.repeat(self.offsets, self.lengths)
        check_goal_cells(grid, components.labels, self.flat, start_labels[owner],
                         lambda i: f"agent {int(owner[i])}: goal {int(index[i])} of its sequence")

    def stream(self, grid, starts, components: Components) -> "SequenceStream":
        return SequenceStream(self)

    def describe(self) -> str:
        return f"goal sequences ({int(self.lengths.sum())} goals)"


class SequenceStream:
    def __init__(self, source: GoalSequences):
        self.source = source
        self.index = np.zeros(source.num_agents, dtype=np.int64)

    def next_goals(self, agents: np.ndarray, positions: np.ndarray) -> np.ndarray:
        """The next goals (k, 2) of `agents` (k,), which have just reached their goals."""
        s = self.source
        self.index[agents] = (self.index[agents] + 1) % s.lengths[agents]
        return s.flat[s.offsets[agents] + self.index[agents]]


@dataclass(frozen=True)
class GoalGenerator:
    """POGEMA's seeded generator of next goals (see the module docstring)."""

    seed: int = 0

    def __post_init__(self):
        if isinstance(self.seed, bool) or int(self.seed) != self.seed or self.seed < 0:
            raise GoalError(f"the goal generator's seed must be an integer >= 0, got {self.seed!r}")

    def validate(self, grid, starts, components: Components) -> None:
        sizes = np.diff(components.offsets)[components.labels[starts[:, 0], starts[:, 1]]]
        if (sizes < 2).any():
            i = int(np.flatnonzero(sizes < 2)[0])
            raise GoalError(f"agent {i}: its start {tuple(int(v) for v in starts[i])} is a "
                            "component of one cell, so no next goal exists")

    def stream(self, grid, starts, components: Components) -> "GeneratorStream":
        return GeneratorStream(int(self.seed), len(starts), components, grid.shape[1])

    def describe(self) -> str:
        return f"goal generator (seed {self.seed})"


class GeneratorStream:
    def __init__(self, seed: int, num_agents: int, components: Components, width: int):
        main = np.random.default_rng(seed)
        seeds = main.integers(np.iinfo(np.int32).max, size=num_agents)
        self.rngs = [np.random.default_rng(s) for s in seeds]
        self.components = components
        self.width = width

    def next_goals(self, agents: np.ndarray, positions: np.ndarray) -> np.ndarray:
        comp, w = self.components, self.width
        out = np.empty((len(agents), 2), dtype=np.int64)
        cells = positions[agents, 0] * w + positions[agents, 1]
        labels = comp.labels.ravel()[cells]
        for k in range(len(agents)):   # one draw per arrival
            rng = self.rngs[agents[k]]
            members = comp.members(labels[k])
            goal = rng.choice(members, 1)[0]
            while goal == cells[k]:
                goal = rng.choice(members, 1)[0]
            out[k] = divmod(int(goal), w)
        return out


class GoalQueue:
    """Per-agent goal queues filled at run time (`push(agent, cells)`), for a fleet that is
    told its tasks; an agent whose queue is empty gets its next goal from `fallback` (any
    source). One GoalQueue serves one episode: `stream` returns itself, bound to the
    episode's grid. Cells are checked when pushed (GoalError), so a bad one never reaches the
    episode; `max_queue` bounds each agent's queue (GoalError when full)."""

    def __init__(self, fallback, max_queue: int = 1024):
        self.fallback = fallback
        self.max_queue = int(max_queue)
        self._bound = None

    def validate(self, grid, starts, components: Components) -> None:
        self.fallback.validate(grid, starts, components)

    def __getattr__(self, name):
        if name == "first_goals" and hasattr(self.fallback, "first_goals"):
            return self.fallback.first_goals
        raise AttributeError(name)

    def stream(self, grid, starts, components: Components) -> "GoalQueue":
        """Bind to the episode (again: goals pushed before it started are kept; the fallback
        starts afresh)."""
        if self._bound is None or len(self._queues) != len(starts):
            self._grid = np.asarray(grid, dtype=bool)
            self._components = components
            self._start_labels = components.labels[starts[:, 0], starts[:, 1]].copy()
            self._queues = [deque() for _ in range(len(starts))]
        self._fallback = self.fallback.stream(grid, starts, components)
        self._bound = True
        return self

    def describe(self) -> str:
        return f"goal queues, then {self.fallback.describe()}"

    def push(self, agent, cells) -> int:
        """Append goals to `agent`'s queue; returns its length. GoalError names a bad agent id
        or cell (nothing is appended then)."""
        if self._bound is None:
            raise RuntimeError("GoalQueue.push before the episode started")
        n = len(self._queues)
        if isinstance(agent, bool) or int(agent) != agent or not 0 <= agent < n:
            raise GoalError(f"agent {agent!r} does not exist (agents are 0..{n - 1})")
        agent = int(agent)
        cells = _as_goal_cells(np.asarray(cells).reshape(-1, 2) if len(cells) else
                               np.zeros((0, 2), np.int64), f"agent {agent}: goals")
        if len(cells) == 0:
            raise GoalError(f"agent {agent}: no goals given")
        check_goal_cells(self._grid, self._components.labels, cells,
                         np.full(len(cells), self._start_labels[agent]),
                         lambda i: f"agent {agent}: goal")
        q = self._queues[agent]
        if len(q) + len(cells) > self.max_queue:
            raise GoalError(f"agent {agent}: its goal queue holds at most {self.max_queue} goals")
        q.extend(tuple(int(v) for v in c) for c in cells)
        return len(q)

    def queued(self, agent: int) -> int:
        return len(self._queues[agent])

    def next_goals(self, agents: np.ndarray, positions: np.ndarray) -> np.ndarray:
        out = np.empty((len(agents), 2), dtype=np.int64)
        empty = np.array([not self._queues[a] for a in agents], dtype=bool)
        for k in np.flatnonzero(~empty):
            out[k] = self._queues[agents[k]].popleft()
        if empty.any():
            out[empty] = self._fallback.next_goals(agents[empty], positions)
        return out


def goal_source(value):
    """A source from a GoalSequences / GoalGenerator / GoalQueue, an int seed (a generator)
    or a list of sequences."""
    if isinstance(value, (GoalSequences, GoalGenerator, GoalQueue)):
        return value
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return GoalGenerator(int(value))
    return GoalSequences(value)


# ----------------------------------------------------------------------------- instance

@dataclass(eq=False)
class LifelongInstance:
    """grid (H, W) bool, starts (N, 2), first goals (N, 2) and the goal source. Validated on
    construction (GoalError / ValueError naming the problem): starts distinct free cells, every
    goal (and every entry of a sequence) a free cell of its agent's component. Unlike a
    one-shot Instance, goals may coincide (POGEMA's generator draws them independently).
    With GoalSequences, `goals` defaults to each sequence's first entry."""

    grid: np.ndarray
    starts: np.ndarray
    goals: np.ndarray | None
    source: object
    name: str = ""

    def __post_init__(self):
        from mapf_gpt_core.instances import check_cells, check_distinct

        self.grid = np.ascontiguousarray(np.asarray(self.grid, dtype=bool))
        if self.grid.ndim != 2 or 0 in self.grid.shape:
            raise ValueError(f"grid must be a non-empty 2-D array, got shape {self.grid.shape}")
        self.source = goal_source(self.source)
        self.starts = _as_positions(self.starts, "starts")
        if len(self.starts) == 0:
            raise ValueError("need at least one agent")
        check_cells(self.grid, self.starts, "start")
        check_distinct(self.grid.shape, self.starts, "start")
        self.components = Components.of(self.grid)
        labels = self.components.labels
        self.source.validate(self.grid, self.starts, self.components)
        if self.goals is None:
            first = getattr(self.source, "first_goals", None)
            if first is None:
                raise GoalError("first goals are needed unless the goals are sequences")
            self.goals = first()
        self.goals = _as_goal_cells(self.goals, "goals")
        if len(self.goals) != len(self.starts):
            raise GoalError(f"{len(self.starts)} starts but {len(self.goals)} goals")
        check_goal_cells(self.grid, labels, self.goals,
                         labels[self.starts[:, 0], self.starts[:, 1]], lambda i: f"agent {i}: goal")

    @property
    def num_agents(self) -> int:
        return len(self.starts)

    def goal_stream(self):
        return self.source.stream(self.grid, self.starts, self.components)


def lifelong_instance(instance, source, name: str | None = None) -> LifelongInstance:
    """The lifelong version of a one-shot Instance: its starts and goals as the first goals."""
    return LifelongInstance(instance.grid, instance.starts, instance.goals, source,
                            instance.name if name is None else name)


# ----------------------------------------------------------------------------- simulator

_NEVER = 2 ** 62


class LifelongSimulator(Simulator):
    """A Simulator under `on_target="restart"`: `LifelongSimulator(instance, max_episode_steps,
    keep_history)`, max_episode_steps None for an episode without end (keep no history then).

    After every step: `arrived` (k,) the agents that reached their goals in it (their goals
    are already the next ones), `reached` (N,) goals reached per agent, `goals_reached` in
    all. `terminated` is always False. metrics() adds `avg_throughput` and `goals_reached`."""

    def __init__(self, instance: LifelongInstance, max_episode_steps: int | None = 256,
                 keep_history: bool = True):
        if not isinstance(instance, LifelongInstance):
            raise TypeError(f"expected a LifelongInstance, got {type(instance).__name__}")
        self.unbounded = max_episode_steps is None
        if self.unbounded and keep_history:
            raise ValueError("an episode without end cannot keep its whole history")
        super().__init__(instance.grid, instance.starts, instance.goals,
                         _NEVER if self.unbounded else max_episode_steps, keep_history)
        self.instance = instance
        self.stream = instance.goal_stream()
        self.reached = np.zeros(self.num_agents, dtype=np.int64)
        self.goals_reached = 0
        self.arrived = np.zeros(0, dtype=np.int64)
        self._goal_log = [] if keep_history else None

    def goal_changes(self) -> list | None:
        """[[step, agent, row, col], ...]: every goal handed out after the first ones (step t:
        the state after the t-th step), or None without keep_history."""
        if self._goal_log is None:
            return None
        return [[t, int(a), int(g[0]), int(g[1])] for t, agents, goals in self._goal_log
                for a, g in zip(agents, goals)]

    def step(self, actions) -> None:
        super().step(actions)
        self.terminated = False
        arrived = np.flatnonzero(self._on_goal)
        self.arrived = arrived
        if arrived.size:
            self.reached[arrived] += 1
            self.goals_reached += int(arrived.size)
            new = self.stream.next_goals(arrived, self._pos)
            self._goals[arrived] = new
            still = np.all(new == self._pos[arrived], axis=1)   # a sequence may repeat a cell
            self._on_goal[arrived] = still
            self._arrival[arrived] = np.where(still, self.step_count - 1, -1)
            self._n_on = int(self._on_goal.sum())
            if self._goal_log is not None:
                self._goal_log.append((self.step_count, arrived, new.copy()))

    def metrics(self) -> dict:
        m = super().metrics()
        m["CSR"] = float(self._n_on == self.num_agents)
        m["goals_reached"] = self.goals_reached
        denom = self.step_count if self.unbounded else self.max_episode_steps
        m["avg_throughput"] = self.goals_reached / denom if denom else 0.0
        return m


def replay(grid, starts, goals, seed, max_episode_steps, actions):
    """Replay POGEMA 1.4 lifelong (generator case): `actions` (T, N) joint actions from
    `starts` with first `goals` and next goals from `GoalGenerator(seed)`. Returns (positions
    (T, N, 2), goals (T, N, 2)) after each step and the metrics (`avg_throughput` =
    goals reached / max_episode_steps)."""
    actions = np.asarray(actions, dtype=np.int64)
    inst = LifelongInstance(grid, starts, goals, GoalGenerator(int(seed)))
    sim = LifelongSimulator(inst, max_episode_steps, keep_history=False)
    if actions.ndim != 2 or actions.shape[1] != inst.num_agents:
        raise ValueError(f"actions must have shape (T, {inst.num_agents}), got {actions.shape}")
    if len(actions) > sim.max_episode_steps:
        raise ValueError(f"{len(actions)} joint actions for an episode of {max_episode_steps} steps")
    t = len(actions)
    positions = np.empty((t, inst.num_agents, 2), np.int64)
    goal_out = np.empty((t, inst.num_agents, 2), np.int64)
    for k in range(t):
        sim.step(actions[k])
        positions[k] = sim.positions
        goal_out[k] = sim.goals
    return positions, goal_out, sim.metrics()


__all__ = ["GoalError", "Components", "GoalSequences", "GoalGenerator", "GoalQueue",
           "goal_source", "LifelongInstance", "lifelong_instance", "LifelongSimulator", "replay"]
