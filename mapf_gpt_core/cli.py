"""The `mapf-gpt` command: one entry point, one subcommand per job.

Subcommands live in their own modules and only the chosen one is imported, so that
`mapf-gpt solve --help` never pays for importing torch or rclpy. Each module exposes
`add_arguments(parser)` and `main(args) -> int` (and optionally `DESCRIPTION`).
This table is a plugin registry by module name: the core does not import training or
ROS code unless the user asks for one of their subcommands.
"""
from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys

# name -> (module, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("mapf_gpt_core.commands.demo", "the main job: a fleet simulation on the default map with the shipped weights"),
    "simulate": ("mapf_gpt_core.commands.simulate", "one episode with the shortest-path-and-wait baseline (no model)"),
    "run": ("mapf_gpt_core.commands.run", "one in-process episode driven by the MAPF-GPT policy"),
    "solve": ("mapf_gpt_core.commands.solve", "solve an instance with the LaCAM* / PIBT expert"),
    "generate": ("training.generate", "generate expert (tokens, action) datasets"),
    "train": ("training.train", "train or fine-tune the transformer by behavioural cloning"),
    "dataset": ("training.dataset", "inspect, verify, rebalance and convert datasets (Arrow IPC <-> shards)"),
    "evaluate": ("training.evaluate", "evaluate weights on a seeded held-out instance set"),
    "grow": ("training.grow", "make trained weights deeper without changing their actions (then fine-tune)"),
    "ddg": ("training.ddg", "fine-tune weights with Delta Data Generation (or the DAgger / plain baselines)"),
    "fleet": ("mapf_gpt_ros.launcher", "launch a ROS 2 fleet: simulator, policy nodes, recorder"),
    "reload": ("mapf_gpt_ros.reload", "hot-reload weights into every policy node of a running fleet"),
}


def _installed() -> dict[str, tuple[str, str]]:
    out = {}
    for name, (module, text) in SUBCOMMANDS.items():
        try:
            if importlib.util.find_spec(module) is not None:
                out[name] = (module, text)
        except ModuleNotFoundError:
            pass
    return out


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    commands = _installed()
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
    try:
        return int(module.main(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
