"""The fine-tuning ablation as the paper's Fig. 4 draws it: validation loss and success rate
on mazes (32, 48 and 64 agents, the selection draw) against iterations, one line per mode
(DDG, DAgger, plain expert data), all from the same behavioural-cloning start (iteration 0).

    .venv/bin/python benchmarks/plot_ablation.py [--results benchmarks/results/ablation/results.json] \\
        [--out benchmarks/results/ablation/ablation.png]

The results file is the one benchmarks/results/ablation/README.md describes: {"start": {...},
"modes": {mode: [{"iteration": k, "val_loss": ..., "CSR_mean": ..., "CSR_mean_se": ...,
"ISR_mean": ..., "CSR_maze16": ...}, ...]}}. Points a run has not scored yet are left out;
a panel appears when at least one point has its value.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
PANELS = (("val_loss", None, "validation loss (BC data)"),
          ("CSR_mean", "CSR_mean_se", "CSR, mazes 32/48/64 agents"),
          ("ISR_mean", None, "ISR, mazes 32/48/64 agents"),
          ("CSR_maze16", "CSR_maze16_se", "CSR, mazes 16 agents (extra row)"))
STYLE = {"ddg": ("DDG", "tab:blue"), "dagger": ("DAgger", "tab:orange"), "plain": ("plain expert data", "tab:green")}


def series(results: dict, mode: str, key: str, err: str | None) -> tuple[list, list, list]:
    """(x, y, yerr) of one mode: x = 0 is the shared start, x = k + 1 follows iteration k."""
    points = [(0, results["start"])] + [(r["iteration"] + 1, r) for r in results["modes"].get(mode, [])]
    points = [(x, r) for x, r in points if key in r]
    return ([x for x, _ in points], [r[key] for _, r in points],
            [r.get(err, 0.0) for _, r in points] if err else None)


def key_present(results: dict, key: str):
    """Whether each scored point (the start and every iteration of every mode) has `key`."""
    yield key in results["start"]
    for rows in results["modes"].values():
        yield from (key in r for r in rows)


def plot(results: dict, out: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    panels = [p for p in PANELS if any(key_present(results, p[0]))]
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 3.4), squeeze=False)
    axes = axes[0]
    for ax, (key, err, title) in zip(axes, panels):
        for mode, (label, color) in STYLE.items():
            x, y, yerr = series(results, mode, key, err)
            if not x:
                continue
            ax.plot(x, y, marker="o", ms=3.5, color=color, label=label)
            if yerr:
                lo = [a - e for a, e in zip(y, yerr)]
                hi = [a + e for a, e in zip(y, yerr)]
                ax.fill_between(x, lo, hi, color=color, alpha=0.15, linewidth=0)
        if err:
            ax.text(0.02, 0.97, "band: ±1 standard error", transform=ax.transAxes, va="top", fontsize=8)
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("iterations done (0 = BC start)")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--results", default=str(HERE / "results" / "ablation" / "results.json"))
    p.add_argument("--out", default=str(HERE / "results" / "ablation" / "ablation.png"))
    args = p.parse_args()
    try:
        results = json.loads(Path(args.results).read_text())
    except (OSError, ValueError) as e:
        print(f"error: cannot read {args.results}: {e}", file=sys.stderr)
        return 2
    if "start" not in results or "modes" not in results:
        print(f"error: {args.results} has no 'start' and 'modes' (see the docstring)", file=sys.stderr)
        return 2
    plot(results, Path(args.out))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
