"""The POGEMA benchmark suites (MAPF-GPT's `eval_configs`) and their seeded instances.

A suite is one map-set file of benchmarks/maps/pogema/ plus the protocol MAPF-GPT and
MAPF-GPT-DDG evaluate with (POGEMA, `on_target: nothing`, soft collisions):

| suite | maps | seeds per map | agents | steps |
| --- | --- | --- | --- | --- |
| random | 128 (`validation-random-seed-*`) | 0 | 8, 16, 24, 32, 48, 64 | 128 |
| mazes | 128 (`validation-mazes-seed-*`) | 0 | 8, 16, 24, 32, 48, 64 | 128 |
| warehouse | 1 (`wfi_warehouse`) | 0..127 | 32, 64, 96, 128, 160, 192 | 128 |
| cities | 128 cities tiles, 64x64 | 0 | 64, 128, 192, 256 | 256 |
| puzzles | 16 (`puzzle-*`, 5x5) | 0..9 | 2, 3, 4 | 128 |

An instance is one (map, seed) pair; a suite's instances are ordered seed-major (every map
with seed 0 in file order, then every map with seed 1, ...), so "the first N" of a suite
covers as many maps as it can (the warehouse: seeds 0..N-1; the puzzles: all 16 maps with
seeds 0 and 1 for N = 32).

Starts and goals follow POGEMA's own rules for the seed (pogema's Grid):
- a map string of only '.' and '#' (random, mazes, cities, puzzles): POGEMA's
  `generate_positions_and_targets_fast` (the free cells in row-major order, shuffled by
  numpy's default_rng(seed), paired inside connected components), which
  `mapf_gpt_core.instances.pogema_positions` reproduces exactly;
- a map string with '@' / '$' / '!' marks (the warehouse): POGEMA's
  `generate_from_possible_positions`: the possible start cells ('.', '@', letters) and the
  possible goal cells ('.', '$', letters), each in row-major order, are shuffled by one
  default_rng(seed), starts first, and agent i gets the i-th start and the i-th goal
  (`possible_positions_instance` below).
Differences from POGEMA: (1) POGEMA shuffles the config's own lists in place, so a config
reused for a second reset would draw a different instance; we always draw from the fresh
row-major lists, which is what one episode per config (the toolbox's evaluation) sees.
(2) POGEMA does not check the marked-cell rule's result; our Instance does (distinct cells,
each goal reachable from its start) and raises ValueError where POGEMA would run an
unsolvable episode. The warehouse's start and goal cells are disjoint and connected, so no
benchmark instance is affected.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mapf_gpt_core.errors import MapfGptError

MAPS_DIR = Path(__file__).resolve().parent.parent / "benchmarks" / "maps" / "pogema"


@dataclass(frozen=True)
class Suite:
    name: str
    file: str
    agents: tuple[int, ...]
    max_steps: int
    seeds: tuple[int, ...] = (0,)


SUITES: dict[str, Suite] = {s.name: s for s in (
    Suite("random", "01-random-maps.yaml", (8, 16, 24, 32, 48, 64), 128),
    Suite("mazes", "02-mazes-maps.yaml", (8, 16, 24, 32, 48, 64), 128),
    Suite("warehouse", "03-warehouse-maps.yaml", (32, 64, 96, 128, 160, 192), 128, tuple(range(128))),
    Suite("cities", "04-movingai-maps.yaml", (64, 128, 192, 256), 256),
    Suite("puzzles", "05-puzzles-maps.yaml", (2, 3, 4), 128, tuple(range(10))),
)}


class SuiteError(MapfGptError, ValueError):
    """A suite name, agent count or map set that the benchmark cannot use."""


@dataclass(frozen=True)
class InstanceKey:
    """What identifies one benchmark instance (and one CSV row, with the algorithm)."""
    suite: str
    map: str
    agents: int
    seed: int


def get_suite(name: str) -> Suite:
    try:
        return SUITES[name]
    except KeyError:
        raise SuiteError(f"unknown suite {name!r}; choose from {', '.join(SUITES)}") from None


@functools.lru_cache(maxsize=None)
def load_maps(suite_name: str, maps_dir: str | None = None) -> dict:
    """name -> MapData of a suite's YAML file, in file order."""
    import yaml

    from mapf_gpt_core.maps import parse_pogema_map

    suite = get_suite(suite_name)
    path = Path(maps_dir) if maps_dir is not None else MAPS_DIR
    path = path / suite.file
    try:
        text = path.read_text()
    except OSError as e:
        raise SuiteError(f"cannot read the {suite_name} maps {path}: {e.strerror}") from None
    data = yaml.safe_load(text)
    if not isinstance(data, dict) or not data:
        raise SuiteError(f"{path}: expected a mapping of map name -> POGEMA map string")
    return {str(k): parse_pogema_map(str(v), name=str(k)) for k, v in data.items()}


def instance_keys(suite_name: str, agents: int, limit: int | None = None,
                  maps_dir: str | None = None) -> list[InstanceKey]:
    """The suite's first `limit` instances (all without a limit) for one agent count."""
    suite = get_suite(suite_name)
    names = list(load_maps(suite_name, maps_dir))
    keys = [InstanceKey(suite.name, m, int(agents), s) for s in suite.seeds for m in names]
    return keys if limit is None else keys[:limit]


def build_instance(key: InstanceKey, maps_dir: str | None = None):
    """The Instance POGEMA creates for this (map, agents, seed)."""
    md = load_maps(key.suite, maps_dir)[key.map]
    return pogema_instance(md, key.agents, key.seed, name=f"{key.map}#{key.seed}")


def has_marks(md) -> bool:
    """Whether the map string restricts starts or goals ('@', '$', '!')."""
    free = ~md.grid
    return not (np.array_equal(md.start_mask, free) and np.array_equal(md.goal_mask, free))


def max_agents(md) -> int:
    """How many agents POGEMA's placement can give this map: the marked-cell rule needs a
    start and a goal cell per agent; the pairing rule two cells of one component."""
    from mapf_gpt_core.maps import connected_components

    if has_marks(md):
        return int(min(md.start_mask.sum(), md.goal_mask.sum()))
    labels, count = connected_components(md.grid)
    sizes = np.bincount(labels[labels >= 0], minlength=count)
    return int((sizes // 2).sum())


def pogema_instance(md, num_agents: int, seed: int, name: str = ""):
    """POGEMA's placement for a parsed map: the marked-cell rule where the map string has
    marks, else the component-pairing rule (module docstring)."""
    from mapf_gpt_core.instances import generate_instance

    if md.fixed_starts:
        # a map of letters fixes its agents (and POGEMA refuses letters mixed with marks);
        # the benchmark has neither
        raise SuiteError(f"{md.name}: maps with fixed agent letters are not benchmark maps")
    if has_marks(md):
        return possible_positions_instance(md, num_agents, seed, name=name)
    return generate_instance(md, num_agents, seed, name=name)


def possible_positions_instance(md, num_agents: int, seed: int, name: str = ""):
    """POGEMA's `generate_from_possible_positions`: shuffle the row-major possible starts, then
    the row-major possible goals, with one default_rng(seed); agent i takes the i-th of each."""
    from mapf_gpt_core.instances import Instance

    n = int(num_agents)
    w = md.grid.shape[1]
    starts = np.flatnonzero(md.start_mask.ravel())
    goals = np.flatnonzero(md.goal_mask.ravel())
    if n < 1 or n > min(starts.size, goals.size):
        raise SuiteError(f"{md.name}: cannot place {n} agents: the map marks {starts.size} start "
                         f"and {goals.size} goal cells")
    rng = np.random.default_rng(seed)
    rng.shuffle(starts)
    rng.shuffle(goals)
    s, g = starts[:n], goals[:n]
    return Instance(md.grid, np.stack(np.divmod(s, w), 1), np.stack(np.divmod(g, w), 1),
                    name=name or md.name)
