"""PolicyOptions: how a MAPF-GPT policy is built, defined once for `mapf-gpt run`, `mapf-gpt
fleet` and the policy node's ROS parameters (mapf_gpt_ros.nodecli turns the same fields into
parameters; an unset `None` travels as "" or 0 there).

    options = from_args(PolicyOptions, args)          # or PolicyOptions(weights="w.pt")
    policy = options.build()                            # Policy(...), or OptionError

`seed` is the sampler's seed; the commands take it from their instance `--seed` (one seed
per episode), the policy node from its own `seed` parameter (plus its agent or shard id).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from mapf_gpt_core.config import option
from mapf_gpt_core.errors import OptionError

# Mirrors mapf_gpt_core.policy.PRECISIONS (test_policy_options checks they agree); repeated
# so that building a parser does not import torch.
PRECISIONS = ("auto", "float32", "bfloat16", "bfloat16-full")
PRESETS = ("tiny", "small", "2M", "6M", "85M")


@dataclass
class PolicyOptions:
    weights: str | None = option(
        None, "checkpoint file in MAPF-GPT's layout (default: weights/default.pt of the "
        "repository if present, else a seeded random init of --preset, with a warning)")
    preset: str = option("2M", "model size of the random init used without weights",
                         choices=list(PRESETS))
    device: str | None = option(
        None, "torch device: cpu, cuda, cuda:N or mps (default: CUDA, then MPS, then CPU)")
    greedy: bool = option(False, "take the most likely action (default: sample from the "
                          "policy, seeded by --seed, as MAPF-GPT does)")
    seed: int = option(0, "seed of the policy's sampler")
    precision: str = option(
        "auto", "inference precision; bfloat16 = autocast (fp32 weights, bf16 matmuls), "
        "bfloat16-full = bf16 weights and activations (fastest on CPU); auto = bf16 autocast "
        "where the hardware has native bf16, else float32", choices=list(PRECISIONS))
    batch_size: int | None = option(
        None, "agents per model call (default: 256 on CPU, 8192 on CUDA, 1024 on MPS)")
    threads: int | None = option(
        None, "torch intra-op CPU threads (default: torch's choice for one process; 1 per "
        "policy process in a fleet, whose processes share the cores)")
    compile: bool = option(False, "torch.compile the model (slow start, faster long runs)")

    def __post_init__(self):
        for name in ("batch_size", "threads"):
            value = getattr(self, name)
            if value is not None and int(value) < 1:
                raise OptionError(f"{name} must be at least 1, got {value}")
        if self.precision not in PRECISIONS:
            raise OptionError(f"precision must be one of {', '.join(PRECISIONS)}, "
                              f"got {self.precision!r}")
        if self.preset not in PRESETS:
            raise OptionError(f"preset must be one of {', '.join(PRESETS)}, got {self.preset!r}")

    def replace(self, **changes) -> PolicyOptions:
        return dataclasses.replace(self, **changes)

    def policy_kwargs(self, threads_default: int | None = None) -> dict:
        """Keyword arguments of Policy(...) (all but the weights). `threads_default` is what
        an unset `threads` means here (None: leave torch alone)."""
        threads = self.threads if self.threads is not None else threads_default
        return dict(device=self.device, greedy=self.greedy, seed=self.seed,
                    batch_size=self.batch_size, precision=self.precision,
                    compile=self.compile, num_threads=threads)

    def build(self, model_or_path=None, threads_default: int | None = None):
        """Policy over `model_or_path` (default: `weights`). CheckpointError for a bad file,
        OptionError for a device that does not exist here."""
        from mapf_gpt_core.policy import Policy, resolve_device

        source = self.weights if model_or_path is None else model_or_path
        if source is None:
            raise OptionError("no weights given")
        resolve_device(self.device)  # OptionError for a device that does not exist here
        return Policy(source, **self.policy_kwargs(threads_default))
