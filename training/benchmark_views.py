"""Views of a benchmark results.csv: CSR plot, SoC-ratio plot, Markdown summary.

- `csr.png`: CSR against the number of agents, one panel per suite, one line per algorithm,
  with a 95 % Wilson score interval for the proportion of solved instances as the band
  (MAPF-GPT's plots use seaborn's bootstrap interval of the mean; Wilson is the closed form
  for a proportion and stays inside [0, 1] at CSR 0 or 1, where a bootstrap band collapses).
- `soc_ratio.png`: SoC divided by LaCAM*'s SoC on the same instance, as box plots per suite
  and agent count, over the instances both solved (CSR 1); a failed episode's SoC counts
  the episode limit, not a solution cost, so it is left out, and the summary says how many
  pairs each box holds.
- `summary.md`: one table per suite with CSR [95 % CI], ISR, SoC, the median SoC ratio and
  the mean runtime per (agents, algorithm), and the paper's published statements beside them.
"""
from __future__ import annotations

import csv
import math
from collections import defaultdict
from pathlib import Path

import numpy as np

Z95 = 1.959963984540054  # two-sided 95 % normal quantile
REFERENCE = "lacam*"

# MAPF-GPT-DDG (the paper) gives its Fig. 2 (success rate) and Fig. 3 (SoC ratio) as plots
# only: no number of them is in its text. What the text states, per suite:
PAPER_STATEMENTS = {
    "random": "on par with MAPF-GPT-85M; SCRIMP significantly worse",
    "mazes": "significantly outperforms MAPF-GPT-85M; SCRIMP significantly worse",
    "warehouse": "significantly outperforms MAPF-GPT-85M; SCRIMP best",
    "cities": "on par with MAPF-GPT-85M; all approaches but DCC close",
    "puzzles": "not in the paper's figures",
}
PAPER_SOC = ("SoC ratio to LaCAM*: MAPF-GPT-DDG close to or slightly better than MAPF-GPT-85M, "
             "better than all other competitors")

NUMERIC = {"agents": int, "seed": int, "CSR": float, "ISR": float, "SoC": float,
           "makespan": float, "runtime": float}


def load_results(path) -> list[dict]:
    """results.csv rows with numeric columns converted."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        for k, conv in NUMERIC.items():
            r[k] = conv(r[k])
    return rows


def wilson_interval(successes, trials, z: float = Z95):
    """Wilson score interval of a binomial proportion: (low, high), elementwise.

    centre = (p + z^2 / 2n) / (1 + z^2 / n),
    half   = z / (1 + z^2 / n) * sqrt(p (1 - p) / n + z^2 / 4n^2)."""
    k = np.asarray(successes, dtype=float)
    n = np.asarray(trials, dtype=float)
    if np.any(n <= 0) or np.any(k < 0) or np.any(k > n):
        raise ValueError("need 0 <= successes <= trials and trials > 0")
    p = k / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z / denom * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return np.clip(centre - half, 0.0, 1.0), np.clip(centre + half, 0.0, 1.0)


def _labels(rows: list[dict]) -> dict[tuple, str]:
    """(algorithm, weights) -> legend label; the weights id is shown only where one
    algorithm ran with several weights."""
    ids = defaultdict(set)
    for r in rows:
        ids[r["algorithm"]].add(r["weights"])
    out = {}
    for alg, ws in ids.items():
        for w in ws:
            out[(alg, w)] = f"{alg} ({w[:8]})" if len(ws) > 1 and w else alg
    return out


def _order(labels) -> list[str]:
    """Policies first (as in the paper's legends), then the experts and the baseline."""
    rank = {"policy": 0, "lacam*": 2, "pibt": 3, "baseline": 4}
    return sorted(set(labels), key=lambda s: (rank.get(s.split(" ")[0].split("+")[0], 1), s))


def suite_order(rows) -> list[str]:
    from training.benchmark_suites import SUITES

    present = {r["suite"] for r in rows}
    return [s for s in SUITES if s in present] + sorted(present - set(SUITES))


def aggregate(rows: list[dict]) -> dict[tuple, dict]:
    """(suite, label, agents) -> n, solved, CSR, CSR_low, CSR_high, ISR, SoC, runtime,
    ratio_median, ratio_pairs (SoC / LaCAM*'s SoC over the instances both solved)."""
    labels = _labels(rows)
    reference = {(r["suite"], r["map"], r["agents"], r["seed"]): r for r in rows
                 if r["algorithm"] == REFERENCE}
    groups = defaultdict(list)
    for r in rows:
        groups[(r["suite"], labels[(r["algorithm"], r["weights"])], r["agents"])].append(r)
    out = {}
    for key, rs in groups.items():
        n = len(rs)
        solved = sum(r["CSR"] == 1.0 for r in rs)
        lo, hi = wilson_interval(solved, n)
        ratios = []
        for r in rs:
            ref = reference.get((r["suite"], r["map"], r["agents"], r["seed"]))
            if ref is not None and ref["CSR"] == 1.0 and r["CSR"] == 1.0 and ref["SoC"] > 0:
                ratios.append(r["SoC"] / ref["SoC"])
        out[key] = {"n": n, "solved": solved, "CSR": solved / n, "CSR_low": float(lo),
                    "CSR_high": float(hi), "ISR": float(np.mean([r["ISR"] for r in rs])),
                    "SoC": float(np.mean([r["SoC"] for r in rs])),
                    "runtime": float(np.mean([r["runtime"] for r in rs])),
                    "ratios": ratios,
                    "ratio_median": float(np.median(ratios)) if ratios else math.nan,
                    "ratio_pairs": len(ratios)}
    return out


def _pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


_TITLES = {"random": "Random", "mazes": "Mazes", "warehouse": "Warehouse",
           "cities": "Cities Tiles", "puzzles": "Puzzles"}
_LOG_X = {"random", "mazes"}  # as MAPF-GPT's configs plot them


def _panels(plt, count: int, width: float = 3.0, height: float = 2.7):
    fig, axes = plt.subplots(1, count, figsize=(width * count, height), squeeze=False, dpi=150)
    return fig, axes[0]


def _agent_ticks(ax, suite: str, counts: list[int]) -> None:
    from matplotlib.ticker import NullFormatter, ScalarFormatter

    if suite in _LOG_X and min(counts) > 0 and len(counts) > 1:
        ax.set_xscale("log", base=2)
        ax.xaxis.set_major_formatter(ScalarFormatter())
        ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xticks(counts)
    ax.set_xticklabels([str(c) for c in counts])


def plot_csr(rows: list[dict], path) -> Path:
    plt = _pyplot()
    stats = aggregate(rows)
    suites = suite_order(rows)
    fig, axes = _panels(plt, len(suites))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    labels = _order(k[1] for k in stats)
    markers = "os^Dv<>p"
    for ax, suite in zip(axes, suites):
        counts = sorted({k[2] for k in stats if k[0] == suite})
        for i, label in enumerate(labels):
            xs = [n for n in counts if (suite, label, n) in stats]
            if not xs:
                continue
            s = [stats[(suite, label, n)] for n in xs]
            c = colours[i % len(colours)]
            ax.plot(xs, [v["CSR"] for v in s], marker=markers[i % len(markers)], ms=4, lw=1.8,
                    color=c, label=label)
            ax.fill_between(xs, [v["CSR_low"] for v in s], [v["CSR_high"] for v in s], color=c,
                            alpha=0.18, lw=0)
        _agent_ticks(ax, suite, counts)
        ax.set_ylim(-0.03, 1.03)
        ax.set_title(_TITLES.get(suite, suite), fontsize=10)
        ax.set_xlabel("agents", fontsize=9)
        ax.grid(alpha=0.3)
        ax.tick_params(labelsize=8)
    axes[0].set_ylabel("success rate (CSR)", fontsize=9)
    handles, names = axes[0].get_legend_handles_labels()
    fig.legend(handles, names, loc="lower center", ncol=len(names), fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path


def plot_soc_ratio(rows: list[dict], path) -> Path:
    plt = _pyplot()
    stats = aggregate(rows)
    suites = suite_order(rows)
    labels = [lab for lab in _order(k[1] for k in stats) if lab != REFERENCE]
    fig, axes = _panels(plt, len(suites))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    all_labels = _order(k[1] for k in stats)
    width = 0.8 / max(len(labels), 1)
    for ax, suite in zip(axes, suites):
        counts = sorted({k[2] for k in stats if k[0] == suite})
        for j, label in enumerate(labels):
            data, pos = [], []
            for i, n in enumerate(counts):
                v = stats.get((suite, label, n))
                if v and v["ratios"]:
                    data.append(v["ratios"])
                    pos.append(i + (j - (len(labels) - 1) / 2) * width)
            if not data:
                continue
            c = colours[all_labels.index(label) % len(colours)]
            ax.boxplot(data, positions=pos, widths=width * 0.85, patch_artist=True,
                       showfliers=True, flierprops={"markersize": 2, "markeredgecolor": c},
                       boxprops={"facecolor": c, "alpha": 0.55, "edgecolor": c},
                       medianprops={"color": "black", "lw": 1}, whiskerprops={"color": c},
                       capprops={"color": c})
            ax.plot([], [], color=c, lw=6, alpha=0.55, label=label)
        ax.axhline(1.0, color="grey", lw=0.8, ls="--")
        ax.set_xticks(range(len(counts)))
        ax.set_xticklabels([str(n) for n in counts])
        ax.set_xlim(-0.6, len(counts) - 0.4)
        ax.set_title(_TITLES.get(suite, suite), fontsize=10)
        ax.set_xlabel("agents", fontsize=9)
        ax.grid(alpha=0.3, axis="y")
        ax.tick_params(labelsize=8)
    axes[0].set_ylabel("SoC / LaCAM* SoC (both solved)", fontsize=9)
    handles, names = [], []
    for ax in axes:
        for h, n in zip(*ax.get_legend_handles_labels()):
            if n not in names:
                handles.append(h)
                names.append(n)
    if handles:
        fig.legend(handles, names, loc="lower center", ncol=len(names), fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path


def _fmt(x: float, digits: int) -> str:
    return "—" if math.isnan(x) else f"{x:.{digits}f}"


def summary_markdown(rows: list[dict]) -> str:
    stats = aggregate(rows)
    lines = ["# POGEMA benchmark summary", "",
             "CSR with its 95 % Wilson interval; ISR and SoC are means over the instances; "
             "SoC / LaCAM* is the median ratio over the instances both solved (their count in "
             "brackets); runtime is the mean wall time of an episode (LaCAM* / PIBT: planning "
             "time), in seconds.", "",
             "The paper's Fig. 2 and Fig. 3 are plots only: it publishes no numbers for them, so "
             "the last column quotes what its text says about MAPF-GPT-DDG on that map type. "
             f"{PAPER_SOC}.", ""]
    for suite in suite_order(rows):
        lines += [f"## {_TITLES.get(suite, suite)}", "",
                  "| agents | algorithm | instances | CSR [95 % CI] | ISR | SoC | SoC / LaCAM* | "
                  "runtime s | paper (MAPF-GPT-DDG) |",
                  "| ---: | --- | ---: | --- | ---: | ---: | ---: | ---: | --- |"]
        labels = _order(k[1] for k in stats if k[0] == suite)
        counts = sorted({k[2] for k in stats if k[0] == suite})
        first = True
        for n in counts:
            for label in labels:
                v = stats.get((suite, label, n))
                if v is None:
                    continue
                ratio = "—" if label == REFERENCE else \
                    f"{_fmt(v['ratio_median'], 3)} ({v['ratio_pairs']})"
                paper = PAPER_STATEMENTS.get(suite, "") if first else ""
                first = False
                lines.append(f"| {n} | {label} | {v['n']} | {v['CSR']:.3f} [{v['CSR_low']:.3f}, "
                             f"{v['CSR_high']:.3f}] | {v['ISR']:.3f} | {v['SoC']:.1f} | {ratio} | "
                             f"{v['runtime']:.3f} | {paper} |")
        lines.append("")
    return "\n".join(lines)


def write_views(rows: list[dict], out_dir) -> list[Path]:
    """csr.png, soc_ratio.png and summary.md under out_dir (nothing for no rows)."""
    out_dir = Path(out_dir)
    if not rows:
        return []
    written = [plot_csr(rows, out_dir / "csr.png"), plot_soc_ratio(rows, out_dir / "soc_ratio.png")]
    summary = out_dir / "summary.md"
    summary.write_text(summary_markdown(rows) + "\n")
    written.append(summary)
    return written
