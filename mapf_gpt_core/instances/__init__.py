"""MAPF instances: a grid plus one start and one goal per agent.

One idea per module: `instances.instance` (Instance and its checks), `instances.scen`
(MovingAI .scen I/O), `instances.samplers` (seeded placement), `instances.make`
(`make_instance`, what the commands use); this package names the public ones.

`generate_instance` samples distinct starts and distinct goals, each goal in its start's
connected component (optionally within a BFS distance), honouring a MapData's start / goal
masks and fixed POGEMA letters. On plain maps without a distance limit it is POGEMA's own
placement, so a seeded POGEMA random map and instance are reproduced exactly (checked against
the fixtures). Everything is vectorized or compiled: a million agents within distance
64 on an empty 2048 x 2048 map take under two seconds, validation included.

MovingAI `.scen` files (`version 1`, then one tab-separated line per agent: bucket, map, map
width, map height, start_x, start_y, goal_x, goal_y, optimal length) are read and written;
x is the column and y the row.
"""
from mapf_gpt_core.errors import InstanceError
from mapf_gpt_core.instances.instance import Instance, check_cells, check_distinct
from mapf_gpt_core.instances.make import check_agent_count, make_instance
from mapf_gpt_core.instances.samplers import generate_instance, pair_distances, pogema_positions
from mapf_gpt_core.instances.scen import MAX_SCEN_BYTES, ScenData, read_scen, write_scen

__all__ = ["MAX_SCEN_BYTES", "Instance", "InstanceError", "ScenData", "check_agent_count", "check_cells", "check_distinct",
           "generate_instance", "make_instance", "pair_distances", "pogema_positions",
           "read_scen", "write_scen"]
