"""`mapf-gpt demo`: the README's main job in one command.

A fleet simulation on the default map with the shipped default weights, through the ROS 2
launcher (simulator node, policy nodes, recorder), writing out/demo.json (metrics and every
trajectory) and out/demo.rrd (a Rerun recording). `--in-process` runs the same episode
without ROS.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from mapf_gpt_core import cli
from mapf_gpt_core.commands.options import DEFAULT_AGENTS, DEFAULT_MAP, DEFAULT_WEIGHTS
from mapf_gpt_core.config import add_options, option

DESCRIPTION = __doc__


def add_arguments(parser) -> None:
    add_options(parser, DemoOptions)


@dataclass
class DemoOptions:
    """`mapf-gpt demo`'s options."""

    map: str = option(DEFAULT_MAP, "map spec or file (see `mapf-gpt run --help`)")
    agents: int = option(DEFAULT_AGENTS, "number of agents")
    seed: int = option(0, "instance and sampling seed")
    out: str = option("out", "folder for demo.json and demo.rrd")
    in_process: bool = option(False, "skip ROS: run the same episode in-process")


def main(args) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    common = ["--map", args.map, "--agents", str(args.agents), "--seed", str(args.seed),
              "--output", str(out / "demo.json"), "--record", str(out / "demo.rrd")]
    if DEFAULT_WEIGHTS.exists():
        common += ["--weights", str(DEFAULT_WEIGHTS)]
    command = "run" if args.in_process else "fleet"
    print(f"[demo] mapf-gpt {command} {' '.join(common)}", flush=True)
    status = cli.main([command, *common])
    if status == 0:
        print(f"[demo] wrote {out / 'demo.json'} (metrics, every trajectory) and {out / 'demo.rrd'} "
              f"(open it with `.venv/bin/rerun {out / 'demo.rrd'}`)")
    return status
