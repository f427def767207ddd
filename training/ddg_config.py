"""DDGConfig: the options of the `mapf-gpt ddg` loop, defined once.

The loop's own options are DDGConfig's fields; the rest of the command's options are other
configs' fields, added through `add_options` rather than copied: the instances and the accurate
expert are DataSettings (with a 1 s expert time limit here), the fine-tuning options are
TrainConfig's (batch size, learning rates, warmup, mix fraction, threads, with this loop's
shorter-run defaults), the collection shield is ShieldConfig, and the backend is
CollectionBackend.
"""
from __future__ import annotations

import os
from dataclasses import dataclass

from mapf_gpt_core.commands.options import DEFAULT_WEIGHTS
from mapf_gpt_core.config import add_options, option
from mapf_gpt_core.shield import ShieldConfig
from training.data_settings import DataSettings
from training.train_config import TrainConfig

MODES = ("ddg", "dagger", "plain")
FAST_ALGORITHMS = ("lacam", "pibt", "lacam*")
_LOOP = "loop"
_DELTA = "delta data"
_INSTANCES = "instances and the accurate expert"
_TUNE = "fine-tuning"

# The fine-tuning options taken from TrainConfig, with this loop's defaults (each iteration is
# a short fine-tuning run, not a training from scratch).
TRAIN_FIELDS = {"batch_size": 128, "lr": 3e-4, "min_lr": 3e-5, "warmup_steps": 50,
                "mix_fraction": 0.25, "threads": None}


@dataclass
class DDGConfig:
    # the loop
    weights: str = option(str(DEFAULT_WEIGHTS), "policy to start from (MAPF-GPT checkpoint layout; "
                          "default: the shipped weights)", group=_LOOP)
    data: str | None = option(None, "the original training data mixed into fine-tuning (dataset "
                              "folder, .arrow folder or file); required unless --collect-only",
                              group=_LOOP)
    out: str = option("runs/ddg", "run folder: iter_K/{data,run,weights.pt}, state.json, weights.pt "
                      "(latest), best.pt (best CSR on the selection draw, `evaluate --seed 1`; with "
                      "--lifelong the best lifelong throughput on that draw)",
                      group=_LOOP)
    mode: str = option("ddg", "which new data to collect (see the description)",
                       choices=list(MODES), group=_LOOP)
    iterations: int = option(2, "collect + fine-tune rounds (a finished run extends when raised)",
                             group=_LOOP)
    instances: int = option(160, "fresh instances played per iteration", group=_LOOP)
    instances_per_shard: int = option(16, "instances per data shard (rolled out as one batch)",
                                      group=_LOOP)
    workers: int = option(max(1, min(2, os.cpu_count() or 1)),
                          "collection worker processes (--backend ray: the CPUs of the local Ray it "
                          "starts; the cluster's own with --ray-address)", group=_LOOP)
    async_collect: bool = option(
        False, "with --backend ray: collect iteration K+1's data while iteration K fine-tunes, with "
        "the weights iteration K started from (the synchronous loop waits for K's weights): "
        "iterations 0 and 1 collect with --weights, iteration K >= 2 with iteration K-2's "
        "fine-tuned weights (OUT/iter_{K-2}/weights.pt); each iteration still fine-tunes from the "
        "latest weights", group=_LOOP)
    seed: int = option(0, "run seed: shifts every instance seed and the policy's sampling",
                       group=_LOOP)
    collect_only: bool = option(
        False, "collect the next iteration's data with the current weights and stop (no "
        "fine-tuning; a later run without this flag fine-tunes on it)", group=_LOOP)
    # delta data
    stride: int = option(4, "steps between the states the fast expert (ddg) or the accurate expert "
                         "(dagger) solves from", group=_DELTA)
    horizon: int = option(32, "ddg: steps of the accurate expert's plan recorded from the worst "
                          "state", group=_DELTA)
    min_delta: float = option(1.0, "ddg: smallest rise of the projected sum of costs that counts as "
                              "a loss", group=_DELTA)
    fast_algorithm: str = option("lacam", "ddg: the fast expert", choices=list(FAST_ALGORITHMS),
                                 group=_DELTA)
    fast_time_limit: float = option(0.2, "ddg: fast expert time limit per state, seconds",
                                    group=_DELTA)
    greedy: bool = option(False, "roll out with argmax actions (default: sampled, as the policy "
                          "runs)", group=_DELTA)
    lifelong: bool = option(
        False, "collect from lifelong episodes (POGEMA's on_target=restart, next goals from its "
        "seeded generator; training/ddg_lifelong.py): states are one-shot instances towards every "
        "agent's current goal, --mode ddg's windows measure the rise of the projected sum of costs "
        "towards them; plain mode is unchanged", group=_DELTA)
    # fine-tuning (with TRAIN_FIELDS of TrainConfig)
    steps: int = option(1000, "optimizer steps per iteration", group=_TUNE)
    all_iterations: bool = option(False, "fine-tune on the new data of every iteration so far "
                                  "(default: the latest)", group=_TUNE)
    eval_instances: int = option(8, "held-out instances per map kind scored after each iteration "
                                 "(0: none)", group=_TUNE)
    no_progress: bool = option(False, "no progress bars", group=_TUNE)

    @classmethod
    def add_arguments(cls, parser) -> None:
        """Every option of `mapf-gpt ddg`: this class's fields and the other configs' ones."""
        from training.ray_backend import CollectionBackend

        groups = {title: parser.add_argument_group(title) for title in (_LOOP, _DELTA, _INSTANCES, _TUNE)}
        add_options(groups[_LOOP], cls, only=_fields_of(_LOOP), grouped=False)
        CollectionBackend.add_arguments(groups[_LOOP])
        add_options(groups[_DELTA], cls, only=_fields_of(_DELTA), grouped=False)
        add_options(groups[_DELTA], ShieldConfig, skip=("shield_seed",),
                    help={"shield": "play the collection episodes through this collision shield: "
                                    "none (default), naive or cs-pibt (mapf_gpt_core.shield); the "
                                    "observations keep the policy's own choices"})
        DataSettings.add_arguments(groups[_INSTANCES], defaults={"time_limit": 1.0})
        add_options(groups[_TUNE], cls, only=_fields_of(_TUNE), grouped=False)
        add_options(groups[_TUNE], TrainConfig, only=tuple(TRAIN_FIELDS), defaults=TRAIN_FIELDS,
                    grouped=False)


def _fields_of(title: str) -> tuple[str, ...]:
    import dataclasses
    return tuple(f.name for f in dataclasses.fields(DDGConfig) if f.metadata.get("group") == title)
