"""What several `mapf-gpt` subcommands share, defined once: options and the result table.

`run`, `fleet`, `simulate` and `solve` all build an instance from --map/--scen/--agents/--seed
(and the episode limit); keeping the flags here keeps their spelling, defaults and help equal.
"""
from __future__ import annotations

import importlib.resources
from dataclasses import dataclass
from pathlib import Path

from mapf_gpt_core.config import add_options, option

# The shipped weights: weights/default.pt of the repository, installed as package data of
# `mapf_gpt_weights` (setup.py), so this lookup works for editable and regular installs alike.
DEFAULT_WEIGHTS = Path(str(importlib.resources.files("mapf_gpt_weights") / "default.pt"))
DEFAULT_MAP = "random:20x20:0.2"
DEFAULT_AGENTS = 16

MAP_HELP = ("map: a generator spec (random:HxW[:density], maze:HxW[:density[:components[:go_straight]]] "
            "(POGEMA-style), perfect-maze:HxW[:corridor[:wall[:loops]]], warehouse[:ROWSxCOLS], "
            "empty:HxW) or a POGEMA / MovingAI .map file. Unset: the map file the --scen names, "
            f"else {DEFAULT_MAP}")


@dataclass
class InstanceOptions:
    """The instance of an episode: `mapf-gpt run`, `fleet`, `simulate`, `solve` and the
    simulator node's parameters all take these fields."""

    map: str | None = option(None, MAP_HELP)
    scen: str | None = option(None, "MovingAI .scen file: use its first --agents agents (else "
                                    "a seeded generated instance on --map)")
    agents: int = option(DEFAULT_AGENTS, "number of agents")
    seed: int = option(0, "seed of the map generator and of the instance sampling")
    max_steps: int = option(256, "episode time limit (POGEMA's max_episode_steps)")
    max_distance: int | None = option(None, "sampled goals lie within this BFS distance of "
                                            "their start (unset: anywhere in the start's component)")

    @property
    def map_spec(self) -> str | None:
        """--map, else None when a scen names its map, else DEFAULT_MAP."""
        if self.map:
            return self.map
        return None if self.scen else DEFAULT_MAP

    def make(self):
        """The Instance (ValueError / OSError for a bad map, scen or agent count)."""
        from mapf_gpt_core.instances import make_instance

        return make_instance(self.map_spec, self.agents, self.seed, scen=self.scen or None,
                             max_distance=self.max_distance)


def add_instance_arguments(group, seed_help: str, agents_default: int | None = DEFAULT_AGENTS,
                           agents_help: str = "number of agents", max_steps: bool = True) -> None:
    """--map, --scen, --agents, --seed, --max-distance and (optionally) --max-steps, from
    InstanceOptions; `seed_help` and `agents_help` say what they mean for this command."""
    add_options(group, InstanceOptions, skip=("agents", "seed") + (() if max_steps else ("max_steps",)))
    add_options(group, InstanceOptions, only=("agents", "seed"), defaults={"agents": agents_default},
                help={"agents": agents_help, "seed": seed_help})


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
