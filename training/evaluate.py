"""`mapf-gpt evaluate`: CSR, ISR and SoC of weights on a fixed, seeded held-out instance set
(throughput with --lifelong).

The held-out set is maze and random-map instances whose seeds come from a range that dataset
generation never uses, so scores are comparable across runs and never measured on training
instances. Episodes are batched with `mapf_gpt_core.rollout.rollout_many` (one model call per
step for all episodes); `--expert` also solves the same instances with LaCAM* for reference.
With `--lifelong` the same instances run lifelong (mapf_gpt_core.lifelong, POGEMA's
on_target="restart"): the instance's goals come first, the next ones from POGEMA's seeded
generator seeded by the instance's seed, and the score is the throughput (goals reached per
step) over exactly --max-steps steps.
"""
from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass

import numpy as np

from mapf_gpt_core.commands.options import DEFAULT_WEIGHTS
from mapf_gpt_core.commands.outputs import check_outputs
from mapf_gpt_core.config import add_options, from_args, int_list, option
from mapf_gpt_core.errors import OptionError
from mapf_gpt_core.shield import ShieldConfig
from mapf_gpt_core.constants import (EVALUATE_MAX_DRAW, EVALUATE_MAX_INSTANCES, EVALUATE_SEED_STRIDE,
                                     EVALUATE_SEEDS, SELECTION_SEED)

DESCRIPTION = " ".join(__doc__.split("\n\n")[0].split()) + " " + " ".join(__doc__.split("\n\n")[1].split())

EVAL_SEED_BASE = EVALUATE_SEEDS.start  # disjoint from generate's and ddg's seeds (mapf_gpt_core.constants)
DEFAULT_MAPS = "maze:21x21,random:20x20:0.2"  # POGEMA-toolbox mazes, as in MAPF-GPT's test set and our data


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_options(p, EvaluateOptions, skip=("expert", "expert_algorithm", "expert_time_limit",
                                          "device", "threads", "json", "lifelong"))
    add_options(p, ShieldConfig, skip=("shield_seed",),
                help={"shield": "collision shield over the policy's choices: none (the paper's "
                                "setting), naive or cs-pibt (mapf_gpt_core.shield)"})
    add_options(p, EvaluateOptions, only=("expert", "expert_algorithm", "expert_time_limit",
                                          "device", "threads", "json", "lifelong"))


@dataclass
class EvaluateOptions:
    """`mapf-gpt evaluate`'s options (the shield's are ShieldConfig's)."""

    weights: str = option(str(DEFAULT_WEIGHTS), "checkpoint to evaluate (MAPF-GPT layout; default: "
                          "the shipped weights)")
    maps: str = option(DEFAULT_MAPS, "comma-separated map generator specs (each instance gets its "
                       "own seeded map)")
    agents: str = option("8,16,32,64", "comma-separated agent counts")
    instances: int = option(16, "instances per (map, agent count)")
    max_steps: int = option(128, "episode length limit")
    seed: int = option(0, "held-out set seed (shifts every instance seed; keep 0 to compare runs)")
    greedy: bool = option(False, "argmax actions instead of sampling from the policy")
    policy_seed: int = option(0, "seed of the policy's action sampling")
    expert: bool = option(False, "also solve every instance with the expert and report its "
                          "CSR/ISR/SoC")
    expert_algorithm: str = option("lacam*", "expert solver for --expert",
                                   choices=["lacam*", "lacam", "pibt"])
    expert_time_limit: float = option(2.0, "expert time limit per instance, seconds")
    device: str | None = option(None, "torch device for the policy (default: the policy's choice)")
    threads: int | None = option(None, "torch intra-op CPU threads")
    json: str | None = option(None, "also write the results as JSON to this file")
    lifelong: bool = option(False, "lifelong episodes (next goals from POGEMA's seeded generator, "
                            "seeded by each instance's seed): report throughput, goals reached per "
                            "step, instead of CSR / ISR / SoC")


def held_out_seeds(map_spec: str, num_agents: int, count: int, seed: int = 0) -> range:
    """Every instance seed that the draw `seed` may try for `count` instances of one (map spec,
    agent count); the seed depends only on (map spec, agents, index), never on other groups.
    OptionError where the draw would leave the held-out range (see mapf_gpt_core.constants)."""
    if not 0 <= seed <= EVALUATE_MAX_DRAW:
        raise OptionError(f"--seed must be in 0..{EVALUATE_MAX_DRAW} (the held-out draws), got {seed}")
    if not 1 <= count <= EVALUATE_MAX_INSTANCES:
        raise OptionError(f"--instances must be in 1..{EVALUATE_MAX_INSTANCES}, got {count}")
    tag = sum(map(ord, map_spec)) * 1000 + num_agents
    start = EVAL_SEED_BASE + seed * EVALUATE_SEED_STRIDE + tag * 1000
    seeds = range(start, start + 20 * count + 101)  # tries: count, plus room for unplaceable draws
    if seeds.stop > EVALUATE_SEEDS.stop:
        raise OptionError(f"map spec {map_spec!r} with {num_agents} agents is too long for the held-out "
                          f"seed layout (its seeds would pass {EVALUATE_SEEDS.stop})")
    return seeds


def held_out_draw(map_spec: str, num_agents: int, count: int, seed: int = 0) -> list[tuple]:
    """The fixed held-out (instance, instance seed) pairs of one (map spec, agent count):
    seeded maps and agents."""
    from mapf_gpt_core.instances import generate_instance
    from mapf_gpt_core.maps import load_map

    out = []
    seeds = iter(held_out_seeds(map_spec, num_agents, count, seed))
    while len(out) < count:
        s = next(seeds, None)
        if s is None:
            raise OptionError(f"cannot place {num_agents} agents on {map_spec}: too few free cells")
        try:
            md = load_map(map_spec, seed=s)
            out.append((generate_instance(md, num_agents, seed=s, name=f"{map_spec}#{s}"), s))
        except ValueError:
            continue
    return out


def held_out_instances(map_spec: str, num_agents: int, count: int, seed: int = 0) -> list:
    """The fixed held-out instances of one (map spec, agent count)."""
    return [inst for inst, _ in held_out_draw(map_spec, num_agents, count, seed)]


def held_out_lifelong(map_spec: str, num_agents: int, count: int, seed: int = 0) -> list:
    """The held-out instances as lifelong ones: their goals first, then POGEMA's seeded
    generator seeded by the instance's seed."""
    from mapf_gpt_core.lifelong import GoalGenerator, lifelong_instance

    return [lifelong_instance(inst, GoalGenerator(s))
            for inst, s in held_out_draw(map_spec, num_agents, count, seed)]


def check_map_specs(specs: list[str]) -> None:
    """OptionError naming the first spec that is not a map (before any episode is played;
    held_out_instances skips a draw whose map or agents fail, so it would only say 'too few
    free cells' at the end)."""
    from mapf_gpt_core.maps import load_map

    for spec in specs:
        try:
            load_map(spec, seed=EVAL_SEED_BASE)
        except (ValueError, OSError) as exc:  # load_map's errors for a spec it cannot make
            raise OptionError(f"--maps {spec!r}: {exc}") from exc


def _summary(metrics: list[dict]) -> dict:
    if "avg_throughput" in metrics[0]:
        return {"throughput": float(np.mean([m["avg_throughput"] for m in metrics])),
                "goals": float(np.mean([m["goals_reached"] for m in metrics]))}
    return {"CSR": float(np.mean([m["CSR"] for m in metrics])),
            "ISR": float(np.mean([m["ISR"] for m in metrics])),
            "SoC": float(np.mean([m["SoC"] for m in metrics])),
            "makespan": float(np.mean([m["makespan"] for m in metrics]))}


def expert_metrics(instance, max_steps: int, algorithm: str, time_limit: float, seed: int) -> dict:
    """The expert's plan scored like an episode of max_steps: CSR/ISR at the limit, POGEMA SoC."""
    from mapf_gpt_core.expert import paths_to_actions, solve
    from mapf_gpt_core.simulator import Simulator

    sol = solve(instance.grid, instance.starts, instance.goals, time_limit=time_limit, seed=seed,
                algorithm=algorithm)
    if sol.status != "solved":
        n = instance.num_agents
        return {"CSR": 0.0, "ISR": 0.0, "SoC": float(n * max_steps), "makespan": float(max_steps),
                "runtime": float(sol.runtime)}
    # replay through the simulator so the metrics follow exactly POGEMA's conventions
    sim = Simulator(instance.grid, instance.starts, instance.goals, max_episode_steps=max_steps, keep_history=False)
    for a in paths_to_actions(np.asarray(sol.paths)):
        if sim.done:
            break
        sim.step(a)
    while not sim.done:
        sim.step(np.zeros(instance.num_agents, np.int64))
    m = sim.metrics()
    return {k: float(m[k]) for k in ("CSR", "ISR", "SoC", "makespan")} | {"runtime": float(sol.runtime)}


def evaluate_policy(policy, map_specs: list[str], agent_counts: list[int], instances: int,
                    max_steps: int = 128, seed: int = 0, expert: dict | None = None,
                    progress: bool = False, shield=None, lifelong: bool = False) -> list[dict]:
    """One row per (map, agents): the policy's CSR/ISR/SoC (through `shield`, a name or
    ShieldConfig, when given), and the expert's with `expert` set; with `lifelong` the
    policy's throughput and goals reached per episode (no expert)."""
    from mapf_gpt_core.rollout import rollout_many

    if lifelong and expert is not None:
        raise OptionError("--expert scores one-shot plans; it does not combine with --lifelong")
    draw = held_out_lifelong if lifelong else held_out_instances
    rows = []
    for spec in map_specs:
        for n in agent_counts:
            insts = draw(spec, n, instances, seed)
            t0 = time.time()
            results = rollout_many(insts, policy, max_steps=max_steps, keep_trajectory=False,
                                   shield=shield)
            row = {"map": spec, "agents": n, "instances": len(insts),
                   "model": _summary([r.metrics for r in results]), "model_seconds": time.time() - t0}
            if expert is not None:
                t0 = time.time()
                em = [expert_metrics(inst, max_steps, expert["algorithm"], expert["time_limit"], i)
                      for i, inst in enumerate(insts)]
                row["expert"] = _summary(em)
                row["expert_seconds"] = time.time() - t0
            rows.append(row)
            if progress:
                print(format_row(row), flush=True)
    return rows


def format_row(row: dict) -> str:
    m = row["model"]
    if "throughput" in m:
        return f"| {row['map']} | {row['agents']} | {row['instances']} | {m['throughput']:.3f} | {m['goals']:.1f} |"
    text = (f"| {row['map']} | {row['agents']} | {row['instances']} | {m['CSR']:.3f} | {m['ISR']:.3f} | "
            f"{m['SoC']:.1f} |")
    if "expert" in row:
        e = row["expert"]
        text += f" {e['CSR']:.3f} | {e['ISR']:.3f} | {e['SoC']:.1f} |"
    return text


def table_header(expert: bool, lifelong: bool = False) -> str:
    if lifelong:
        return "| map | agents | instances | throughput | goals |\n| --- | --- | --- | --- | --- |"
    head = "| map | agents | instances | CSR | ISR | SoC |"
    sep = "| --- | --- | --- | --- | --- | --- |"
    if expert:
        head += " expert CSR | expert ISR | expert SoC |"
        sep += " --- | --- | --- |"
    return head + "\n" + sep




def evaluate_model_quick(model, device=None, instances: int = 8, max_steps: int = 128,
                         seed: int = SELECTION_SEED, lifelong: bool = False) -> dict:
    """The small check used during training and to choose between weights: 21x21 mazes with 32
    agents and 20x20 random maps with 16 agents (the project's targets), sampled actions with a
    fixed seed (greedy actions deadlock far more often: CSR 0 vs 0.5 on random 16 agents at 400
    steps). `model` is a GPT or a checkpoint path. It draws from `--seed 1`, so choosing weights
    by it never sees the reported set. With `lifelong` it also plays the same instances
    lifelong and adds their throughput (`throughput_maze32`, `throughput_random16`)."""
    from mapf_gpt_core.policy import Policy

    policy = Policy(model, device=device, greedy=False, seed=0)
    out = {}
    for key, spec, n in (("maze32", "maze:21x21", 32), ("random16", "random:20x20:0.2", 16)):
        row = evaluate_policy(policy, [spec], [n], instances, max_steps, seed=seed)[0]
        out[f"CSR_{key}"] = row["model"]["CSR"]
        out[f"ISR_{key}"] = row["model"]["ISR"]
        if lifelong:
            row = evaluate_policy(policy, [spec], [n], instances, max_steps, seed=seed, lifelong=True)[0]
            out[f"throughput_{key}"] = row["model"]["throughput"]
    return out


def main(args: argparse.Namespace) -> int:
    from mapf_gpt_core.fileio import atomic_write_json
    check_outputs(files={"--json": args.json}, inputs={"--weights": args.weights})  # before any episode is played
    shield = from_args(ShieldConfig, args)
    agents = int_list(args.agents, "--agents")
    specs = [s.strip() for s in args.maps.split(",") if s.strip()]
    if not specs:
        raise OptionError("--maps is empty")
    if args.instances < 1 or args.max_steps < 1:
        raise OptionError("--instances and --max-steps must be >= 1")
    for spec in specs:
        held_out_seeds(spec, max(agents), args.instances, args.seed)
    check_map_specs(specs)
    import torch
    from mapf_gpt_core.policy import Policy, resolve_device

    try:
        device = resolve_device(args.device)
    except OptionError as exc:  # a device this machine lacks: name the flag
        raise OptionError(f"--device: {exc}") from exc
    if args.threads:
        torch.set_num_threads(args.threads)
    policy = Policy(args.weights, device=device, greedy=args.greedy, seed=args.policy_seed)
    expert = {"algorithm": args.expert_algorithm, "time_limit": args.expert_time_limit} if args.expert else None
    print(f"weights {args.weights} (id {getattr(policy, 'checkpoint_id', '?')}), "
          f"{'greedy' if args.greedy else 'sampled'} actions, {args.max_steps} steps, "
          f"{'lifelong, ' if args.lifelong else ''}shield {shield.describe()}")
    print(table_header(expert is not None, args.lifelong), flush=True)
    rows = evaluate_policy(policy, specs, agents, args.instances, args.max_steps, args.seed,
                           expert, progress=True, shield=shield, lifelong=args.lifelong)
    if args.json:
        atomic_write_json(args.json, {"weights": args.weights, "greedy": args.greedy,
                                      "max_steps": args.max_steps, "seed": args.seed, "rows": rows,
                                      "shield": shield.describe(), "lifelong": args.lifelong})
    return 0


if __name__ == "__main__":
    from mapf_gpt_core.cli import run_main

    _parser = argparse.ArgumentParser(prog="python -m training.evaluate", description=DESCRIPTION,
                                      formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_arguments(_parser)
    sys.exit(run_main(main, _parser.parse_args()))
