"""`mapf-gpt simulate`: one episode with the shortest-path-and-wait baseline (no model).

Every agent steps along a shortest path to its goal and waits when the next cell is occupied;
collisions follow POGEMA's soft rules with on_target="nothing". Prints POGEMA's metrics
(ISR, CSR, SoC, makespan, episode length) and optionally writes them, with the instance and
the trajectory, to a JSON file.
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass

from mapf_gpt_core.commands.options import DEFAULT_MAP, add_instance_arguments, format_metrics
from mapf_gpt_core.commands.outputs import check_outputs
from mapf_gpt_core.config import add_options, option
from mapf_gpt_core.errors import OptionError
from mapf_gpt_core.fileio import atomic_write_json

DESCRIPTION = __doc__


def add_arguments(parser) -> None:
    add_instance_arguments(parser, seed_help="seed of the map generator and of the instance sampling")
    add_options(parser, SimulateOutputs)


@dataclass
class SimulateOutputs:
    """What `mapf-gpt simulate` writes besides its summary."""

    output: str | None = option(None, "write metrics, instance and trajectory to this JSON file")
    no_trajectory: bool = option(False, "leave the (T+1, N, 2) trajectory out of --output (and do "
                                 "not keep it in memory)")
    quiet: bool = option(False, "no progress bar")


def main(args) -> int:
    from tqdm import tqdm

    from mapf_gpt_core.baseline import ShortestPathPolicy
    from mapf_gpt_core.instances import make_instance
    from mapf_gpt_core.simulator import Simulator

    if args.max_steps < 1:
        raise OptionError("--max-steps must be at least 1")
    check_outputs(files={"--output": args.output}, inputs={"--map": args.map, "--scen": args.scen})
    map_spec = args.map
    if map_spec is None and args.scen is None:
        map_spec = DEFAULT_MAP
    inst = make_instance(map_spec, args.agents, args.seed, scen=args.scen, max_distance=args.max_distance)
    keep = args.output is not None and not args.no_trajectory
    sim = Simulator(inst.grid, inst.starts, inst.goals, args.max_steps, keep_history=keep)
    policy = ShortestPathPolicy(inst.grid, inst.goals)
    t0 = time.perf_counter()
    # The bar only appears for long episodes on a terminal (tqdm hides it off a TTY).
    long_episode = inst.num_agents * args.max_steps >= 200_000
    with tqdm(total=args.max_steps, unit="step", disable=args.quiet or not long_episode or None,
              file=sys.stderr, leave=False) as bar:
        while not sim.done:
            sim.step(policy.act_from_positions(sim.positions))
            bar.update(1)
    wall = time.perf_counter() - t0
    metrics = sim.metrics()
    h, w = inst.grid.shape
    source = f"map {map_spec}" if map_spec is not None else "the map"
    if args.scen is not None:
        source += f" with scen {args.scen}"
    print(f"{source} ({h}x{w}), {inst.num_agents} agents, seed {args.seed}, "
          f"{'terminated' if sim.terminated else 'truncated'} after {sim.step_count} steps "
          f"in {wall:.3f} s")
    print(format_metrics(metrics))
    if args.output is not None:
        record = {
            "map": map_spec, "scen": args.scen, "seed": args.seed, "num_agents": inst.num_agents,
            "max_steps": args.max_steps, "policy": "shortest_path_baseline",
            "metrics": metrics, "terminated": sim.terminated, "truncated": sim.truncated,
            "wall_s": wall, "height": h, "width": w,
            "starts": inst.starts.tolist(), "goals": inst.goals.tolist(),
        }
        if keep:
            record["trajectory"] = sim.history.tolist()
        atomic_write_json(args.output, record, indent=None)
        print(f"wrote {args.output}")
    return 0
