"""Map files: POGEMA map strings and MovingAI `.map` files, read and written.

A file whose first non-blank line starts with `type` (the MovingAI `type/height/width/map`
header) is read as MovingAI; every other file as a POGEMA map string. The two formats disagree
about '@' (POGEMA: a free start-only cell, MovingAI: an obstacle), so the format is never guessed
from the map characters; a `.map` file without the MovingAI header is an error.
"""
from __future__ import annotations

import os

import numpy as np

from mapf_gpt_core.errors import MapError
from mapf_gpt_core.fileio import atomic_write, read_bounded
from mapf_gpt_core.maps.data import MapData, as_grid
from mapf_gpt_core.maps.limits import MAX_FILE_BYTES, check_file_size, check_map_size

# POGEMA map-string characters (lowercase / uppercase letters are handled separately).
_POGEMA_FREE = {".": (True, True), "@": (True, False), "$": (False, True), "!": (False, False)}
_MOVINGAI_FREE = set(".GS")
_MOVINGAI_BLOCKED = set("@OTW")


# ---------------------------------------------------------------------------------------------
# POGEMA map strings

def _split_rows(text: str, source: str) -> list[str]:
    rows = [line.strip() for line in text.splitlines()]
    while rows and not rows[0]:
        rows.pop(0)
    while rows and not rows[-1]:
        rows.pop()
    if not rows:
        raise MapError(f"{source}: the map is empty")
    for i, row in enumerate(rows):
        if not row:
            raise MapError(f"{source}: blank line {i} inside the map")
        if len(row) != len(rows[0]):
            raise MapError(f"{source}: ragged map, row {i} has {len(row)} cells, row 0 has {len(rows[0])}")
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
            raise MapError(f"{source}: unknown character {ch!r} at row {r}, col {c}")
        table = fixed_starts if ch.islower() else fixed_goals
        key = ch.lower()
        if key in table:
            kind = "start" if ch.islower() else "goal"
            raise MapError(f"{source}: letter {ch!r} marks a second {kind} at row {r}, col {c} "
                           f"(first at {table[key]})")
        table[key] = (int(r), int(c))
    for key in sorted(set(fixed_starts) ^ set(fixed_goals)):
        if key in fixed_starts:
            raise MapError(f"{source}: agent {key!r} has a start {fixed_starts[key]} but no goal {key.upper()!r}")
        raise MapError(f"{source}: agent {key!r} has a goal {fixed_goals[key]} but no start {key!r}")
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
    return _render(as_grid(grid_or_map), "#", ".")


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
    check_file_size(path)
    try:
        lines = read_bounded(path, "MovingAI map", MAX_FILE_BYTES).decode().splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise MapError(f"cannot read MovingAI map {path!r}: {e}") from e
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
        raise MapError(f"{path}: MovingAI header has no 'map' line")
    for key in ("type", "height", "width"):
        if key not in header:
            raise MapError(f"{path}: MovingAI header lacks its {key!r} line")
    try:
        h, w = int(header["height"]), int(header["width"])
    except ValueError:
        raise MapError(f"{path}: bad height/width in header: {header['height']!r} x {header['width']!r}") from None
    if h <= 0 or w <= 0:
        raise MapError(f"{path}: height and width must be positive, got {h} x {w}")
    check_map_size(h, w, path)
    rows = [line.rstrip("\r\n") for line in lines[i:]]
    while rows and not rows[-1].strip():
        rows.pop()
    if len(rows) != h:
        raise MapError(f"{path}: header says height {h} but the map has {len(rows)} rows")
    rows = [row.rstrip() for row in rows]
    for r, row in enumerate(rows):
        if len(row) != w:
            raise MapError(f"{path}: ragged map, row {r} has {len(row)} cells, header width is {w}")
    chars = _char_codes(rows)
    grid = np.isin(chars, [ord(ch) for ch in _MOVINGAI_BLOCKED])
    unknown = ~grid & ~np.isin(chars, [ord(ch) for ch in _MOVINGAI_FREE])
    if unknown.any():
        r, c = (int(v) for v in np.argwhere(unknown)[0])
        raise MapError(f"{path}: unknown MovingAI character {chr(chars[r, c])!r} at row {r}, col {c}")
    return MapData(grid, name=os.path.basename(path))


def write_movingai_map(path, grid) -> None:
    """Write a grid as a MovingAI `.map` file ('.' free, '@' obstacle, `type octile`), atomically."""
    g = as_grid(grid.grid if isinstance(grid, MapData) else grid)
    data = f"type octile\nheight {g.shape[0]}\nwidth {g.shape[1]}\nmap\n{_render(g, '@', '.')}\n".encode()
    atomic_write(path, lambda f: f.write(data))


# ---------------------------------------------------------------------------------------------
# Either, by the file's header

def read_map_file(path: str) -> MapData:
    """A map file, MovingAI when its first non-blank line starts with `type`, else a POGEMA map
    string (a `.map` file without that header is refused)."""
    check_file_size(path)
    try:
        text = read_bounded(path, "map file", MAX_FILE_BYTES).decode()
    except (OSError, UnicodeDecodeError) as e:
        raise MapError(f"cannot read map file {path!r}: {e}") from e
    first = next((line.strip() for line in text.splitlines() if line.strip()), "")
    if first.lower().startswith("type"):
        return read_movingai_map(path)
    if path.lower().endswith(".map"):
        raise MapError(f"{path}: a .map file must start with the MovingAI 'type/height/width/map' header")
    return parse_pogema_map(text, name=os.path.basename(path))
