"""`mapf-gpt grow`: make trained weights deeper without changing what they compute.

The new transformer blocks go in before the last block with zero output projections, so the
grown policy acts exactly as the original until fine-tuning (`mapf-gpt train --init-from`,
`mapf-gpt ddg --weights`) puts the extra capacity to use. A policy trained at the size a small
machine affords thus continues at a larger size without starting over.
"""
from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path

from mapf_gpt_core.config import add_options, option
from mapf_gpt_core.errors import OptionError

DESCRIPTION = " ".join(__doc__.split("\n\n")[0].split()) + " " + " ".join(__doc__.split("\n\n")[1].split())


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_options(p, GrowOptions)


@dataclass
class GrowOptions:
    """`mapf-gpt grow`'s options."""

    weights: str = option(None, "the checkpoint to grow (MAPF-GPT layout)", required=True)
    n_layer: int = option(None, "transformer layers of the grown model (more than the checkpoint "
                          "has)", required=True)
    out: str = option(None, "where to write the grown checkpoint", required=True)
    seed: int = option(0, "seed of the new blocks' input projections")


def grow(weights: Path, n_layer: int, out: Path, seed: int = 0) -> Path:
    import torch

    from mapf_gpt_core.checkpoint import read_checkpoint, save_checkpoint
    from mapf_gpt_core.model import grow_depth

    ckpt = read_checkpoint(weights)
    if n_layer <= ckpt.config.n_layer:
        raise OptionError(f"--n-layer must exceed the model's {ckpt.config.n_layer} layers, got {n_layer}")
    grown = grow_depth(ckpt.model, n_layer, seed)
    probe = torch.randint(0, ckpt.config.vocab_size, (64, ckpt.config.block_size),
                          generator=torch.Generator().manual_seed(seed))
    with torch.no_grad():
        gap = (grown.eval()(probe) - ckpt.model(probe)).abs().max().item()
    if gap > 1e-4:  # the whole point is an unchanged policy: refuse to write one that is not
        raise RuntimeError(f"grown model differs from {weights} by {gap:.2e} in its logits")
    grown_from = {"weights": str(weights), "sha256": ckpt.sha256, "n_layer": ckpt.config.n_layer}
    keep = {k: ckpt.metadata[k] for k in ("iter_num", "best_val_loss") if k in ckpt.metadata}
    return save_checkpoint(out, grown, grown_from=grown_from, **keep)


def main(args: argparse.Namespace) -> int:
    from mapf_gpt_core.commands.outputs import check_outputs

    check_outputs(files={"--out": args.out}, inputs={"--weights": args.weights})
    path = grow(Path(args.weights), args.n_layer, Path(args.out), args.seed)
    print(f"wrote {path}: {args.n_layer} layers, same actions as {args.weights}")
    return 0
