"""The training layer's `mapf-gpt` subcommands (registered in setup.py's `mapf_gpt.commands`
entry-point group; see mapf_gpt_core/commands/__init__.py)."""
COMMANDS: dict[str, tuple[str, str]] = {
    "generate": ("training.generate", "generate expert (tokens, action) datasets"),
    "train": ("training.train", "train or fine-tune the transformer by behavioural cloning"),
    "dataset": ("training.dataset", "inspect, verify, rebalance and convert datasets (Arrow IPC <-> shards)"),
    "evaluate": ("training.evaluate", "evaluate weights on a seeded held-out instance set"),
    "grow": ("training.grow", "make trained weights deeper without changing their actions (then fine-tune)"),
    "ddg": ("training.ddg", "fine-tune weights with Delta Data Generation (or the DAgger / plain baselines)"),
    "benchmark": ("training.benchmark_command", "the POGEMA benchmark protocol: CSV per episode, CSR / SoC plots, summary"),
}
