"""Reading datasets for training: every supported source memory-mapped, and the deterministic,
resumable shuffled batches drawn from them (with an optional fixed share of a second dataset)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mapf_gpt_core.errors import OptionError
from training.arrow_ipc import read_arrow
from training.shards import (MANIFEST, NUM_ACTIONS, NUM_TOKENS, VOCAB_SIZE, DatasetError, check_pairs,
                             open_npy_pair, read_manifest, verify_shards)


@dataclass
class Source:
    """One memory-mapped block of pairs (a shard, or one record batch of an Arrow file)."""
    name: str
    tokens: np.ndarray
    actions: np.ndarray

    def __len__(self) -> int:
        return len(self.actions)


def open_sources(spec: str | Path, split: str = "train", checksums: bool = True) -> list[Source]:
    """Open a dataset for reading without loading it.

    `spec` may be a dataset folder with a manifest (its `split` is used), a folder of `.arrow` files
    (MAPF-GPT's published dataset: all files in it, sorted), a single `.arrow` file, or a
    `DIR/train`-style subfolder of .npy shards without a manifest. With a manifest, each shard
    file of the split is checked against its recorded sha256 (by content, every time:
    `shards.verify_shards`) unless `checksums` is False."""
    root = Path(spec)
    if not root.exists():
        raise DatasetError(f"dataset {root} does not exist")
    sources: list[Source] = []
    if root.is_dir() and (root / MANIFEST).exists():
        manifest = read_manifest(root)
        if split not in manifest["splits"]:
            raise DatasetError(f"{root}: no split {split!r} (have {sorted(manifest['splits'])})")
        entries = sorted(manifest["splits"][split]["shards"], key=lambda s: s["index"])
        for s in entries:
            for kind in ("tokens", "actions"):
                if not (root / s[kind]).exists():
                    raise DatasetError(f"{root}: shard file {s[kind]} listed in the manifest is missing")
        if checksums:
            verify_shards(root, entries)
        for s in entries:
            tokens, actions = open_npy_pair(root / s["tokens"], root / s["actions"])
            if len(actions) != s["num_samples"]:
                raise DatasetError(f"{root}: {s['actions']} has {len(actions)} rows, manifest says {s['num_samples']}")
            sources.append(Source(s["tokens"], tokens, actions))
    elif root.is_file() and root.suffix == ".arrow":
        sources += [Source(f"{root.name}#{i}", t, a) for i, (t, a) in enumerate(read_arrow(root))]
    elif root.is_dir():
        arrows = sorted(root.glob("*.arrow"))
        shards = sorted(root.glob("*.tokens.npy"))
        for path in arrows:
            sources += [Source(f"{path.name}#{i}", t, a) for i, (t, a) in enumerate(read_arrow(path))]
        for path in shards:
            act = path.with_name(path.name.replace(".tokens.npy", ".actions.npy"))
            if not act.exists():
                raise DatasetError(f"{path} has no matching {act.name}")
            tokens, actions = open_npy_pair(path, act)
            sources.append(Source(path.name, tokens, actions))
        if not arrows and not shards:
            raise DatasetError(f"{root} holds no {MANIFEST}, .arrow files or .tokens.npy shards")
    else:
        raise DatasetError(f"{root}: expected a dataset folder, a folder of .arrow files or an .arrow file")
    sources = [s for s in sources if len(s)]
    if not sources:
        raise DatasetError(f"dataset {root} (split {split}) is empty")
    return sources


def load_all(spec: str | Path, split: str = "train") -> tuple[np.ndarray, np.ndarray]:
    """Read a whole dataset into RAM (for conversion and small sets)."""
    sources = open_sources(spec, split)
    tokens = np.concatenate([np.asarray(s.tokens) for s in sources])
    actions = np.concatenate([np.asarray(s.actions) for s in sources])
    check_pairs(tokens, actions, str(spec))
    return tokens, actions



class BatchLoader:
    """Deterministic, resumable shuffled batches over memory-mapped sources.

    Each epoch permutes the order of the sources, then walks them in groups of `mix_sources`,
    shuffling rows inside a group: memory stays bounded by one group's index array while batches
    still mix several shards. The position (epoch, batch) is the whole state, so a resumed run
    continues with exactly the batch it would have seen. With DDP, rank r of w takes batches
    r, r+w, r+2w, ... of the same global order, so ranks never see the same batch."""

    def __init__(self, sources: list[Source], batch_size: int, seed: int = 0, rank: int = 0,
                 world_size: int = 1, mix_sources: int = 8, drop_last: bool = True):
        if batch_size <= 0:
            raise OptionError(f"batch_size must be positive, got {batch_size}")
        if not sources:
            raise DatasetError("no data to load")
        self.sources = sources
        self.batch_size = batch_size
        self.seed = seed
        self.rank = rank
        self.world_size = world_size
        self.mix_sources = max(1, mix_sources)
        self.drop_last = drop_last
        self.sizes = np.array([len(s) for s in sources], dtype=np.int64)
        self.offsets = np.concatenate([[0], np.cumsum(self.sizes)])  # global row = offsets[source] + row
        self.num_samples = int(self.sizes.sum())
        if drop_last and self.num_samples < batch_size * world_size:
            raise DatasetError(f"dataset has {self.num_samples} samples, fewer than one batch "
                               f"({batch_size} x {world_size} ranks)")
        self.epoch = 0
        self.position = 0  # global batch index within the epoch (all ranks)

    def state_dict(self) -> dict:
        return {"epoch": self.epoch, "position": self.position, "seed": self.seed, "num_samples": self.num_samples}

    def load_state_dict(self, state: dict) -> None:
        self.epoch = int(state["epoch"])
        self.position = int(state["position"])

    def _epoch_groups(self, epoch: int):
        rng = np.random.default_rng([self.seed, epoch])
        order = rng.permutation(len(self.sources))
        for g in range(0, len(order), self.mix_sources):
            members = order[g:g + self.mix_sources]
            # one int64 global row number per row (8 bytes a row for the group, nothing more)
            index = np.concatenate([np.arange(self.offsets[m], self.offsets[m + 1], dtype=np.int64) for m in members])
            yield index[rng.permutation(len(index))]

    def _epoch_batches(self, epoch: int):
        """All batches of an epoch as arrays of global row numbers, in global order."""
        carry = np.empty(0, np.int64)
        for index in self._epoch_groups(epoch):
            index = np.concatenate([carry, index]) if len(carry) else index
            n_full = len(index) // self.batch_size
            for b in range(n_full):
                yield index[b * self.batch_size:(b + 1) * self.batch_size]
            carry = index[n_full * self.batch_size:]
        if len(carry) and not self.drop_last:
            yield carry

    def batches_per_epoch(self) -> int:
        if self.drop_last:
            return self.num_samples // self.batch_size
        return -(-self.num_samples // self.batch_size)

    def gather(self, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Copy the rows named by global row numbers out of the memory maps."""
        tokens = np.empty((len(index), NUM_TOKENS), np.uint8)
        actions = np.empty(len(index), np.uint8)
        src = np.searchsorted(self.offsets, index, side="right") - 1
        for m in np.unique(src):
            sel = np.flatnonzero(src == m)
            rows = index[sel] - self.offsets[m]
            order = np.argsort(rows, kind="stable")  # ascending rows read the map sequentially
            s = self.sources[m]
            tokens[sel[order]] = s.tokens[rows[order]]
            actions[sel[order]] = s.actions[rows[order]]
        if tokens.size and (tokens.max() >= VOCAB_SIZE or actions.max() >= NUM_ACTIONS):
            raise DatasetError("dataset holds values outside the token vocabulary or action range "
                               f"(token max {int(tokens.max())}, action max {int(actions.max())})")
        return tokens, actions

    def __iter__(self):
        """Endless stream of this rank's (tokens uint8 (B,256), actions uint8 (B,)) batches."""
        w = self.world_size
        while True:
            skip = self.position
            # every rank stops at the same whole round, so ranks stay in step across epochs
            usable = (self.batches_per_epoch() // w) * w
            for i, index in enumerate(self._epoch_batches(self.epoch)):
                if i >= usable:
                    break
                if i < skip or i % w != self.rank:
                    continue
                # position = end of this round of w batches: a resumed rank r starts the next round
                self.position = (i // w + 1) * w
                yield self.gather(index)
            self.epoch += 1
            self.position = 0


class MixedLoader:
    """Batches that take a fixed share of rows from a second loader: DDG's fine-tuning recipe
    (new data mixed 1:3 with the original, i.e. a quarter of every batch). Both loaders keep
    their own resumable position; the state is the pair."""

    def __init__(self, main: BatchLoader, mix: BatchLoader):
        self.main, self.mix = main, mix
        self.num_samples = main.num_samples + mix.num_samples
        self.seed = main.seed

    def state_dict(self) -> dict:
        return {"main": self.main.state_dict(), "mix": self.mix.state_dict(),
                "num_samples": self.num_samples, "seed": self.seed}

    def load_state_dict(self, state: dict) -> None:
        self.main.load_state_dict(state["main"])
        self.mix.load_state_dict(state["mix"])

    def __iter__(self):
        for (t1, a1), (t2, a2) in zip(self.main, self.mix):
            yield np.concatenate([t1, t2]), np.concatenate([a1, a2])


def mixed_loader(main_sources: list[Source], mix_sources_: list[Source], batch_size: int,
                 fraction: float, seed: int = 0, rank: int = 0, world_size: int = 1,
                 mix_sources: int = 8) -> MixedLoader:
    """A MixedLoader whose batches hold round(fraction * batch_size) rows of `mix_sources_`."""
    if not 0.0 < fraction < 1.0:
        raise OptionError(f"the mix fraction must be in (0, 1), got {fraction}")
    k = int(round(fraction * batch_size))
    if not 0 < k < batch_size:
        raise OptionError(f"a mix fraction of {fraction} leaves no rows of one source in a batch of {batch_size}")
    return MixedLoader(
        BatchLoader(main_sources, batch_size - k, seed, rank, world_size, mix_sources),
        BatchLoader(mix_sources_, k, seed + 1, rank, world_size, mix_sources))


def open_many(specs: str, split: str = "train") -> list[Source]:
    """open_sources over a comma-separated list of datasets (e.g. every DDG iteration so far)."""
    out: list[Source] = []
    for spec in [s.strip() for s in str(specs).split(",") if s.strip()]:
        out += open_sources(spec, split)
    if not out:
        raise DatasetError(f"no datasets in {specs!r}")
    return out

