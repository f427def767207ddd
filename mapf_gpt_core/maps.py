"""Grid maps: POGEMA map strings, MovingAI `.map` files, seeded generators, components.

A grid is a 2-D bool numpy array, True = obstacle, indexed (row, col).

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
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from .fileio import atomic_write, read_bounded

GENERATORS = ("random", "maze", "perfect-maze", "warehouse", "empty")

# POGEMA map-string characters (lowercase / uppercase letters are handled separately).
_POGEMA_FREE = {".": (True, True), "@": (True, False), "$": (False, True), "!": (False, False)}
_MOVINGAI_FREE = set(".GS")
_MOVINGAI_BLOCKED = set("@OTW")

# What a run allocates per map cell, besides its per-agent arrays: the grid and its start / goal
# masks, component labels and the BFS queue, the simulator's cell table, the tokenizer's
# occupancy and bitmap. Measured as peak RSS over a 16 x 16 map, 16 agents, on 2048 x 2048
# maps: `simulate` 37 bytes, `run` 30 bytes (the expert adds its own 4 bytes per cell per agent).
BYTES_PER_CELL = 40
# A fixed ceiling whatever the machine (16384 x 16384, about 10.7 GB at BYTES_PER_CELL), so that
# a spec is refused the same way everywhere; below it, the free memory decides.
MAX_CELLS = 1 << 28
_MEMORY_CHECK_BYTES = 1 << 30   # smaller estimates never read the free memory
_MAX_FILE_BYTES = 2 * MAX_CELLS  # a map file of MAX_CELLS cells, with generous whitespace


class MapSizeError(ValueError):
    """A map too large for the limits: raised before anything of its size is allocated."""


def available_memory() -> int | None:
    """Bytes of memory available to a new allocation (Linux MemAvailable), None if unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def _gigabytes(n: int) -> str:
    return f"{n / 1e9:.1f} GB"


def check_map_size(height: int, width: int, source: str = "") -> None:
    """MapSizeError unless a `height` x `width` map fits: at most MAX_CELLS cells, and its
    estimated footprint (BYTES_PER_CELL per cell) within the available memory. `source`
    (a spec, a file) starts the message."""
    cells = int(height) * int(width)
    need = cells * BYTES_PER_CELL
    prefix = f"{source}: " if source else ""
    if cells > MAX_CELLS:
        raise MapSizeError(f"{prefix}{height}x{width} is {cells:,} cells, over the limit of "
                           f"{MAX_CELLS:,} cells (a run needs about {_gigabytes(need)} at "
                           f"{BYTES_PER_CELL} bytes per cell)")
    if need > _MEMORY_CHECK_BYTES:
        free = available_memory()
        if free is not None and need > free:
            raise MapSizeError(f"{prefix}{height}x{width} is {cells:,} cells and needs about "
                               f"{_gigabytes(need)} ({BYTES_PER_CELL} bytes per cell), but only "
                               f"{_gigabytes(free)} of memory is available")


def _check_file_size(path: str) -> None:
    """MapSizeError for a file too large to hold a map of MAX_CELLS cells, before reading it."""
    try:
        size = os.path.getsize(path)
    except OSError:
        return   # the read that follows reports it
    if size > _MAX_FILE_BYTES:
        raise MapSizeError(f"map file {path!r} is {size:,} bytes, more than a map of at most "
                           f"{MAX_CELLS:,} cells takes")


@dataclass(eq=False)   # numpy fields: identity equality, not an ambiguous element-wise one
class MapData:
    """A grid plus where starts and goals may go.

    `start_mask` / `goal_mask` are (H, W) bool arrays of cells where random starts / goals are
    allowed (always free cells). `fixed_starts` / `fixed_goals` map a POGEMA letter to the
    (row, col) of that agent's fixed start / goal; those cells are kept out of both masks.
    """
    grid: np.ndarray
    start_mask: np.ndarray = None
    goal_mask: np.ndarray = None
    fixed_starts: dict = field(default_factory=dict)
    fixed_goals: dict = field(default_factory=dict)
    name: str = ""

    def __post_init__(self):
        self.grid = _as_grid(self.grid)
        free = ~self.grid
        self.start_mask = free.copy() if self.start_mask is None else np.asarray(self.start_mask, bool) & free
        self.goal_mask = free.copy() if self.goal_mask is None else np.asarray(self.goal_mask, bool) & free
        if self.start_mask.shape != self.grid.shape or self.goal_mask.shape != self.grid.shape:
            raise ValueError("start_mask and goal_mask must have the grid's shape")

    @property
    def shape(self) -> tuple[int, int]:
        return self.grid.shape


def _as_grid(grid) -> np.ndarray:
    g = np.asarray(grid)
    if g.ndim != 2 or g.shape[0] == 0 or g.shape[1] == 0:
        raise ValueError(f"a grid must be a non-empty 2-D array, got shape {g.shape}")
    return np.ascontiguousarray(g.astype(bool, copy=False))


# ---------------------------------------------------------------------------------------------
# POGEMA map strings

def _split_rows(text: str, source: str) -> list[str]:
    rows = [line.strip() for line in text.splitlines()]
    while rows and not rows[0]:
        rows.pop(0)
    while rows and not rows[-1]:
        rows.pop()
    if not rows:
        raise ValueError(f"{source}: the map is empty")
    for i, row in enumerate(rows):
        if not row:
            raise ValueError(f"{source}: blank line {i} inside the map")
        if len(row) != len(rows[0]):
            raise ValueError(f"{source}: ragged map, row {i} has {len(row)} cells, row 0 has {len(rows[0])}")
    return rows


def _char_codes(rows: list[str]) -> np.ndarray:
    """(H, W) uint32 code points of equal-length rows, without a Python loop per cell."""
    return np.frombuffer("".join(rows).encode("utf-32-le"), dtype=np.uint32).reshape(len(rows), -1)


def parse_pogema_map(text: str, name: str = "") -> MapData:
    """Parse a POGEMA map string: '.' free, '#' obstacle, '@' free start-only, '$' free
    goal-only, '!' free but neither, a lowercase letter an agent's fixed start and the same
    letter in uppercase its goal. Surrounding whitespace on each line is ignored."""
    source = name or "POGEMA map"
    rows = _split_rows(text, source)
    h, w = len(rows), len(rows[0])
    check_map_size(h, w, source)
    chars = _char_codes(rows)
    grid = chars == ord("#")
    start_mask = np.zeros((h, w), bool)
    goal_mask = np.zeros((h, w), bool)
    for ch, (s_ok, g_ok) in _POGEMA_FREE.items():
        cells = chars == ord(ch)
        start_mask |= cells & s_ok
        goal_mask |= cells & g_ok
    known = grid | np.isin(chars, [ord(ch) for ch in _POGEMA_FREE])
    fixed_starts, fixed_goals = {}, {}
    for r, c in zip(*np.nonzero(~known)):
        ch = chr(chars[r, c])
        if not ("a" <= ch.lower() <= "z"):
            raise ValueError(f"{source}: unknown character {ch!r} at row {r}, col {c}")
        table = fixed_starts if ch.islower() else fixed_goals
        key = ch.lower()
        if key in table:
            kind = "start" if ch.islower() else "goal"
            raise ValueError(f"{source}: letter {ch!r} marks a second {kind} at row {r}, col {c} "
                             f"(first at {table[key]})")
        table[key] = (int(r), int(c))
    for key in sorted(set(fixed_starts) ^ set(fixed_goals)):
        if key in fixed_starts:
            raise ValueError(f"{source}: agent {key!r} has a start {fixed_starts[key]} but no goal {key.upper()!r}")
        raise ValueError(f"{source}: agent {key!r} has a goal {fixed_goals[key]} but no start {key!r}")
    return MapData(grid, start_mask, goal_mask, fixed_starts, fixed_goals, name)


def to_pogema_string(grid_or_map) -> str:
    """POGEMA map string of a grid ('.' / '#') or of a MapData (masks and letters kept)."""
    if isinstance(grid_or_map, MapData):
        md = grid_or_map
        out = np.full(md.grid.shape, "!", dtype="<U1")
        out[md.start_mask & md.goal_mask] = "."
        out[md.start_mask & ~md.goal_mask] = "@"
        out[~md.start_mask & md.goal_mask] = "$"
        out[md.grid] = "#"
        for key, (r, c) in md.fixed_starts.items():
            out[r, c] = key.lower()
        for key, (r, c) in md.fixed_goals.items():
            out[r, c] = key.upper()
        return "\n".join("".join(row) for row in out)
    return _render(_as_grid(grid_or_map), "#", ".")


def _render(grid: np.ndarray, blocked: str, free: str) -> str:
    """Rows of one character per cell joined by newlines, built as one byte buffer."""
    h, w = grid.shape
    buf = np.full((h, w + 1), ord("\n"), np.uint8)
    buf[:, :w] = np.where(grid, ord(blocked), ord(free))
    return buf.tobytes()[:-1].decode("ascii")


def write_pogema_map(path, grid_or_map) -> None:
    """Write a grid or MapData as a POGEMA map-string file (read back by `load_map`), atomically."""
    data = (to_pogema_string(grid_or_map) + "\n").encode()
    atomic_write(path, lambda f: f.write(data))


# ---------------------------------------------------------------------------------------------
# MovingAI .map files

def read_movingai_map(path) -> MapData:
    """Read a MovingAI `.map` file (header `type`, `height H`, `width W`, `map`, then H rows).
    '@', 'O', 'T', 'W' are blocked; '.', 'G', 'S' free."""
    path = os.fspath(path)
    _check_file_size(path)
    try:
        lines = read_bounded(path, "MovingAI map", _MAX_FILE_BYTES).decode().splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"cannot read MovingAI map {path!r}: {e}") from e
    header: dict[str, str] = {}
    i = 0
    while i < len(lines):
        line = lines[i].strip()
        i += 1
        if not line:
            continue
        if line.lower() == "map":
            break
        key, _, value = line.partition(" ")
        header[key.lower()] = value.strip()
    else:
        raise ValueError(f"{path}: MovingAI header has no 'map' line")
    for key in ("type", "height", "width"):
        if key not in header:
            raise ValueError(f"{path}: MovingAI header lacks its {key!r} line")
    try:
        h, w = int(header["height"]), int(header["width"])
    except ValueError:
        raise ValueError(f"{path}: bad height/width in header: {header['height']!r} x {header['width']!r}") from None
    if h <= 0 or w <= 0:
        raise ValueError(f"{path}: height and width must be positive, got {h} x {w}")
    check_map_size(h, w, path)
    rows = [line.rstrip("\r\n") for line in lines[i:]]
    while rows and not rows[-1].strip():
        rows.pop()
    if len(rows) != h:
        raise ValueError(f"{path}: header says height {h} but the map has {len(rows)} rows")
    rows = [row.rstrip() for row in rows]
    for r, row in enumerate(rows):
        if len(row) != w:
            raise ValueError(f"{path}: ragged map, row {r} has {len(row)} cells, header width is {w}")
    chars = _char_codes(rows)
    grid = np.isin(chars, [ord(ch) for ch in _MOVINGAI_BLOCKED])
    unknown = ~grid & ~np.isin(chars, [ord(ch) for ch in _MOVINGAI_FREE])
    if unknown.any():
        r, c = (int(v) for v in np.argwhere(unknown)[0])
        raise ValueError(f"{path}: unknown MovingAI character {chr(chars[r, c])!r} at row {r}, col {c}")
    return MapData(grid, name=os.path.basename(path))


def write_movingai_map(path, grid) -> None:
    """Write a grid as a MovingAI `.map` file ('.' free, '@' obstacle, `type octile`), atomically."""
    g = _as_grid(grid.grid if isinstance(grid, MapData) else grid)
    data = f"type octile\nheight {g.shape[0]}\nwidth {g.shape[1]}\nmap\n{_render(g, '@', '.')}\n".encode()
    atomic_write(path, lambda f: f.write(data))


# ---------------------------------------------------------------------------------------------
# Generators (seeded, deterministic)

def empty_grid(height: int, width: int) -> np.ndarray:
    h, w = _positive(height, "height"), _positive(width, "width")
    check_map_size(h, w)
    return np.zeros((h, w), bool)


def random_grid(height: int, width: int, density: float = 0.2, seed: int = 0) -> np.ndarray:
    """Independent obstacles with probability `density`; the same draw as POGEMA's random maps
    (a Binomial(1, density) array from numpy's default_rng(seed)), so the same seed gives
    POGEMA's map."""
    if not 0.0 <= density <= 1.0:
        raise ValueError(f"density must be in [0, 1], got {density}")
    h, w = _positive(height, "height"), _positive(width, "width")
    check_map_size(h, w)
    return np.random.default_rng(seed).binomial(1, density, (h, w)).astype(bool)


def maze_grid(height: int = 21, width: int = 21, corridor_width: int = 1, wall_width: int = 1,
              seed: int = 0, loops: float = 0.0) -> np.ndarray:
    """A maze (the `perfect-maze:` spec): randomized depth-first search over a lattice of
    rooms, plus optional loops.

    Rooms are `corridor_width` square and separated by walls `wall_width` thick; rows / columns
    left over at the bottom / right are walls. Every free cell is connected to every other.
    With `loops` = 0 the maze is perfect (one path between any two cells); otherwise that
    fraction of the remaining walls between neighbouring rooms is opened as well."""
    h, w = _positive(height, "height"), _positive(width, "width")
    check_map_size(h, w)
    cw, ww = _positive(corridor_width, "corridor width"), _positive(wall_width, "wall width")
    step = cw + ww
    nr, nc = (h + ww) // step, (w + ww) // step
    if nr < 1 or nc < 1:
        raise ValueError(f"maze {h}x{w} is too small for corridor width {cw} and wall width {ww}")
    if not 0.0 <= loops <= 1.0:
        raise ValueError(f"loops must be in [0, 1], got {loops}")
    grid = np.ones((h, w), bool)
    rng = np.random.default_rng(seed)
    visited = _maze_tree(nr, nc, rng)
    links = [((r, c), parent) for (r, c), parent in visited.items() if parent is not None]
    if loops > 0:
        tree = {frozenset(link) for link in links}
        walls = [((r, c), (r + dr, c + dc)) for r in range(nr) for c in range(nc)
                 for dr, dc in ((1, 0), (0, 1)) if r + dr < nr and c + dc < nc
                 and frozenset(((r, c), (r + dr, c + dc))) not in tree]
        opened = rng.random(len(walls)) < loops
        links += [wall for wall, o in zip(walls, opened) if o]
    for r, c in visited:
        grid[r * step:r * step + cw, c * step:c * step + cw] = False
    for (r, c), (pr, pc) in links:
        r0, r1 = min(r, pr) * step, max(r, pr) * step + cw
        c0, c1 = min(c, pc) * step, max(c, pc) * step + cw
        grid[r0:r1, c0:c1] = False
    return grid


# POGEMA-toolbox maze parameter ranges (MazeRangeSettings); `maze:HxW` samples the missing ones.
POGEMA_MAZE_DENSITY = (0.0, 1.0)
POGEMA_MAZE_COMPONENTS = (1, 8)
POGEMA_MAZE_GO_STRAIGHT = (0.75, 0.85)


def sample_pogema_maze_params(seed: int) -> dict:
    """obstacle_density, wall_components, go_straight drawn as POGEMA-toolbox's
    MazeRangeSettings.sample(seed) draws them (its width / height draws come first and are
    skipped here, since the spec fixes the size)."""
    rng = np.random.default_rng(seed)
    rng.integers(5, 10), rng.integers(5, 10)   # the toolbox's width, height draws
    density = float(rng.uniform(*POGEMA_MAZE_DENSITY))
    components = int(rng.integers(POGEMA_MAZE_COMPONENTS[0], POGEMA_MAZE_COMPONENTS[1] + 1))
    go_straight = float(rng.uniform(*POGEMA_MAZE_GO_STRAIGHT))
    return {"obstacle_density": density, "wall_components": components, "go_straight": go_straight}


def pogema_maze_grid(height: int = 21, width: int = 21, obstacle_density: float = 0.5,
                     wall_components: int = 4, go_straight: float = 0.8, seed: int = 0) -> np.ndarray:
    """A POGEMA-toolbox-style (PRIMAL-style) maze: random walls grown on a lattice, with loops
    and open areas, exactly `height` x `width`.

    The walls live on a frame one cell larger on every side (its ring is wall): frame cells at
    (even, even) are wall joints. `floor(frame area * obstacle_density / wall_components)` walls
    are grown, each from a random joint, taking `wall_components` 2-cell steps to a neighbouring
    joint (the joint and the cell between become wall; a step onto a joint that is already wall
    leaves the wall where it is). The first step's direction is uniform; later the previous
    direction is kept with weight `go_straight`, every other one (back included) weighs
    1 - go_straight. The ring is then cut off, as in the toolbox, so walls reach the edges.
    Cells at (even, even) of the result are never walls, and the free cells always form one
    connected component: a step never joins two walls, so every wall is a tree touching the
    ring at most once. For odd sizes this is the toolbox's generate_maze(width, height, ...,
    seed) draw for draw (same numpy stream). An even size (where the toolbox returns one more)
    is generated one smaller and padded with a free last row / column: cropping a larger maze
    instead would turn walls that ended next to the cut into full separators.
    """
    h, w = _positive(height, "height"), _positive(width, "width")
    check_map_size(h, w)
    if not 0.0 <= obstacle_density <= 1.0:
        raise ValueError(f"obstacle density must be in [0, 1], got {obstacle_density}")
    comps = _positive(wall_components, "wall components")
    if not 0.0 <= go_straight <= 1.0:
        raise ValueError(f"go_straight must be in [0, 1], got {go_straight}")
    oh, ow = h - 1 + h % 2, w - 1 + w % 2          # the odd size actually generated
    fh, fw = oh + 2, ow + 2
    frame = np.zeros((fh, fw), bool)
    frame[0, :] = frame[-1, :] = frame[:, 0] = frame[:, -1] = True
    rng = np.random.default_rng(seed)
    walls = int(fh * fw * obstacle_density // comps)
    for _ in range(walls):
        x = int(rng.integers(0, fw // 2)) * 2
        y = int(rng.integers(0, fh // 2)) * 2
        frame[y, x] = True
        direction = (0, 0)
        for _ in range(comps):
            y, x, direction = _grow_wall_step(frame, y, x, direction, go_straight, rng)
    grid = np.zeros((h, w), bool)
    grid[:oh, :ow] = frame[1:-1, 1:-1]
    return grid


def _grow_wall_step(frame, y, x, direction, go_straight, rng):
    """One step of a growing wall from joint (y, x); returns the new joint and direction."""
    fh, fw = frame.shape
    options = []
    if x > 1:
        options.append((0, -2))
    if x < fw - 2:
        options.append((0, 2))
    if y > 1:
        options.append((-2, 0))
    if y < fh - 2:
        options.append((2, 0))
    weights = [go_straight if d == direction else 1.0 - go_straight for d in options]
    total = sum(weights)
    if total == 0.0 or all(wt == go_straight for wt in weights):
        # no previous direction yet, or go_straight = 1 at an edge that blocks the way ahead
        weights = [1.0 / len(options)] * len(options)
    else:
        weights = [wt / total for wt in weights]
    # Generator.choice(n, p=weights): one uniform draw against the normalised cumulative
    # weights (plain floats, summed in order, give numpy's cumsum bit for bit)
    cdf, acc = [], 0.0
    for wt in weights:
        acc += wt
        cdf.append(acc)
    u = rng.random()
    pick = sum(1 for c in cdf if c / acc <= u)   # searchsorted(..., side="right")
    dy, dx = options[min(pick, len(options) - 1)]
    ny, nx = y + dy, x + dx
    if frame[ny, nx]:
        return y, x, (dy, dx)
    frame[ny, nx] = True
    frame[y + dy // 2, x + dx // 2] = True
    return ny, nx, (dy, dx)


def _maze_tree(nr: int, nc: int, rng) -> dict:
    """Spanning tree of the nr x nc room lattice by iterative randomized DFS: room -> parent."""
    parent = {(0, 0): None}
    stack = [(0, 0)]
    moves = ((-1, 0), (1, 0), (0, -1), (0, 1))
    while stack:
        r, c = stack[-1]
        options = [(r + dr, c + dc) for dr, dc in moves
                   if 0 <= r + dr < nr and 0 <= c + dc < nc and (r + dr, c + dc) not in parent]
        if not options:
            stack.pop()
            continue
        nxt = options[int(rng.integers(len(options)))]
        parent[nxt] = (r, c)
        stack.append(nxt)
    return parent


def warehouse_map(shelf_rows: int = 6, shelves_per_row: int = 5, shelf_width: int = 6,
                  shelf_height: int = 2, horizontal_gap: int = 1, vertical_gap: int = 3,
                  side_gap: int = 6) -> MapData:
    """A warehouse: a lattice of shelf blocks (obstacles) between aisles.

    Goals are allowed only on free cells directly above or below a shelf; starts only in the
    `side_gap`-wide left and right bands, minus their innermost column (kept free as a lane
    along the shelves). The defaults give the 33 x 46 shape of the MAPF-GPT papers'
    warehouse (6 rows of 5 shelves, 6 x 2 each)."""
    for value, what in ((shelf_rows, "shelf rows"), (shelves_per_row, "shelves per row"),
                        (shelf_width, "shelf width"), (shelf_height, "shelf height"),
                        (horizontal_gap, "horizontal gap"), (vertical_gap, "vertical gap"),
                        (side_gap, "side gap")):
        _positive(value, what)
    h = vertical_gap * (shelf_rows + 1) + shelf_height * shelf_rows
    w = 2 * side_gap + shelf_width * shelves_per_row + horizontal_gap * (shelves_per_row - 1)
    check_map_size(h, w, f"warehouse of {shelf_rows}x{shelves_per_row} shelves")
    grid = np.zeros((h, w), bool)
    for i in range(shelf_rows):
        r0 = vertical_gap * (i + 1) + shelf_height * i
        for j in range(shelves_per_row):
            c0 = side_gap + j * (shelf_width + horizontal_gap)
            grid[r0:r0 + shelf_height, c0:c0 + shelf_width] = True
    free = ~grid
    goal_mask = np.zeros_like(grid)
    goal_mask[:-1] |= grid[1:]
    goal_mask[1:] |= grid[:-1]
    goal_mask &= free
    start_mask = np.zeros_like(grid)
    band = max(side_gap - 1, 1)
    start_mask[:, :band] = True
    start_mask[:, w - band:] = True
    start_mask &= free
    return MapData(grid, start_mask, goal_mask, name=f"warehouse-{shelf_rows}x{shelves_per_row}")


def _positive(value, what: str) -> int:
    v = int(value)
    if v != value or v <= 0:
        raise ValueError(f"{what} must be a positive integer, got {value!r}")
    return v


# ---------------------------------------------------------------------------------------------
# Connected components

@njit(cache=True)
def _label_components(free: np.ndarray, labels: np.ndarray, queue: np.ndarray) -> int:
    h, w = free.shape
    count = 0
    for start in range(h * w):
        sr, sc = start // w, start % w
        if not free[sr, sc] or labels[sr, sc] >= 0:
            continue
        labels[sr, sc] = count
        queue[0] = start
        head, tail = 0, 1
        while head < tail:
            cell = queue[head]
            head += 1
            r, c = cell // w, cell % w
            if r > 0 and free[r - 1, c] and labels[r - 1, c] < 0:
                labels[r - 1, c] = count
                queue[tail] = cell - w
                tail += 1
            if r + 1 < h and free[r + 1, c] and labels[r + 1, c] < 0:
                labels[r + 1, c] = count
                queue[tail] = cell + w
                tail += 1
            if c > 0 and free[r, c - 1] and labels[r, c - 1] < 0:
                labels[r, c - 1] = count
                queue[tail] = cell - 1
                tail += 1
            if c + 1 < w and free[r, c + 1] and labels[r, c + 1] < 0:
                labels[r, c + 1] = count
                queue[tail] = cell + 1
                tail += 1
        count += 1
    return count


def connected_components(grid) -> tuple[np.ndarray, int]:
    """4-connected components of the free cells: (labels int32 (H, W), count). Obstacles are
    -1; components are numbered 0.. in row-major order of their first cell."""
    g = _as_grid(grid.grid if isinstance(grid, MapData) else grid)
    labels = np.full(g.shape, -1, dtype=np.int32)
    count = _label_components(~g, labels, np.empty(g.size, dtype=np.int64))
    return labels, int(count)


# ---------------------------------------------------------------------------------------------
# Specs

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
        raise ValueError(f"map spec {spec!r}: bad {what} {text!r} (expected HxW or N)") from None
    if h <= 0 or w <= 0:
        raise ValueError(f"map spec {spec!r}: {what} {text!r} must be positive")
    return h, w


def _parse_number(text: str, spec: str, what: str, kind=float):
    try:
        return kind(text)
    except ValueError:
        raise ValueError(f"map spec {spec!r}: bad {what} {text!r}") from None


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
        raise ValueError(f"map spec {spec!r}: too many fields for {kind!r} "
                         f"(at most {limits[kind]} after the name)")
    if kind == "random":
        h, w = _parse_size(args[0], spec) if args else (20, 20)
        density = _parse_number(args[1], spec, "density") if len(args) > 1 else 0.2
        if not 0.0 <= density <= 1.0:
            raise ValueError(f"map spec {spec!r}: density {args[1]!r} must be in [0, 1]")
        return MapData(random_grid(h, w, density, seed), name=spec)
    if kind == "maze":
        h, w = _parse_size(args[0], spec) if args else (21, 21)
        check_map_size(h, w)   # before the try below turns it into a plain ValueError
        params = sample_pogema_maze_params(seed)
        for i, (key, what, cast) in enumerate((("obstacle_density", "density", float),
                                               ("wall_components", "wall components", int),
                                               ("go_straight", "go_straight", float)), start=1):
            if len(args) > i:
                params[key] = _parse_number(args[i], spec, what, cast)
        try:
            return MapData(pogema_maze_grid(h, w, seed=seed, **params), name=spec)
        except ValueError as e:
            raise ValueError(f"map spec {spec!r}: {e}") from None
    if kind == "perfect-maze":
        h, w = _parse_size(args[0], spec) if args else (21, 21)
        check_map_size(h, w)
        cw = _parse_number(args[1], spec, "corridor width", int) if len(args) > 1 else 1
        ww = _parse_number(args[2], spec, "wall width", int) if len(args) > 2 else 1
        loops = _parse_number(args[3], spec, "loop fraction") if len(args) > 3 else 0.0
        try:
            return MapData(maze_grid(h, w, cw, ww, seed, loops), name=spec)
        except ValueError as e:
            raise ValueError(f"map spec {spec!r}: {e}") from None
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
        raise ValueError(f"map spec must be a non-empty string, got {spec!r}")
    spec = spec.strip()
    if spec.split(":")[0].lower() in GENERATORS:
        return _from_spec(spec, seed)
    return _load_file(spec)


def _load_file(path: str) -> MapData:
    if not os.path.isfile(path):
        raise ValueError(f"map spec {path!r} is neither a generator ({', '.join(GENERATORS)}) "
                         f"nor an existing file")
    _check_file_size(path)
    try:
        text = read_bounded(path, "map file", _MAX_FILE_BYTES).decode()
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"cannot read map file {path!r}: {e}") from e
    first = next((line.strip() for line in text.splitlines() if line.strip()), "")
    if first.lower().startswith("type"):
        return read_movingai_map(path)
    if path.lower().endswith(".map"):
        raise ValueError(f"{path}: a .map file must start with the MovingAI 'type/height/width/map' header")
    return parse_pogema_map(text, name=os.path.basename(path))
