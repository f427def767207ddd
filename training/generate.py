"""`mapf-gpt generate`: expert (observation tokens, action) datasets labelled by LaCAM*.

Each instance is a generated maze (probability --maze-ratio, 0.9 by default, as MAPF-GPT's
mostly-maze training set) or random map. LaCAM* plans it; the plan is replayed through the
Simulator (which must execute every move: the plan is collision-free) and the Tokenizer, and
every agent's observation and expert action at every step becomes one pair.

A shard is a fixed, deterministic range of instance seeds, so a shard's content never depends
on the number of workers or on interruptions. Shards are written atomically and recorded in
manifest.json as they complete; re-running the same command skips completed shards (resume),
and raising --shards extends a dataset. The validation split uses a separate seed range.
"""
from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from mapf_gpt_core.commands.outputs import check_outputs
from mapf_gpt_core.config import add_options, option
from mapf_gpt_core.constants import GENERATE_TRAIN_SEEDS, GENERATE_VAL_SEEDS
from mapf_gpt_core.errors import OptionError
from training.collection import Stopped, check_seed_ranges, generate
from training.data_settings import DataSettings, settings_from_args
from training.ray_backend import CollectionBackend, RaySession, RayShardPool

DESCRIPTION = __doc__.split("\n\n")[0] + " " + " ".join(__doc__.split("\n\n")[2].split())

# Instance seeds of the splits are disjoint ranges, distinct from evaluate's and ddg's
# (mapf_gpt_core.constants).
TRAIN_SEED_BASE = GENERATE_TRAIN_SEEDS.start
VAL_SEED_BASE = GENERATE_VAL_SEEDS.start


@dataclass
class GenerateOptions:
    """`mapf-gpt generate`'s own options (the instances' and the expert's are DataSettings)."""

    out: str = option("data/bc", "dataset folder (created; an existing one is resumed)")
    shards: int = option(100, "training shards wanted in total (completed ones are kept)")
    val_shards: int = option(4, "validation shards wanted in total")
    instances_per_shard: int = option(50, "instances (seeds) per shard")
    seed: int = option(0, "dataset seed: shifts every instance seed (train and val)")
    workers: int = option(max(1, min(2, os.cpu_count() or 1)),
                          "worker processes (--backend ray: the CPUs of the local Ray it starts; the "
                          "cluster's own with --ray-address)")
    no_progress: bool = option(False, "no tqdm progress bar")


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_options(p, GenerateOptions, only=("out", "shards", "val_shards", "instances_per_shard"))
    add_instance_arguments(p)
    add_options(p, GenerateOptions, only=("seed", "workers"))
    CollectionBackend.add_arguments(p)
    add_options(p, GenerateOptions, only=("no_progress",))


def add_instance_arguments(p: argparse.ArgumentParser, defaults: dict | None = None) -> None:
    """Options that decide which instances are made and how the expert labels them (shared
    with `mapf-gpt ddg`): the fields of DataSettings."""
    DataSettings.add_arguments(p, defaults)


def main(args: argparse.Namespace) -> int:
    check_outputs(folders={"--out": args.out})
    try:
        settings = settings_from_args(args)
        if args.shards < 0 or args.val_shards < 0 or args.workers < 1:
            raise OptionError("--shards/--val-shards must be >= 0 and --workers >= 1")
        check_seed_ranges(settings, args.shards, args.val_shards)
        t0 = time.time()
        backend = CollectionBackend.from_args(args)
        with RaySession(args.workers, backend.ray_address) if backend.uses_ray else contextlib.nullcontext():
            manifest = generate(Path(args.out), settings, args.shards, args.val_shards, args.workers,
                                progress=not args.no_progress, pool=RayShardPool() if backend.uses_ray else None)
    except Stopped:
        print(f"generate: stopped by SIGTERM; the shards completed so far are in {Path(args.out) / 'manifest.json'}, "
              "the same command resumes", file=sys.stderr)
        return 128 + signal.SIGTERM
    c = manifest["counts"]
    dt = time.time() - t0
    print(f"{args.out}: train {c['train']['samples']:,} samples in {c['train']['shards']} shards "
          f"({c['train']['solved']}/{c['train']['instances']} instances solved), "
          f"val {c['val']['samples']:,} samples; {dt:.1f} s this run")
    return 0


if __name__ == "__main__":
    from mapf_gpt_core.cli import run_main

    _parser = argparse.ArgumentParser(prog="python -m training.generate", description=DESCRIPTION,
                                      formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_arguments(_parser)
    sys.exit(run_main(main, _parser.parse_args()))
