"""Seeded, deterministic map generators: empty, random (POGEMA's), perfect mazes, POGEMA-toolbox
mazes and warehouses."""
from __future__ import annotations

import numpy as np

from mapf_gpt_core.errors import MapError
from mapf_gpt_core.maps.data import MapData
from mapf_gpt_core.maps.limits import check_map_size


def empty_grid(height: int, width: int) -> np.ndarray:
    h, w = _positive(height, "height"), _positive(width, "width")
    check_map_size(h, w)
    return np.zeros((h, w), bool)


def random_grid(height: int, width: int, density: float = 0.2, seed: int = 0) -> np.ndarray:
    """Independent obstacles with probability `density`; the same draw as POGEMA's random maps
    (a Binomial(1, density) array from numpy's default_rng(seed)), so the same seed gives
    POGEMA's map."""
    if not 0.0 <= density <= 1.0:
        raise MapError(f"density must be in [0, 1], got {density}")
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
        raise MapError(f"maze {h}x{w} is too small for corridor width {cw} and wall width {ww}")
    if not 0.0 <= loops <= 1.0:
        raise MapError(f"loops must be in [0, 1], got {loops}")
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
        raise MapError(f"obstacle density must be in [0, 1], got {obstacle_density}")
    comps = _positive(wall_components, "wall components")
    if not 0.0 <= go_straight <= 1.0:
        raise MapError(f"go_straight must be in [0, 1], got {go_straight}")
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
        raise MapError(f"{what} must be a positive integer, got {value!r}")
    return v
