"""The sharded dataset format: (tokens, action) pairs in plain .npy files and their manifest.

Layout of a dataset folder written by `mapf-gpt generate`::

    DIR/manifest.json                       counts, settings, seeds, checksums, completed shards
    DIR/train/shard_000000.tokens.npy       (M, 256) uint8, values 0..66
    DIR/train/shard_000000.actions.npy      (M,) uint8, values 0..4
    DIR/val/shard_000000.tokens.npy ...     the validation split (separate seeds)

Plain `.npy` files are used so that training can `np.load(mmap_mode="r")` them: a dataset larger
than RAM is paged in on demand, never read whole (`training.loader`).
"""
from __future__ import annotations

import hashlib
import json
import os
import tokenize
from pathlib import Path

import numpy as np

from mapf_gpt_core.constants import NUM_ACTIONS, NUM_TOKENS, VOCAB_SIZE
from mapf_gpt_core.errors import MapfGptError
from mapf_gpt_core.fileio import (InputFileError, atomic_write, atomic_write_json, check_input_file,
                                  file_digest, read_json)
MANIFEST = "manifest.json"
# The largest manifest read (a million shards' entries); a shard file may be no larger than
# its manifest entry's rows take (plus the .npy header).
MAX_MANIFEST_BYTES = 256 << 20
NPY_HEADER_BYTES = 1 << 16
# No cache of checksums: a file's size, mtime, ctime or inode are no proof that its bytes are
# the ones that passed (bit rot keeps them all), so every run hashes every shard it opens
# (benchmarks/bench_checksum.py measures what that costs).
FORMAT_NAME = "mapf-gpt-shards"
FORMAT_VERSION = 1
SPLITS = ("train", "val")


class DatasetError(MapfGptError, ValueError):
    """A dataset is missing, corrupt or does not match what was asked for."""


# ----------------------------------------------------------------------------- atomic writes

def atomic_save_npy(path: Path, array: np.ndarray) -> str:
    """Save `array` as .npy atomically; return the sha256 of the file bytes."""
    digest = hashlib.sha256()

    class _Hashing:
        def __init__(self, f):
            self.f = f

        def write(self, b):
            digest.update(b)
            return self.f.write(b)

    atomic_write(path, lambda f: np.lib.format.write_array(_Hashing(f), np.ascontiguousarray(array),
                                                                  allow_pickle=False))
    return digest.hexdigest()


# ----------------------------------------------------------------------------- validation

def check_pairs(tokens: np.ndarray, actions: np.ndarray, where: str = "data") -> None:
    """Raise DatasetError unless tokens is (M, 256) with values < 67 and actions is (M,) with values < 5."""
    if tokens.ndim != 2 or tokens.shape[1] != NUM_TOKENS:
        raise DatasetError(f"{where}: tokens must have shape (M, {NUM_TOKENS}), got {tokens.shape}")
    if actions.ndim != 1 or actions.shape[0] != tokens.shape[0]:
        raise DatasetError(f"{where}: actions must have shape ({tokens.shape[0]},), got {actions.shape}")
    if tokens.size and int(tokens.max()) >= VOCAB_SIZE:
        raise DatasetError(f"{where}: token value {int(tokens.max())} is outside the vocabulary 0..{VOCAB_SIZE - 1}")
    if actions.size and int(actions.max()) >= NUM_ACTIONS:
        raise DatasetError(f"{where}: action value {int(actions.max())} is outside 0..{NUM_ACTIONS - 1}")



# ----------------------------------------------------------------------------- shards and manifest

def shard_names(split: str, index: int) -> tuple[str, str]:
    stem = f"{split}/shard_{index:06d}"
    return stem + ".tokens.npy", stem + ".actions.npy"


def write_shard(root: Path, split: str, index: int, tokens: np.ndarray, actions: np.ndarray) -> dict:
    """Write one shard atomically (actions last, then the caller records it in the manifest)."""
    tokens = np.ascontiguousarray(tokens, dtype=np.uint8)
    actions = np.ascontiguousarray(actions, dtype=np.uint8)
    check_pairs(tokens, actions, f"shard {split}/{index}")
    tok_name, act_name = shard_names(split, index)
    tok_sha = atomic_save_npy(Path(root) / tok_name, tokens)
    act_sha = atomic_save_npy(Path(root) / act_name, actions)
    return {"index": index, "tokens": tok_name, "actions": act_name, "num_samples": int(len(actions)),
            "sha256": {"tokens": tok_sha, "actions": act_sha}}


def read_manifest(root: Path) -> dict:
    path = Path(root) / MANIFEST
    if not path.exists():
        raise DatasetError(f"no dataset at {root}: {MANIFEST} is missing")
    try:
        manifest = read_json(path, "manifest", MAX_MANIFEST_BYTES)
    except InputFileError as e:
        raise DatasetError(f"corrupt manifest {path}: {e}") from e
    if not isinstance(manifest, dict):
        raise DatasetError(f"corrupt manifest {path}: not a JSON object")
    if manifest.get("format") != FORMAT_NAME:
        raise DatasetError(f"{path} is not a {FORMAT_NAME} manifest (format={manifest.get('format')!r})")
    if manifest.get("version") != FORMAT_VERSION:
        raise DatasetError(f"{path}: unsupported manifest version {manifest.get('version')!r}")
    return manifest


def empty_manifest(settings: dict) -> dict:
    return {"format": FORMAT_NAME, "version": FORMAT_VERSION, "num_tokens": NUM_TOKENS,
            "vocab_size": VOCAB_SIZE, "num_actions": NUM_ACTIONS, "settings": settings,
            "splits": {s: {"shards": []} for s in SPLITS}, "counts": {}}


def update_counts(manifest: dict) -> dict:
    counts = {}
    for split, info in manifest["splits"].items():
        shards = info["shards"]
        actions_hist = np.zeros(NUM_ACTIONS, dtype=np.int64)
        for s in shards:
            actions_hist += np.asarray(s.get("action_counts", [0] * NUM_ACTIONS), dtype=np.int64)
        counts[split] = {
            "shards": len(shards),
            "samples": int(sum(s["num_samples"] for s in shards)),
            "instances": int(sum(s.get("num_instances", 0) for s in shards)),
            "solved": int(sum(s.get("num_solved", 0) for s in shards)),
            "duplicates_removed": int(sum(s.get("duplicates_removed", 0) for s in shards)),
            "action_counts": actions_hist.tolist(),
        }
    manifest["counts"] = counts
    return manifest


def verify_dataset(root: Path, checksums: bool = True) -> dict:
    """Check every shard listed in the manifest exists, has the right shape and (optionally) checksum."""
    root = Path(root)
    manifest = read_manifest(root)
    for split, info in manifest["splits"].items():
        for s in info["shards"]:
            for kind in ("tokens", "actions"):
                path = root / s[kind]
                if not path.exists():
                    raise DatasetError(f"{root}: shard file {s[kind]} listed in the manifest is missing")
                check_shard_file(path, s, kind)
                if checksums and file_digest(path) != s["sha256"][kind]:
                    raise DatasetError(f"{root}: shard file {s[kind]} is corrupt (sha256 mismatch)")
            tokens, actions = open_npy_pair(root / s["tokens"], root / s["actions"])
            if len(actions) != s["num_samples"]:
                raise DatasetError(f"{root}: {s['actions']} has {len(actions)} rows, manifest says {s['num_samples']}")
    return manifest



def verify_shards(root: Path, entries: list[dict]) -> None:
    """Check the files of these manifest entries against their recorded sha256, by content,
    every time (a file's size, mtime or inode prove nothing about its bytes). DatasetError
    names the first missing or corrupt file."""
    bad = find_bad_shards(root, entries)
    if bad:
        raise DatasetError(f"{root}: {bad[0][1]}")


def find_bad_shards(root: Path, entries: list[dict]) -> list[tuple[dict, str]]:
    """(entry, reason) for each entry with a missing file, a file that is not a regular file
    of at most its rows' size, or a file whose sha256 differs from the manifest's."""
    root = Path(root)
    bad = []
    for s in entries:
        for kind in ("tokens", "actions"):
            want = s.get("sha256", {}).get(kind)
            path = root / s[kind]
            if not os.path.lexists(path):
                bad.append((s, f"shard file {s[kind]} listed in the manifest is missing"))
                break
            try:
                check_shard_file(path, s, kind)
            except DatasetError as e:
                bad.append((s, str(e)))
                break
            if want is not None and file_digest(path) != want:
                bad.append((s, f"shard file {s[kind]} is corrupt (its sha256 differs from the manifest's)"))
                break
    return bad


def shard_bytes(entry: dict, kind: str) -> int:
    """The most bytes the `kind` file of a manifest entry may have: its rows, plus a header."""
    try:
        rows = int(entry["num_samples"])
    except (KeyError, TypeError, ValueError, OverflowError):
        raise DatasetError(f"manifest entry {entry.get(kind)!r} has no valid num_samples") from None
    if rows < 0:
        raise DatasetError(f"manifest entry {entry.get(kind)!r}: num_samples {rows} is negative")
    return NPY_HEADER_BYTES + rows * (NUM_TOKENS if kind == "tokens" else 1)


def check_shard_file(path: Path, entry: dict, kind: str) -> None:
    """DatasetError unless `path` is a regular file no larger than its entry's rows take (a
    FIFO or a device named in a manifest is refused before it is opened)."""
    try:
        check_input_file(path, "shard file", shard_bytes(entry, kind))
    except InputFileError as e:
        raise DatasetError(str(e)) from None


def open_npy_pair(tokens_path: Path, actions_path: Path) -> tuple[np.ndarray, np.ndarray]:
    for path in (tokens_path, actions_path):
        try:
            check_input_file(path, "shard file")
        except InputFileError as e:
            raise DatasetError(str(e)) from None
    try:
        tokens = np.load(tokens_path, mmap_mode="r", allow_pickle=False)
        actions = np.load(actions_path, mmap_mode="r", allow_pickle=False)
    except (OSError, ValueError, SyntaxError, EOFError, tokenize.TokenError) as e:
        # np.load parses the header with ast.literal_eval: a damaged header is a SyntaxError,
        # or tokenize's TokenError for an unterminated one
        detail = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise DatasetError(f"cannot read shard {tokens_path} / {actions_path}: {detail}") from e
    if tokens.dtype != np.uint8 or actions.dtype != np.uint8:
        raise DatasetError(f"shard {tokens_path}: expected uint8 arrays, got {tokens.dtype} / {actions.dtype}")
    if tokens.ndim != 2 or tokens.shape[1] != NUM_TOKENS or actions.shape != (tokens.shape[0],):
        raise DatasetError(f"shard {tokens_path}: bad shapes {tokens.shape} / {actions.shape}")
    return tokens, actions

