"""Map specs: `load_map(spec, seed)` makes a MapData from a generator spec or a map file.

Map specs understood by `load_map` (the first ':'-separated token decides; sizes are
`HxW` = rows x columns, or a single `N` for a square):

| spec | meaning | defaults |
| --- | --- | --- |
| `random:HxW[:density]` | i.i.d. obstacles, exactly POGEMA's random map for the same seed | density 0.2 |
| `maze:HxW[:density[:components[:go_straight]]]` | a POGEMA-toolbox (PRIMAL-style) maze, see `pogema_maze_grid`; fields left out are drawn from the seed in the toolbox's ranges | 21x21; density U(0, 1), components 1-8, go_straight U(0.75, 0.85) |
| `perfect-maze:HxW[:corridor[:wall[:loops]]]` | a maze of corridors and walls of the given widths (a tree); `loops` opens that fraction of the extra walls between rooms | 21x21, 1, 1, 0 |
| `warehouse[:ROWSxCOLS]` | ROWS x COLS shelf blocks; starts on the left/right edges, goals next to shelves | 6x5 (33x46 cells) |
| `empty:HxW` | no obstacles | 64x64 |
| anything else | a file path | |

`maze:` densities are written with a decimal point (`0.5`, `1.0`): a bare integer >= 1 there (as in
`maze:21x21:2:1`) is the older corridor / wall form and means `perfect-maze:21x21:2:1`, so
specs written before the POGEMA-style maze keep their maps.

Files: a file whose first non-blank line starts with `type` (the MovingAI `type/height/width/map`
header) is read as MovingAI; every other file as a POGEMA map string. The two formats disagree
about '@' (POGEMA: a free start-only cell, MovingAI: an obstacle), so the format is never guessed
from the map characters; a `.map` file without the MovingAI header is an error.

Sizes are checked before anything of that size is allocated (`check_map_size`): at most
`MAX_CELLS` cells, and never more than the free memory holds at `BYTES_PER_CELL`.
"""
from __future__ import annotations

import os

import numpy as np

from mapf_gpt_core.errors import MapError, MapSizeError
from mapf_gpt_core.maps.data import MapData
from mapf_gpt_core.maps.formats import read_map_file
from mapf_gpt_core.maps.generators import (empty_grid, maze_grid, pogema_maze_grid, random_grid,
                                          sample_pogema_maze_params, warehouse_map)
from mapf_gpt_core.maps.limits import check_map_size

GENERATORS = ("random", "maze", "perfect-maze", "warehouse", "empty")


def _parse_size(text: str, spec: str, what: str = "size") -> tuple[int, int]:
    parts = text.lower().split("x")
    try:
        if len(parts) == 1:
            n = int(parts[0])
            h, w = n, n
        elif len(parts) == 2:
            h, w = int(parts[0]), int(parts[1])
        else:
            raise ValueError
    except ValueError:
        raise MapError(f"map spec {spec!r}: bad {what} {text!r} (expected HxW or N)") from None
    if h <= 0 or w <= 0:
        raise MapError(f"map spec {spec!r}: {what} {text!r} must be positive")
    return h, w


def _parse_number(text: str, spec: str, what: str, kind=float):
    try:
        return kind(text)
    except ValueError:
        raise MapError(f"map spec {spec!r}: bad {what} {text!r}") from None


def _is_legacy_corridor(text: str) -> bool:
    """A bare positive integer in maze:'s density slot: the older corridor-width field."""
    text = text.strip()
    return text.isdigit() and int(text) >= 1


def _from_spec(spec: str, seed: int) -> MapData:
    try:
        return _generate(spec, seed)
    except MapSizeError as e:
        raise MapSizeError(f"map spec {spec!r}: {e}") from None


def _generate(spec: str, seed: int) -> MapData:
    parts = spec.split(":")
    kind, args = parts[0].lower(), parts[1:]
    if kind == "maze" and len(args) > 1 and _is_legacy_corridor(args[1]):
        kind = "perfect-maze"   # the older maze:HxW:corridor:wall[:loops] form
    limits = {"random": 2, "maze": 4, "perfect-maze": 4, "warehouse": 1, "empty": 1}
    if len(args) > limits[kind]:
        raise MapError(f"map spec {spec!r}: too many fields for {kind!r} "
                       f"(at most {limits[kind]} after the name)")
    if kind == "random":
        h, w = _parse_size(args[0], spec) if args else (20, 20)
        density = _parse_number(args[1], spec, "density") if len(args) > 1 else 0.2
        if not 0.0 <= density <= 1.0:
            raise MapError(f"map spec {spec!r}: density {args[1]!r} must be in [0, 1]")
        return MapData(random_grid(h, w, density, seed), name=spec)
    if kind == "maze":
        h, w = _parse_size(args[0], spec) if args else (21, 21)
        check_map_size(h, w)   # before the try below turns it into a plain MapError
        params = sample_pogema_maze_params(seed)
        for i, (key, what, cast) in enumerate((("obstacle_density", "density", float),
                                               ("wall_components", "wall components", int),
                                               ("go_straight", "go_straight", float)), start=1):
            if len(args) > i:
                params[key] = _parse_number(args[i], spec, what, cast)
        try:
            return MapData(pogema_maze_grid(h, w, seed=seed, **params), name=spec)
        except ValueError as e:
            raise MapError(f"map spec {spec!r}: {e}") from None
    if kind == "perfect-maze":
        h, w = _parse_size(args[0], spec) if args else (21, 21)
        check_map_size(h, w)
        cw = _parse_number(args[1], spec, "corridor width", int) if len(args) > 1 else 1
        ww = _parse_number(args[2], spec, "wall width", int) if len(args) > 2 else 1
        loops = _parse_number(args[3], spec, "loop fraction") if len(args) > 3 else 0.0
        try:
            return MapData(maze_grid(h, w, cw, ww, seed, loops), name=spec)
        except ValueError as e:
            raise MapError(f"map spec {spec!r}: {e}") from None
    if kind == "warehouse":
        rows, cols = _parse_size(args[0], spec, "shelf layout") if args else (6, 5)
        md = warehouse_map(shelf_rows=rows, shelves_per_row=cols)
        md.name = spec
        return md
    h, w = _parse_size(args[0], spec) if args else (64, 64)
    return MapData(empty_grid(h, w), name=spec)


def load_map(spec, seed: int = 0) -> MapData:
    """A MapData from a generator spec (see the module docstring), a file path, a MapData or a
    grid array. Generators use `seed`; files ignore it."""
    if isinstance(spec, MapData):
        return spec
    if isinstance(spec, np.ndarray):
        return MapData(spec)
    if isinstance(spec, os.PathLike):
        spec = os.fspath(spec)
    if not isinstance(spec, str) or not spec.strip():
        raise MapError(f"map spec must be a non-empty string, got {spec!r}")
    spec = spec.strip()
    if spec.split(":")[0].lower() in GENERATORS:
        return _from_spec(spec, seed)
    if not os.path.isfile(spec):
        raise MapError(f"map spec {spec!r} is neither a generator ({', '.join(GENERATORS)}) "
                       f"nor an existing file")
    return read_map_file(spec)
