"""`mapf-gpt run`: one in-process episode driven by the MAPF-GPT policy.

Every agent decides from its own 256-token observation (MAPF-GPT's tokenizer); collisions
follow POGEMA's soft rules with on_target="nothing". Prints POGEMA's metrics (ISR, CSR, SoC,
makespan, episode length) and can write them with every agent's trajectory to JSON, a Rerun
recording (.rrd) and a picture (.png: map and paths) or animation (.gif).

Weights: --weights FILE (MAPF-GPT's checkpoint layout, so the public MAPF-GPT-2M/6M/85M and
MAPF-GPT-DDG-2M files work); else weights/default.pt of the repository when it exists; else a
seeded RANDOM initialisation of --preset, announced on stderr (its moves are meaningless).
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path

from mapf_gpt_core.commands.options import DEFAULT_MAP, DEFAULT_WEIGHTS, add_instance_arguments, format_metrics
from mapf_gpt_core.commands.outputs import check_outputs
from mapf_gpt_core.config import add_options, from_args, option
from mapf_gpt_core.errors import InstanceError, OptionError
from mapf_gpt_core.fileio import atomic_path, atomic_write_json
from mapf_gpt_core.lifelong_options import LifelongOptions
from mapf_gpt_core.planners import PlannerOptions
from mapf_gpt_core.policy_options import PolicyOptions
from mapf_gpt_core.shield import ShieldConfig

DESCRIPTION = __doc__
GIF_MAX_FRAMES = 200


def add_arguments(parser) -> None:
    g = parser.add_argument_group("instance")
    add_instance_arguments(g, seed_help="seed of the map generator, the instance, the random-init "
                                        "model and the policy's sampler")
    g = parser.add_argument_group("planner")
    add_options(g, PlannerOptions)
    add_options(parser, LifelongOptions)
    g = parser.add_argument_group("policy")
    add_options(g, PolicyOptions, skip=("seed",))  # the sampler uses the instance --seed
    g = parser.add_argument_group("collision shield")
    add_options(g, ShieldConfig, skip=("shield_seed",))  # seeded by --seed too
    g = parser.add_argument_group("output")
    add_options(g, RunOutputs)


@dataclass
class RunOutputs:
    """What `mapf-gpt run` writes besides its summary."""

    output: str | None = option(
        None, "write FILE.json: metrics, instance, policy and the trajectory (trajectory[step]"
        "[agent] = [row, col], actions[step][agent]; with a shield the executed actions, and "
        "policy_actions the policy's own)")
    record: str | None = option(None, "write a headless Rerun recording FILE.rrd")
    animation: str | None = option(
        None, "write FILE.png (map, starts, goals and every path) or FILE.gif (the agents "
        "moving, one frame per step)")
    quiet: bool = option(False, "no progress bar")


# ------------------------------------------------------------------------------ pictures

def _figure(grid, plt):
    h, w = grid.shape
    scale = min(10.0 / max(h, w), 0.5)
    fig, ax = plt.subplots(figsize=(max(3.0, w * scale), max(3.0, h * scale)), dpi=100)
    ax.imshow(grid, cmap="Greys", vmin=0, vmax=1.4, interpolation="nearest",
              extent=(-0.5, w - 0.5, h - 0.5, -0.5))
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_xticks([])
    ax.set_yticks([])
    return fig, ax


def _colors(n):
    from mapf_gpt_core.recording import agent_colors
    return agent_colors(n) / 255.0


def save_png(path, grid, trajectory, goals, title=""):
    """Map, each agent's path (a line in its colour), starts (dots), goals (crosses) and
    final positions (squares)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colors = _colors(trajectory.shape[1])
    fig, ax = _figure(grid, plt)
    size = max(4.0, 60.0 / max(grid.shape) * 4)
    for i in range(trajectory.shape[1]):
        ax.plot(trajectory[:, i, 1], trajectory[:, i, 0], "-", color=colors[i], lw=1.2,
                alpha=0.8)
    ax.scatter(trajectory[0, :, 1], trajectory[0, :, 0], s=size * 6, c=colors,
               edgecolors="black", linewidths=0.5, zorder=3, label="start")
    ax.scatter(goals[:, 1], goals[:, 0], s=size * 6, c=colors, marker="X", edgecolors="black",
               linewidths=0.5, zorder=3, label="goal")
    ax.scatter(trajectory[-1, :, 1], trajectory[-1, :, 0], s=size * 2, c=colors, marker="s",
               edgecolors="black", linewidths=0.4, zorder=4, label="end")
    ax.set_title(f"{title}\n(dot start, cross goal, square end)".strip(), fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def save_gif(path, grid, trajectory, goals, title=""):
    """The agents moving over the map, one frame per step (at most GIF_MAX_FRAMES)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.animation import FuncAnimation, PillowWriter

    n_frames = len(trajectory)
    stride = max(1, -(-n_frames // GIF_MAX_FRAMES))
    frames = list(range(0, n_frames, stride))
    if frames[-1] != n_frames - 1:
        frames.append(n_frames - 1)
    colors = _colors(trajectory.shape[1])
    fig, ax = _figure(grid, plt)
    size = max(4.0, 60.0 / max(grid.shape) * 4)
    ax.scatter(goals[:, 1], goals[:, 0], s=size * 5, c=colors, marker="X", alpha=0.6)
    agents = ax.scatter(trajectory[0, :, 1], trajectory[0, :, 0], s=size * 8, c=colors,
                        edgecolors="black", linewidths=0.5, zorder=3)
    label = ax.set_title("", fontsize=8)

    def draw(t):
        agents.set_offsets(trajectory[t][:, ::-1])
        label.set_text(f"{title} step {t}".strip())
        return agents, label

    anim = FuncAnimation(fig, draw, frames=frames, blit=False)
    anim.save(path, writer=PillowWriter(fps=6))
    plt.close(fig)


PICTURE_SUFFIXES = (".png", ".gif")


def save_picture(path, grid, trajectory, goals, title=""):
    """save_gif for a .gif path, else save_png, through a temporary file renamed into place
    (a failed write, OutputError, leaves the old picture)."""
    save = save_gif if str(path).lower().endswith(".gif") else save_png
    with atomic_path(path) as tmp:
        save(tmp, grid, trajectory, goals, title)


# ------------------------------------------------------------------------------ main

def _write_json(path: str, record: dict) -> None:
    atomic_write_json(path, record, indent=None)


def _build_policy(args):
    """(Policy, description of the weights) or raises OptionError/CheckpointError."""
    from mapf_gpt_core.model import random_model

    options = from_args(PolicyOptions, args)
    if options.weights is None and DEFAULT_WEIGHTS.exists():
        options = options.replace(weights=str(DEFAULT_WEIGHTS))
    if options.weights is not None:
        return options.build(), options.weights
    model = random_model(options.preset, seed=options.seed)
    print(f"WARNING: no --weights given and {DEFAULT_WEIGHTS} does not exist: using a RANDOM "
          f"initialisation of preset {options.preset} (seed {options.seed}). Its actions are "
          f"meaningless; pass --weights FILE for a trained model.", file=sys.stderr, flush=True)
    return options.build(model), f"random:{options.preset}:seed{options.seed}"


def main(args) -> int:
    from mapf_gpt_core.instances import make_instance

    if args.max_steps < 1:
        raise OptionError("--max-steps must be at least 1")
    if args.agents < 1:
        raise OptionError("--agents must be at least 1")
    if args.animation and Path(args.animation).suffix.lower() not in PICTURE_SUFFIXES:
        raise OptionError(f"--animation must end in .png or .gif, got {args.animation!r}")
    shield = from_args(ShieldConfig, args, shield_seed=args.seed)
    planner = from_args(PlannerOptions, args)
    lifelong = from_args(LifelongOptions, args)
    if not planner.needs_policy and shield.shield != "none":
        raise OptionError(f"--shield applies to the policy planner, not {planner.planner}")
    check_outputs(files={"--output": args.output, "--record": args.record,
                         "--animation": args.animation},
                  inputs={"--weights": args.weights or DEFAULT_WEIGHTS, "--map": args.map,
                          "--scen": args.scen})
    map_spec = args.map
    if map_spec is None and args.scen is None:
        map_spec = DEFAULT_MAP
    inst = make_instance(map_spec, args.agents, args.seed, scen=args.scen,
                         max_distance=args.max_distance)
    try:
        episode_instance = lifelong.make(inst, args.seed) or inst
    except OSError as e:  # a --goals file it cannot read
        raise InstanceError(str(e)) from e
    policy, weights = None, None
    if planner.needs_policy:
        policy, weights = _build_policy(args)

    from mapf_gpt_core.planners import run_planner

    t0 = time.perf_counter()
    # PolicyOutputError (weights that overflow on this instance) is a one-line error
    result = run_planner(planner.planner, episode_instance, args.max_steps, policy=policy,
                         shield=shield, seed=args.seed, keep_trajectory=True,
                         progress=not args.quiet)
    wall = time.perf_counter() - t0
    metrics = result.metrics
    steps = metrics["ep_length"]
    terminated = metrics["CSR"] == 1.0 and not lifelong.lifelong
    h, w = inst.grid.shape
    decisions = max(1, steps * inst.num_agents)
    mode = f"lifelong ({episode_instance.source.describe()}), " if lifelong.lifelong else ""
    print(f"map {map_spec or args.scen} ({h}x{w}), {inst.num_agents} agents, seed {args.seed}, "
          f"{mode}{'terminated' if terminated else 'truncated'} after {steps} steps in {wall:.2f} s")
    if policy is not None:
        print(f"policy {policy!r} weights {weights}; "
              f"{result.timings['policy_s'] / decisions * 1e3:.3f} ms per agent decision")
    else:
        plan_s = sum(result.timings.values())
        print(f"planner {planner.planner}: {plan_s / max(steps, 1) * 1e3:.3f} ms per step")
    if lifelong.lifelong:
        print(f"throughput {metrics['avg_throughput']:.4f} goals per step "
              f"({metrics['goals_reached']} goals reached)")
    if shield.shield != "none":
        print(f"shield {shield.describe()}: {result.timings['shield_s'] / decisions * 1e6:.2f} "
              f"us per agent-step, "
              f"{int((result.actions != result.policy_actions).sum())} actions changed")
    print(format_metrics(metrics))
    _write_outputs(args, episode_instance, policy, weights, result, wall, map_spec, shield,
                   planner.planner)
    return 0


def _write_outputs(args, inst, policy, weights, result, wall, map_spec, shield,
                   planner: str = "policy") -> None:
    metrics = result.metrics
    lifelong = "avg_throughput" in metrics
    terminated = metrics["CSR"] == 1.0 and not lifelong
    if args.output is not None:
        record = result.to_record(inst, map_spec=map_spec, scen=args.scen, seed=args.seed,
                                  max_steps=args.max_steps, shield=shield,
                                  status=None if not lifelong else "truncated")
        record.update({"planner": planner, "terminated": terminated, "truncated": not terminated,
                       "wall_s": wall, "timings": result.timings})
        if policy is not None:
            record.update({
                "policy": "mapf_gpt", "weights": weights, "checkpoint_id": policy.checkpoint_id,
                "greedy": policy.greedy, "device": str(policy.device),
                "precision": str(policy.precision).replace("torch.", "")
                + ("-full" if policy.full_bf16 else "")})
        if lifelong:
            record["lifelong"] = {"goal_source": inst.source.describe(),
                                  "goal_changes": result.goal_changes}
        _write_json(args.output, record)
        print(f"wrote {args.output}")
    if args.record is not None:
        from mapf_gpt_core.recording import write_recording
        write_recording(args.record, inst.grid, result.trajectory, inst.goals,
                        app_id="mapf_gpt_run", metrics=metrics)
        print(f"wrote {args.record}")
    if args.animation is not None:
        title = f"{inst.num_agents} agents, ISR {metrics['ISR']:.2f}, SoC {metrics['SoC']}"
        save_picture(args.animation, inst.grid, result.trajectory, inst.goals, title)
        print(f"wrote {args.animation}")
