"""The core's `mapf-gpt` subcommands. Each layer lists its own in a COMMANDS table like this
one and registers it in setup.py's `mapf_gpt.commands` entry-point group; mapf_gpt_core.cli
discovers them there, so the core never names a training or ROS module.

name -> (module with add_arguments(parser) and main(args), one-line help)
"""
COMMANDS: dict[str, tuple[str, str]] = {
    "simulate": ("mapf_gpt_core.commands.simulate", "one episode with the shortest-path-and-wait baseline (no model)"),
    "run": ("mapf_gpt_core.commands.run", "one in-process episode driven by the MAPF-GPT policy"),
    "solve": ("mapf_gpt_core.commands.solve", "solve an instance with the LaCAM* / PIBT expert"),
}
