"""MovingAI `.scen` files (`version 1`, then one tab-separated line per agent: bucket, map, map
width, map height, start_x, start_y, goal_x, goal_y, optimal length), read and written; x is
the column and y the row."""
from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np

from mapf_gpt_core.errors import InstanceError
from mapf_gpt_core.fileio import atomic_write, read_bounded
from mapf_gpt_core.instances.instance import Instance
from mapf_gpt_core.instances.samplers import pair_distances

# .scen columns after the map name, and the bound on the integer ones (cells are int32 elsewhere)
_SCEN_COLUMNS = ("bucket", "map width", "map height", "start_x", "start_y", "goal_x", "goal_y", "optimal")
_SCEN_INT_LIMIT = 2 ** 31
# The largest .scen read: a regular file of at most this many bytes (a MovingAI line is about
# 40 bytes, so this is millions of agents); checked before a byte is read.
MAX_SCEN_BYTES = 256 << 20


@dataclass(eq=False)   # numpy fields: identity equality, not an ambiguous element-wise one
class ScenData:
    """What a `.scen` file holds: the map file named in it, starts / goals (N, 2) (row, col),
    the optimal lengths (N,) float, plus the bucket and map size columns."""
    map_file: str
    starts: np.ndarray
    goals: np.ndarray
    optimal: np.ndarray
    buckets: np.ndarray = field(default=None, repr=False)
    map_width: int = 0
    map_height: int = 0


def read_scen(path, num_agents: int | None = None) -> ScenData:
    """Read a MovingAI `.scen`; with `num_agents`, only its first N agent lines."""
    path = os.fspath(path)
    try:
        lines = read_bounded(path, "scen file", MAX_SCEN_BYTES).decode().splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise InstanceError(f"cannot read scen file {path!r}: {e}") from e
    body = [(i + 1, line) for i, line in enumerate(lines) if line.strip()]
    if body and body[0][1].strip().lower().startswith("version"):
        body = body[1:]
    if num_agents is not None:
        if num_agents < 1:
            raise InstanceError(f"num_agents must be positive, got {num_agents}")
        if num_agents > len(body):
            raise InstanceError(f"{path}: asked for {num_agents} agents but the scen has only {len(body)}")
        body = body[:num_agents]
    if not body:
        raise InstanceError(f"{path}: the scen has no agent lines")
    rows = np.empty((len(body), 8), np.float64)
    map_file, size = None, None
    for k, (lineno, line) in enumerate(body):
        parts = line.split("\t") if "\t" in line else line.split()
        if len(parts) != 9:
            raise InstanceError(f"{path}:{lineno}: expected 9 columns (bucket, map, width, height, "
                                f"start_x, start_y, goal_x, goal_y, optimal), got {len(parts)}")
        texts = [parts[0]] + parts[2:]
        try:
            vals = [float(p) for p in texts]
        except ValueError:
            raise InstanceError(f"{path}:{lineno}: non-numeric column in {line!r}") from None
        for name, text, v in zip(_SCEN_COLUMNS, texts, vals):
            if not math.isfinite(v):
                raise InstanceError(f"{path}:{lineno}: {name} {text!r} is not a finite number")
            if name != "optimal" and abs(v) >= _SCEN_INT_LIMIT:
                raise InstanceError(f"{path}:{lineno}: {name} {text!r} is out of range "
                                    f"(at most {_SCEN_INT_LIMIT - 1:,})")
        if any(v != int(v) for v in vals[1:7]):
            raise InstanceError(f"{path}:{lineno}: size and coordinates must be integers")
        if map_file is None:
            map_file, size = parts[1], (int(vals[1]), int(vals[2]))
        elif (int(vals[1]), int(vals[2])) != size:
            raise InstanceError(f"{path}:{lineno}: map size {int(vals[1])}x{int(vals[2])} differs "
                                f"from the first line's {size[0]}x{size[1]}")
        rows[k] = vals
    starts = rows[:, [4, 3]].astype(np.int64)   # (row, col) = (y, x)
    goals = rows[:, [6, 5]].astype(np.int64)
    return ScenData(map_file, starts, goals, rows[:, 7].copy(), rows[:, 0].astype(np.int64),
                    size[0], size[1])


def write_scen(path, instance: Instance, map_file: str, optimal=None, bucket_size: int = 10) -> None:
    """Write a MovingAI `.scen` (`version 1`). `optimal` defaults to each agent's single-agent
    BFS distance; the bucket of agent i is i // bucket_size. Written atomically."""
    h, w = instance.grid.shape
    if optimal is None:
        optimal = pair_distances(instance.grid, instance.starts, instance.goals)
    optimal = np.asarray(optimal, dtype=np.float64)
    lines = ["version 1"]
    name = os.path.basename(os.fspath(map_file))
    for i, ((sr, sc), (gr, gc), opt) in enumerate(zip(instance.starts.tolist(), instance.goals.tolist(),
                                                      optimal.tolist())):
        opt_s = str(int(opt)) if opt == int(opt) else repr(opt)
        lines.append(f"{i // bucket_size}\t{name}\t{w}\t{h}\t{sc}\t{sr}\t{gc}\t{gr}\t{opt_s}")
    data = ("\n".join(lines) + "\n").encode()
    atomic_write(path, lambda f: f.write(data))
