"""The collection driver: build (or resume) a dataset of shards, in worker processes or a pool.

A shard is a fixed, deterministic range of instance seeds, so a shard's content never depends
on the number of workers or on interruptions. Shards are written atomically and recorded in
manifest.json as they complete; running the driver again with the same settings skips
completed shards (resume) and rebuilds vanished or corrupt ones. `mapf-gpt generate` runs it
with expert shards, `mapf-gpt ddg` with its own.
"""
from __future__ import annotations

import contextlib
import ctypes
import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

from mapf_gpt_core.constants import GENERATE_TRAIN_SEEDS, GENERATE_VAL_SEEDS
from mapf_gpt_core.errors import OptionError
from mapf_gpt_core.fileio import atomic_write_json
from training.expert_data import shard_job
from training.shards import MANIFEST, DatasetError, empty_manifest, find_bad_shards, read_manifest, update_counts
from training.workers import capped_workers


def split_seeds(settings: dict, split: str, shards: int) -> range:
    """The instance seeds of a split's first `shards` shards."""
    per = settings["seeds"]["instances_per_shard"]
    base = settings["seeds"]["train_base" if split == "train" else "val_base"]
    return range(base, base + shards * per)


def check_seed_ranges(settings: dict, shards: int, val_shards: int) -> None:
    """Refuse a dataset whose instance seeds would leave its split's range (and so could meet
    the other split's, or the held-out set's)."""
    for split, count, allowed in (("train", shards, GENERATE_TRAIN_SEEDS), ("val", val_shards, GENERATE_VAL_SEEDS)):
        seeds = split_seeds(settings, split, count)
        if len(seeds) and not (allowed.start <= seeds.start and seeds.stop <= allowed.stop):
            raise OptionError(f"--seed {settings['seeds']['dataset_seed']} with {count} {split} shards of "
                              f"{settings['seeds']['instances_per_shard']} instances needs instance seeds "
                              f"{seeds.start}..{seeds.stop - 1}, outside the {split} range "
                              f"{allowed.start}..{allowed.stop - 1}")


# ----------------------------------------------------------------------------- the driver

def generate(root: Path, settings: dict, shards: int, val_shards: int, workers: int = 1,
             progress: bool = True, work=None, pool=None) -> dict:
    """Create or resume a dataset; return the final manifest. `work(job) -> (split, entry)`
    builds and writes one shard (default: expert data; training.ddg passes its own), run in
    `workers` processes; or `pool(jobs)` yields (split, entry) for the jobs as they finish
    (training.ray_backend.RayShardPool: Ray tasks), and `work` and `workers` are not used."""
    work = work or shard_job
    root = Path(root)
    remove_temporaries(root)
    if (root / MANIFEST).exists():
        manifest = read_manifest(root)
        if manifest["settings"] != settings:
            diff = {k: (manifest["settings"].get(k), settings.get(k)) for k in settings
                    if manifest["settings"].get(k) != settings.get(k)}
            raise DatasetError(f"{root} was generated with other settings {json.dumps(diff)}; "
                               "use the same options to resume, or a new --out")
    else:
        root.mkdir(parents=True, exist_ok=True)
        manifest = empty_manifest(settings)
    done = {}
    for split in ("train", "val"):
        entries = manifest["splits"][split]["shards"]
        bad = find_bad_shards(root, entries)  # vanished or corrupt shards are rebuilt
        for entry, reason in bad:
            print(f"warning: {root}: {reason}; rebuilding it", file=sys.stderr, flush=True)
        bad_indices = {entry["index"] for entry, _ in bad}
        done[split] = {s["index"] for s in entries if s["index"] not in bad_indices}
    for split in ("train", "val"):  # drop the manifest entries of shards to rebuild
        manifest["splits"][split]["shards"] = [s for s in manifest["splits"][split]["shards"] if s["index"] in done[split]]
    jobs = [(str(root), settings, split, i) for split, count in (("val", val_shards), ("train", shards))
            for i in range(count) if i not in done[split]]
    atomic_write_json(root / MANIFEST, update_counts(manifest))
    if not jobs:
        return manifest

    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(jobs), unit="shard", desc=f"generate {root.name}", dynamic_ncols=True)
    t0 = time.time()
    new_samples = 0

    def record(split, entry):
        nonlocal new_samples
        manifest["splits"][split]["shards"].append(entry)
        manifest["splits"][split]["shards"].sort(key=lambda s: s["index"])
        atomic_write_json(root / MANIFEST, update_counts(manifest))
        new_samples += entry["num_samples"]
        if bar is not None:
            bar.update(1)
            bar.set_postfix(samples=new_samples, samples_per_s=f"{new_samples / max(time.time() - t0, 1e-9):.0f}")

    workers = capped_workers(workers, len(jobs)) if pool is None else workers
    try:
        with _stop_on_sigterm():
            if pool is not None:
                for split, entry in pool(jobs):
                    record(split, entry)
            elif workers <= 1:
                for job in jobs:
                    record(*work(job))
            else:
                import multiprocessing as mp
                ctx = mp.get_context("spawn")  # no inherited threads (tqdm, numba) in the workers
                # leaving the block (a signal, an error) terminates the workers at once
                with ctx.Pool(workers, initializer=_die_with, initargs=(os.getpid(),)) as pool:
                    for split, entry in pool.imap_unordered(work, jobs):
                        record(split, entry)
    finally:
        if bar is not None:
            bar.close()
        remove_temporaries(root)  # of shards whose writer was stopped mid-write
    return manifest


class Stopped(Exception):
    """SIGTERM reached `generate`: completed shards are in the manifest, the rest resume."""


@contextlib.contextmanager
def _stop_on_sigterm():
    """SIGTERM raises Stopped in the main thread, so that the worker pool is torn down and
    the caller reports it (the default action would leave the workers running)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def stop(signum, frame):
        raise Stopped("stopped by SIGTERM")

    old = signal.signal(signal.SIGTERM, stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def _die_with(parent: int) -> None:
    """Pool worker start-up: die with the main process even when it is killed (SIGKILL gives
    it no chance to stop us), so that no worker writes a shard the manifest never lists."""
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG
    if os.getppid() != parent:  # the main process died before the line above
        os._exit(1)


def remove_temporaries(root: Path) -> None:
    """Remove the temporary files that a stopped shard writer left (fileio.atomic_write names
    them .NAME.RANDOM.tmp beside NAME)."""
    for split in ("train", "val"):
        for tmp in (Path(root) / split).glob(".shard_*.tmp"):
            tmp.unlink(missing_ok=True)
