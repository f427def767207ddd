"""Grid maps. A grid is a 2-D bool numpy array, True = obstacle, indexed (row, col).

One idea per module; this package names the public ones:

| module | what |
| --- | --- |
| `maps.limits` | the size limits (`MAX_CELLS`, `BYTES_PER_CELL`, `check_map_size`) |
| `maps.data` | `MapData`: a grid plus start / goal masks and fixed POGEMA letters |
| `maps.formats` | POGEMA map strings and MovingAI `.map` files, read and written |
| `maps.generators` | seeded generators: random, POGEMA-toolbox maze, perfect maze, warehouse, empty |
| `maps.components` | 4-connected components of the free cells |
| `maps.spec` | `load_map(spec, seed)`: a generator spec or a map file (the spec table is there) |
"""
from mapf_gpt_core.errors import MapError, MapSizeError
from mapf_gpt_core.maps.components import connected_components
from mapf_gpt_core.maps.data import MapData
from mapf_gpt_core.maps.formats import (parse_pogema_map, read_map_file, read_movingai_map,
                                        to_pogema_string, write_movingai_map, write_pogema_map)
from mapf_gpt_core.maps.generators import (POGEMA_MAZE_COMPONENTS, POGEMA_MAZE_DENSITY,
                                           POGEMA_MAZE_GO_STRAIGHT, empty_grid, maze_grid,
                                           pogema_maze_grid, random_grid,
                                           sample_pogema_maze_params, warehouse_map)
from mapf_gpt_core.maps.limits import BYTES_PER_CELL, MAX_CELLS, available_memory, check_map_size
from mapf_gpt_core.maps.spec import GENERATORS, load_map

__all__ = ["BYTES_PER_CELL", "GENERATORS", "MAX_CELLS", "POGEMA_MAZE_COMPONENTS",
           "POGEMA_MAZE_DENSITY", "POGEMA_MAZE_GO_STRAIGHT", "MapData", "MapError", "MapSizeError",
           "available_memory", "check_map_size", "connected_components", "empty_grid", "load_map",
           "maze_grid", "parse_pogema_map", "pogema_maze_grid", "random_grid", "read_map_file",
           "read_movingai_map", "sample_pogema_maze_params", "to_pogema_string",
           "warehouse_map", "write_movingai_map", "write_pogema_map"]
