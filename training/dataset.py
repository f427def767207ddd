"""`mapf-gpt dataset`: inspect, verify, rebalance and convert expert datasets.

The formats live in `training.shards` (our sharded .npy layout and its manifest) and
`training.arrow_ipc` (MAPF-GPT's published Arrow IPC files); `training.loader` reads both.
Run `python -m training.dataset --help` for the `info`, `verify`, `to-arrow`, `from-arrow` and
`rebalance` tools.
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mapf_gpt_core.config import add_options, option
from mapf_gpt_core.errors import OptionError
from mapf_gpt_core.fileio import atomic_write_json
from training.arrow_ipc import write_arrow
from training.loader import load_all, open_sources
from training.pairs import balance_waits
from training.shards import (MANIFEST, NUM_ACTIONS, DatasetError, empty_manifest, open_npy_pair, read_manifest,
                             update_counts, verify_dataset, write_shard)

DESCRIPTION = ("Inspect, verify and convert expert datasets: the project's sharded .npy layout "
               "(a folder with manifest.json) and MAPF-GPT's published Arrow IPC files.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="tool", metavar="TOOL", required=True)
    for name, (cls, text) in TOOLS.items():
        add_options(sub.add_parser(name, help=text), cls)


@dataclass
class InfoOptions:
    dataset: str = option(None, "dataset folder, folder of .arrow files, or .arrow file", positional=True)
    split: str = option("train", "split to count when the dataset has a manifest")


@dataclass
class VerifyOptions:
    dataset: str = option(None, "dataset folder with manifest.json", positional=True)


@dataclass
class ToArrowOptions:
    dataset: str = option(None, "dataset folder (or any source `info` accepts)", positional=True)
    out: str = option(None, "output .arrow file", positional=True)
    split: str = option("train", "which split to export")


@dataclass
class FromArrowOptions:
    arrow: str = option(None, "an .arrow file or a folder of them (becomes the train split)", positional=True)
    out: str = option(None, "output dataset folder (must not exist yet)", positional=True)
    val_arrow: str | None = option(None, "optional .arrow file or folder for the val split")
    rows_per_shard: int = option(1_000_000, "rows per output shard")


@dataclass
class RebalanceOptions:
    dataset: str = option(None, "dataset folder made by `mapf-gpt generate` (with max_wait_fraction 1 or unset)",
                          positional=True)
    out: str = option(None, "output dataset folder (must not exist yet); extend it later with `generate --out OUT`",
                      positional=True)
    max_wait_fraction: float = option(0.2, "cap on the fraction of wait actions per shard")


# tool -> (its options, one-line help)
TOOLS = {
    "info": (InfoOptions, "print counts and settings of a dataset"),
    "verify": (VerifyOptions, "check every shard's presence, shape and sha256 against the manifest"),
    "to-arrow": (ToArrowOptions, "export a split to one Arrow IPC file in MAPF-GPT's layout"),
    "from-arrow": (FromArrowOptions, "import Arrow IPC files (MAPF-GPT's dataset) into a sharded .npy dataset"),
    "rebalance": (RebalanceOptions, "copy a generated dataset with at-goal waits capped, as `generate "
                  "--max-wait-fraction` would have written it"),
}


def _import_arrow(src: str, out: Path, split: str, manifest: dict, rows_per_shard: int) -> None:
    index = 0
    for source in open_sources(src, split):
        for start in range(0, len(source), rows_per_shard):
            t = np.asarray(source.tokens[start:start + rows_per_shard])
            a = np.asarray(source.actions[start:start + rows_per_shard])
            entry = write_shard(out, split, index, t, a)
            entry.update(origin=f"{source.name}[{start}:{start + len(a)}]",
                         action_counts=np.bincount(a, minlength=NUM_ACTIONS).tolist())
            manifest["splits"][split]["shards"].append(entry)
            index += 1


def main(args: argparse.Namespace) -> int:
    if args.tool == "info":
        root = Path(args.dataset)
        if (root / MANIFEST).exists():
            manifest = read_manifest(root)
            print(json.dumps({"counts": manifest["counts"], "settings": manifest["settings"]}, indent=1))
        else:
            sources = open_sources(root, args.split)
            acts = np.zeros(NUM_ACTIONS, np.int64)
            for s in sources:
                acts += np.bincount(np.asarray(s.actions), minlength=NUM_ACTIONS)[:NUM_ACTIONS]
            print(json.dumps({"blocks": len(sources), "samples": int(sum(len(s) for s in sources)),
                              "action_counts": acts.tolist()}, indent=1))
    elif args.tool == "verify":
        manifest = verify_dataset(Path(args.dataset), checksums=True)
        print(f"ok: {json.dumps(manifest['counts'])}")
    elif args.tool == "to-arrow":
        tokens, actions = load_all(args.dataset, args.split)
        write_arrow(Path(args.out), tokens, actions)
        print(f"wrote {len(actions)} rows to {args.out}")
    elif args.tool == "from-arrow":
        if args.rows_per_shard < 1:
            raise OptionError(f"--rows-per-shard must be at least 1, got {args.rows_per_shard}")
        out = Path(args.out)
        if out.exists():
            raise DatasetError(f"{out} already exists; choose a new folder")
        manifest = empty_manifest({"imported_from": {"train": str(args.arrow), "val": args.val_arrow}})
        _import_arrow(args.arrow, out, "train", manifest, args.rows_per_shard)
        if args.val_arrow:
            _import_arrow(args.val_arrow, out, "val", manifest, args.rows_per_shard)
        atomic_write_json(out / MANIFEST, update_counts(manifest))
        print(f"wrote {out}: {json.dumps(manifest['counts'])}")
    elif args.tool == "rebalance":
        rebalance(Path(args.dataset), Path(args.out), args.max_wait_fraction)
        print(f"wrote {args.out}: {json.dumps(read_manifest(Path(args.out))['counts'])}")
    return 0


def rebalance(src: Path, out: Path, max_fraction: float) -> None:
    """Apply balance_waits to every shard of a generated dataset (same per-shard seeds as generate.py)."""
    if not 0.0 < max_fraction <= 1.0:
        raise OptionError(f"--max-wait-fraction must be in (0, 1], got {max_fraction}")
    manifest = verify_dataset(src, checksums=False)
    if manifest["settings"].get("max_wait_fraction", 1.0) < 1.0:
        raise DatasetError(f"{src} is already balanced (max_wait_fraction {manifest['settings']['max_wait_fraction']})")
    if out.exists():
        raise DatasetError(f"{out} already exists; choose a new folder")
    new = empty_manifest(dict(manifest["settings"], max_wait_fraction=max_fraction))
    for split, info in manifest["splits"].items():
        for s in info["shards"]:
            tokens, actions = open_npy_pair(src / s["tokens"], src / s["actions"])
            t, a, dropped = balance_waits(np.asarray(tokens), np.asarray(actions), max_fraction, [s["seed_start"], 0xBA1])
            entry = dict(s)
            entry.update(write_shard(out, split, s["index"], t, a))
            entry.update(parked_waits_dropped=dropped, action_counts=np.bincount(a, minlength=NUM_ACTIONS).tolist())
            new["splits"][split]["shards"].append(entry)
    atomic_write_json(out / MANIFEST, update_counts(new))


if __name__ == "__main__":
    from mapf_gpt_core.cli import run_main

    _parser = argparse.ArgumentParser(prog="python -m training.dataset", description=DESCRIPTION)
    add_arguments(_parser)
    sys.exit(run_main(main, _parser.parse_args()))
