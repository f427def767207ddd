"""`mapf-gpt solve`: solve one instance with the expert (LaCAM* by default, or LaCAM, PIBT),
or with LaCAM over the policy's preferences (lacam-policy: CS-PIBT ranked by the policy's
probabilities as LaCAM's configuration generator; --weights, --shield-ranking/-weight/-order).

The instance is a MovingAI .scen on its map, or agents sampled on a map (generator spec, POGEMA
map file or MovingAI .map). Prints a summary table and optionally writes the plan to JSON:
status, soc (literature: last arrival), pogema_soc (what POGEMA's metrics report for the
plan), makespan, lower_bound (sum of shortest distances), time_to_first_solution, runtime
(seconds) and paths (per agent, one [row, col] per step).

Exit status: 0 solved; 1 no full plan within the limits (the partial plan is still written);
2 bad input (unreadable file, bad options) or an output that cannot be written (checked before
the solve, and the write itself); 3 the instance has no solution.
"""
from __future__ import annotations

import sys
from dataclasses import dataclass

from mapf_gpt_core.commands.options import DEFAULT_AGENTS, DEFAULT_MAP, add_instance_arguments, format_table
from mapf_gpt_core.commands.outputs import check_outputs
from mapf_gpt_core.config import add_options, option
from mapf_gpt_core.errors import OptionError
from mapf_gpt_core.fileio import atomic_write_json
from mapf_gpt_core.shield import ShieldConfig

DESCRIPTION = __doc__


def add_arguments(parser) -> None:
    add_instance_arguments(parser, seed_help="seed of the map generator, the instance sampling and the solver",
                           agents_default=None, max_steps=False,
                           agents_help=f"number of agents (default: every scen line, or {DEFAULT_AGENTS} sampled)")
    add_options(parser, SolveOptions, skip=("weights", "device"))
    g = parser.add_argument_group("lacam-policy")
    add_options(g, SolveOptions, only=("weights", "device"))
    add_options(g, ShieldConfig, skip=("shield", "shield_distances", "shield_seed"))


@dataclass
class SolveOptions:
    """`mapf-gpt solve`'s own options (the instance ones are InstanceOptions)."""

    time_limit: float = option(2.0, "seconds for the whole solve; LaCAM* returns its best plan at "
                               "the limit")
    algorithm: str = option(
        "lacam*", "lacam*: anytime (LaCAM* then LNS refinement until the limit); lacam: first "
        "solution of LaCAM; pibt: PIBT steps alone (fast, incomplete); lacam-policy: LaCAM's "
        "first solution with CS-PIBT over the policy (--weights) as configuration generator "
        "(complete, one policy call per expanded configuration)",
        choices=["lacam*", "lacam", "pibt", "lacam-policy"])
    max_steps: int | None = option(None, "longest plan allowed (an episode's max_episode_steps); "
                                   "longer plans are cut and reported as status timeout")
    output: str | None = option(None, "write the result and the paths to this JSON file")
    weights: str | None = option(None, "checkpoint of the policy (default: the shipped "
                                 "weights/default.pt)")
    device: str = option("cpu", "torch device of the policy")


def _solve_with_policy(args, inst):
    """The Solution of lacam-policy (OptionError / CheckpointError for bad ranking options or
    weights)."""
    from mapf_gpt_core.commands.options import DEFAULT_WEIGHTS
    from mapf_gpt_core.lacam_policy import solve_with_policy
    from mapf_gpt_core.policy import Policy

    ranking = ShieldConfig("cs-pibt", args.shield_ranking, args.shield_weight, args.shield_order)
    policy = Policy(args.weights or str(DEFAULT_WEIGHTS), device=args.device, seed=args.seed)
    return solve_with_policy(inst, policy, time_limit=args.time_limit, seed=args.seed,
                             max_steps=args.max_steps, ranking=ranking)


def main(args) -> int:
    from mapf_gpt_core.expert import solve
    from mapf_gpt_core.instances import make_instance

    if args.agents is not None and args.agents < 1:
        raise OptionError("--agents must be at least 1")
    if not args.time_limit > 0:
        raise OptionError("--time-limit must be positive")
    if args.max_steps is not None and args.max_steps < 1:
        raise OptionError("--max-steps must be at least 1")
    check_outputs(files={"--output": args.output}, inputs={"--map": args.map, "--scen": args.scen})
    map_spec = args.map if (args.map is not None or args.scen is not None) else DEFAULT_MAP
    agents = args.agents if (args.agents is not None or args.scen is not None) else DEFAULT_AGENTS
    inst = make_instance(map_spec, agents, args.seed, scen=args.scen, max_distance=args.max_distance)
    if args.algorithm == "lacam-policy":
        sol = _solve_with_policy(args, inst)
    else:
        sol = solve(inst.grid, inst.starts, inst.goals, time_limit=args.time_limit,
                    seed=args.seed, algorithm=args.algorithm, max_steps=args.max_steps)

    h, w = inst.grid.shape
    where = args.scen if args.scen is not None else map_spec
    print(f"{args.algorithm} on {where} ({h}x{w}), {inst.num_agents} agents, seed {args.seed}, "
          f"time limit {args.time_limit:g} s")
    ratio = f"{sol.soc / sol.lower_bound:.4f}" if sol.lower_bound else "n/a"
    first = "n/a" if sol.time_to_first_solution is None else f"{sol.time_to_first_solution:.4f}"
    rows = [("status", sol.status), ("soc", str(sol.soc)), ("pogema_soc", str(sol.pogema_soc)),
            ("makespan", str(sol.makespan)), ("lower_bound", str(sol.lower_bound)),
            ("soc / lower_bound", ratio), ("time_to_first_solution (s)", first),
            ("runtime (s)", f"{sol.runtime:.4f}")]
    print(format_table(rows, key_header="quantity"))
    if "reason" in sol.stats:
        print(f"note: {sol.stats['reason']}", file=sys.stderr if sol.status != "solved" else sys.stdout)

    if args.output is not None:
        record = sol.to_dict()
        record.update(map=map_spec, scen=args.scen, seed=args.seed, algorithm=args.algorithm,
                      time_limit=args.time_limit, num_agents=inst.num_agents, height=h, width=w,
                      starts=inst.starts.tolist(), goals=inst.goals.tolist())
        atomic_write_json(args.output, record, indent=None)
        print(f"wrote {args.output}")
    return {"solved": 0, "timeout": 1, "infeasible": 3}[sol.status]
