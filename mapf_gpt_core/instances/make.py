"""`make_instance`: the instance of the command-line options --map / --scen / --agents / --seed."""
from __future__ import annotations

import os

import numpy as np

from mapf_gpt_core.errors import InstanceError
from mapf_gpt_core.instances.instance import Instance
from mapf_gpt_core.instances.samplers import generate_instance
from mapf_gpt_core.instances.scen import read_scen
from mapf_gpt_core.maps.limits import MAX_CELLS
from mapf_gpt_core.maps.spec import load_map


def check_agent_count(num_agents) -> int:
    """InstanceError unless `num_agents` is an integer from 1 to MAX_CELLS (no map has more free
    cells), checked before any array is sized by it."""
    if isinstance(num_agents, bool) or not isinstance(num_agents, (int, np.integer)):
        raise InstanceError(f"the number of agents must be an integer, got {num_agents!r}")
    if not 1 <= int(num_agents) <= MAX_CELLS:
        raise InstanceError(f"the number of agents must be from 1 to {MAX_CELLS:,} (the most cells a "
                            f"map may have), got {int(num_agents):,}")
    return int(num_agents)


def make_instance(map_spec, num_agents: int, seed: int = 0, scen=None, max_distance: int | None = None) -> Instance:
    """What every CLI uses for --map / --scen / --agents / --seed.

    With `scen`, the first `num_agents` agents of that file on `map_spec` (or, when `map_spec`
    is None, on the map file the scen names, looked up beside the scen). Without, a generated
    instance on `load_map(map_spec, seed)`. `num_agents` None: every agent line of the scen."""
    if num_agents is not None or scen is None:
        check_agent_count(num_agents)
    if scen is not None:
        data = read_scen(scen, num_agents)
        if map_spec is None:
            # The scen's map column may carry a folder; try it beside the scen, then the bare name.
            folder = os.path.dirname(os.fspath(scen))
            tries = [os.path.join(folder, data.map_file), os.path.join(folder, os.path.basename(data.map_file))]
            map_spec = next((t for t in tries if os.path.isfile(t)), None)
            if map_spec is None:
                raise InstanceError(f"scen {os.fspath(scen)!r} names map {data.map_file!r}, not found beside it "
                                    f"(pass the map explicitly)")
        md = load_map(map_spec, seed)
        h, w = md.grid.shape
        if (data.map_width, data.map_height) != (w, h):
            raise InstanceError(f"scen {os.fspath(scen)!r} is for a {data.map_width}x{data.map_height} "
                                f"(width x height) map but the map is {w}x{h}")
        return Instance(md.grid, data.starts, data.goals, name=os.path.basename(os.fspath(scen)))
    if map_spec is None:
        raise InstanceError("need a map spec or a scen file")
    md = load_map(map_spec, seed)
    return generate_instance(md, num_agents, seed, max_distance=max_distance)
