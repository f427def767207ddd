"""The `mapf-gpt` command: one entry point, one subcommand per job.

Each layer (core, training, ROS) lists its subcommands in a COMMANDS table and registers that
table in setup.py's `mapf_gpt.commands` entry-point group; this module discovers the group,
so the core names no upper layer, and a layer that is not installed simply adds no commands.
A subcommand module exposes `add_arguments(parser)` and `main(args) -> int` (and optionally
`DESCRIPTION`); only the chosen one is imported, so that `mapf-gpt solve --help` never pays
for importing torch or rclpy.

This is the command line's one error edge: a subcommand raises the project's errors
(mapf_gpt_core.errors.MapfGptError and its subclasses: a bad option, map, scen, checkpoint,
dataset or output path) and `main` prints them as one line, `error: ...`, with exit status 2
(EXIT_USER_ERROR). Any other exception is a bug and keeps its traceback.
"""
from __future__ import annotations

import argparse
import importlib
import importlib.metadata
import sys

from mapf_gpt_core.errors import MapfGptError

ENTRY_POINT_GROUP = "mapf_gpt.commands"
EXIT_USER_ERROR = 2


def discover() -> dict[str, tuple[str, str]]:
    """name -> (module, one-line help) over every registered layer, core first."""
    tables = sorted(importlib.metadata.entry_points(group=ENTRY_POINT_GROUP),
                    key=lambda ep: (ep.name != "core", ep.name))
    commands: dict[str, tuple[str, str]] = {}
    for entry in tables:
        for name, spec in entry.load().items():
            if name in commands:
                raise RuntimeError(f"subcommand {name!r} is registered twice "
                                   f"({commands[name][0]} and {spec[0]})")
            commands[name] = spec
    return commands


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    commands = discover()
    parser = argparse.ArgumentParser(
        prog="mapf-gpt",
        description="MAPF-GPT-DDG: decentralized multi-agent pathfinding with a transformer "
        "policy, its expert solvers and training, and a ROS 2 fleet suite.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    chosen = next((a for a in argv if not a.startswith("-")), None)
    module = None
    for name, (module_name, text) in commands.items():
        p = sub.add_parser(name, help=text, description=text,
                           formatter_class=argparse.ArgumentDefaultsHelpFormatter)
        if name == chosen:
            module = importlib.import_module(module_name)
            if hasattr(module, "DESCRIPTION"):
                p.description = module.DESCRIPTION
            module.add_arguments(p)
    args = parser.parse_args(argv)
    if args.command is None or module is None:
        parser.print_help()
        return 2
    return run_main(module.main, args)


def run_main(main, args) -> int:
    """`main(args)`'s exit status, the project's errors printed as one line `error: ...` with
    status 2, Ctrl-C as `interrupted` with 130 (also the edge of `python -m training.X`)."""
    try:
        return int(main(args) or 0)
    except MapfGptError as error:
        print(f"error: {error}", file=sys.stderr, flush=True)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
