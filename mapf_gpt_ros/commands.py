"""The ROS layer's `mapf-gpt` subcommands (registered in setup.py's `mapf_gpt.commands`
entry-point group; see mapf_gpt_core/commands/__init__.py)."""
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("mapf_gpt_ros.demo", "the main job: a fleet simulation on the default map with the shipped weights"),
    "fleet": ("mapf_gpt_ros.launcher", "launch a ROS 2 fleet: simulator, policy nodes, recorder"),
    "fake-robots": ("mapf_gpt_ros.fake_robots", "processes that behave like robots (late, dropping, repeating, stopping) for a robots-world fleet"),
    "reload": ("mapf_gpt_ros.reload", "hot-reload weights into every policy node of a running fleet"),
}
