"""What several `mapf-gpt` subcommands share, defined once: options and the result table.

`run`, `fleet`, `simulate` and `solve` all build an instance from --map/--scen/--agents/--seed
(and the episode limit); keeping the flags here keeps their spelling, defaults and help equal.
"""
from __future__ import annotations

import importlib.resources
from pathlib import Path

# The shipped weights: weights/default.pt of the repository, installed as package data of
# `mapf_gpt_weights` (setup.py), so this lookup works for editable and regular installs alike.
DEFAULT_WEIGHTS = Path(str(importlib.resources.files("mapf_gpt_weights") / "default.pt"))
DEFAULT_MAP = "random:20x20:0.2"
DEFAULT_AGENTS = 16

MAP_HELP = ("map: a generator spec (random:HxW[:density], maze:HxW[:density[:components[:go_straight]]] "
            "(POGEMA-style), perfect-maze:HxW[:corridor[:wall[:loops]]], warehouse[:ROWSxCOLS], "
            "empty:HxW) or a POGEMA / MovingAI .map file. Unset: the map file the --scen names, "
            f"else {DEFAULT_MAP}")


def add_instance_arguments(group, seed_help: str, agents_default: int | None = DEFAULT_AGENTS,
                           agents_help: str = "number of agents", max_steps: bool = True) -> None:
    """--map, --scen, --agents, --seed, --max-distance and (optionally) --max-steps."""
    group.add_argument("--map", default=None, help=MAP_HELP)
    group.add_argument("--scen", default=None,
                       help="MovingAI .scen file: use its first --agents agents (else a seeded "
                            "generated instance on --map)")
    group.add_argument("--agents", type=int, default=agents_default, help=agents_help)
    group.add_argument("--seed", type=int, default=0, help=seed_help)
    if max_steps:
        group.add_argument("--max-steps", type=int, default=256,
                           help="episode time limit (POGEMA's max_episode_steps)")
    group.add_argument("--max-distance", type=int, default=None,
                       help="sampled goals lie within this BFS distance of their start "
                            "(unset: anywhere in the start's component)")


def format_table(rows, key_header: str = "metric") -> str:
    """A two-column markdown table of (name, value-string) rows, values right-aligned."""
    width = max(len(key_header), *(len(k) for k, _ in rows))
    vwidth = max(len("value"), *(len(v) for _, v in rows))
    lines = [f"| {key_header.ljust(width)} | {'value'.rjust(vwidth)} |",
             f"| {'-' * width} | {'-' * vwidth} |"]
    lines += [f"| {k.ljust(width)} | {v.rjust(vwidth)} |" for k, v in rows]
    return "\n".join(lines)


def format_metrics(metrics: dict) -> str:
    """POGEMA's episode metrics as a table."""
    return format_table([("ISR", f"{metrics['ISR']:.4f}"), ("CSR", f"{metrics['CSR']:.4f}"),
                         ("SoC", str(metrics["SoC"])), ("makespan", str(metrics["makespan"])),
                         ("ep_length", str(metrics["ep_length"]))])
