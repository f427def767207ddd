"""Views of a lifelong benchmark results.csv beside the published POGEMA results.

- `throughput.png`: mean throughput (goals per step) against the number of agents, one panel
  per suite; our algorithms as solid lines with a 95 % normal interval of the mean as the band,
  the published peers (RHCR, Follower, MATS-LP, and the others the benchmark publishes) as
  dashed lines, each averaged over exactly the instances (map, seed, agents) our rows cover.
- `summary.md`: per suite and agent count, every algorithm's mean throughput on those
  instances, the published peers' on the same ones (with how many of them a peer has: MATS-LP
  publishes a subset in the warehouse and cities), each of ours as a ratio to RHCR on the
  instances both have, and the mean wall time per step.
"""
from __future__ import annotations

import csv
import math
from collections import defaultdict
from pathlib import Path

import numpy as np

from mapf_gpt_core.fileio import InputFileError
Z95 = 1.959963984540054
REFERENCE = "RHCR"
PEERS_FIRST = ("RHCR", "Follower", "MATS-LP")
NUMERIC = {"agents": int, "seed": int, "CSR": float, "ISR": float, "SoC": float,
           "makespan": float, "runtime": float, "throughput": float}
_TITLES = {"random": "Random", "mazes": "Mazes", "warehouse": "Warehouse",
           "cities": "Cities Tiles", "puzzles": "Puzzles"}


def load_results(path) -> list[dict]:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for r in rows:
        for k, conv in NUMERIC.items():
            r[k] = conv(r[k])
    return rows


def _suites(rows) -> list[str]:
    from training.benchmark_lifelong import LIFELONG_SUITES

    present = {r["suite"] for r in rows}
    return [s for s in LIFELONG_SUITES if s in present]


def _ours(rows) -> list[str]:
    seen = []
    for r in rows:
        if r["algorithm"] not in seen:
            seen.append(r["algorithm"])
    return seen


def _peer_order(names) -> list[str]:
    names = set(names)
    return [p for p in PEERS_FIRST if p in names] + sorted(names - set(PEERS_FIRST))


def compare(rows: list[dict], published: dict[str, list[dict]] | None = None) -> dict:
    """suite -> agents -> {"instances": set of (map, seed), "ours": alg -> {instance: value},
    "peers": alg -> {instance: value}, "step_ms": alg -> mean ms per step}."""
    from training.benchmark_lifelong import load_suite, published_rows

    out: dict = {}
    for suite in _suites(rows):
        steps = load_suite(suite).max_steps
        pub = (published or {}).get(suite)
        if pub is None:
            pub = published_rows(suite)
        by_point: dict = defaultdict(lambda: {"instances": set(), "ours": defaultdict(dict),
                                              "peers": defaultdict(dict),
                                              "step_ms": defaultdict(list)})
        for r in rows:
            if r["suite"] != suite:
                continue
            p = by_point[r["agents"]]
            inst = (r["map"], r["seed"])
            p["instances"].add(inst)
            p["ours"][r["algorithm"]][inst] = r["throughput"]
            p["step_ms"][r["algorithm"]].append(1000.0 * r["runtime"] / steps)
        for r in pub:
            p = by_point.get(r["agents"])
            inst = (r["map"], r["seed"])
            if p is not None and inst in p["instances"]:
                p["peers"][r["algorithm"]][inst] = r["throughput"]
        for p in by_point.values():
            p["step_ms"] = {a: float(np.mean(v)) for a, v in p["step_ms"].items()}
        out[suite] = dict(sorted(by_point.items()))
    return out


def _mean_ci(values) -> tuple[float, float]:
    v = np.asarray(list(values), dtype=float)
    if v.size == 0:
        return math.nan, math.nan
    half = Z95 * v.std(ddof=1) / math.sqrt(v.size) if v.size > 1 else 0.0
    return float(v.mean()), float(half)


def ratio_to_reference(ours: dict, ref: dict) -> tuple[float, int]:
    """mean(ours) / mean(reference) over the instances both have, and how many."""
    common = sorted(set(ours) & set(ref))
    if not common:
        return math.nan, 0
    a = float(np.mean([ours[i] for i in common]))
    b = float(np.mean([ref[i] for i in common]))
    return (a / b if b > 0 else math.nan), len(common)


def plot_throughput(comp: dict, path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    suites = list(comp)
    fig, axes = plt.subplots(1, len(suites), figsize=(3.2 * len(suites), 2.9), squeeze=False, dpi=150)
    ours_all = []
    peers_all = []
    for suite in suites:
        for p in comp[suite].values():
            ours_all += [a for a in p["ours"] if a not in ours_all]
            peers_all += [a for a in p["peers"] if a not in peers_all]
    peers_all = _peer_order(peers_all)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    color = {a: colors[k % len(colors)] for k, a in enumerate(ours_all + peers_all)}
    for ax, suite in zip(axes[0], suites):
        points = comp[suite]
        xs = list(points)
        for a in ours_all:
            m = [(_mean_ci(points[x]["ours"][a].values()) if a in points[x]["ours"] else (math.nan, 0))
                 for x in xs]
            mean = np.array([v[0] for v in m])
            half = np.array([v[1] for v in m])
            ax.plot(xs, mean, "-o", ms=3, lw=1.8, color=color[a], label=a)
            ax.fill_between(xs, mean - half, mean + half, color=color[a], alpha=0.15, lw=0)
        for a in peers_all:
            mean = [(np.mean(list(points[x]["peers"][a].values())) if points[x]["peers"].get(a)
                     else math.nan) for x in xs]
            ax.plot(xs, mean, "--", marker=".", lw=1.1, color=color[a], label=a)
        ax.set_title(_TITLES.get(suite, suite), fontsize=9)
        ax.set_xticks(xs)
        ax.set_xticklabels([str(x) for x in xs], fontsize=7)
        ax.tick_params(labelsize=7)
        ax.set_xlabel("agents", fontsize=8)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("throughput (goals / step)", fontsize=8)
    handles, labels = axes[0][0].get_legend_handles_labels()
    seen = dict(zip(labels, handles))
    for ax in axes[0][1:]:
        for h, l in zip(*ax.get_legend_handles_labels()):
            seen.setdefault(l, h)
    fig.legend(list(seen.values()), list(seen), loc="lower center", ncol=min(len(seen), 10),
               fontsize=7, frameon=False)
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path


def _f(x: float, digits: int = 3) -> str:
    return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def summary_markdown(comp: dict) -> str:
    lines = ["# Lifelong benchmark: throughput (goals reached per step)", "",
             "Mean over the instances run; published peers averaged over the same instances "
             "(their count in brackets where it is smaller). `x RHCR`: mean throughput divided "
             "by RHCR's on the instances both have. `ms/step`: mean wall time per step of the "
             "episode (planning or policy, tokenizer and simulator included).", ""]
    for suite, points in comp.items():
        ours = []
        peers = []
        for p in points.values():
            ours += [a for a in p["ours"] if a not in ours]
            peers += [a for a in p["peers"] if a not in peers]
        peers = _peer_order(peers)
        lines += [f"## {_TITLES.get(suite, suite)}", ""]
        head = (["agents", "instances"] + [f"{a}" for a in ours] + [f"{a} x RHCR" for a in ours]
                + [f"{a} ms/step" for a in ours] + peers)
        lines += ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
        for n, p in points.items():
            k = len(p["instances"])
            cells = [str(n), str(k)]
            for a in ours:
                v = p["ours"].get(a, {})
                cells.append(_f(float(np.mean(list(v.values())))) + (f" ({len(v)})" if len(v) < k else "")
                             if v else "-")
            ref = p["peers"].get(REFERENCE, {})
            for a in ours:
                r, c = ratio_to_reference(p["ours"].get(a, {}), ref)
                cells.append(_f(r) + (f" ({c})" if 0 < c < k else ""))
            for a in ours:
                cells.append(_f(p["step_ms"].get(a, math.nan), 1))
            for a in peers:
                v = p["peers"].get(a, {})
                cells.append(_f(float(np.mean(list(v.values())))) + (f" ({len(v)})" if len(v) < k else "")
                             if v else "-")
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def targets_markdown(comp: dict, peers=PEERS_FIRST) -> str:
    """One table over every suite and agent count: each of our algorithms' mean throughput as
    a ratio to each of `peers` on the instances both have (>= 1: at or above that peer)."""
    ours: list[str] = []
    for points in comp.values():
        for p in points.values():
            ours += [a for a in p["ours"] if a not in ours]
    head = ["suite", "agents"] + [f"{a} x {peer}" for a in ours for peer in peers]
    lines = ["## Ratios to the published peers", "",
             "Each of ours divided by a peer's mean throughput on the instances both have "
             "(how many in brackets where fewer than the point's).", "",
             "| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for suite, points in comp.items():
        for n, p in points.items():
            k = len(p["instances"])
            cells = [_TITLES.get(suite, suite), str(n)]
            for a in ours:
                for peer in peers:
                    r, c = ratio_to_reference(p["ours"].get(a, {}), p["peers"].get(peer, {}))
                    cells.append(_f(r) + (f" ({c})" if 0 < c < k else ""))
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def write_views(rows: list[dict], out_dir, published: dict | None = None) -> list[Path]:
    out_dir = Path(out_dir)
    if not rows:
        return []
    comp = compare(rows, published)
    written = [plot_throughput(comp, out_dir / "throughput.png")]
    path = out_dir / "summary.md"
    path.write_text(summary_markdown(comp) + "\n" + targets_markdown(comp))
    written.append(path)
    return written


def main(argv: list[str] | None = None) -> int:
    """Merge lifelong results files (e.g. one per algorithm run side by side) into one
    results.csv under --out (one row per episode key) and write the views there."""
    import argparse

    p = argparse.ArgumentParser(prog="python -m training.benchmark_lifelong_views",
                                description=main.__doc__)
    p.add_argument("results", nargs="+", help="results.csv files of `mapf-gpt benchmark --lifelong`")
    p.add_argument("--out", required=True, help="folder for the merged results.csv and the views")
    args = p.parse_args(argv)
    rows, header = [], None
    for path in args.results:
        try:
            with open(path, newline="") as f:
                reader = csv.DictReader(f)
                if header is None:
                    header = reader.fieldnames
                elif reader.fieldnames != header:
                    raise InputFileError(f"{path} has columns {reader.fieldnames}, expected {header}")
                rows += list(reader)
        except OSError as e:
            raise InputFileError(f"cannot read {path}: {e.strerror}") from e
    from training.benchmark import KEY_COLUMNS

    seen, unique = set(), []
    for r in rows:  # one row per episode: a key run twice keeps its first row
        key = tuple(r[c] for c in KEY_COLUMNS)
        if key not in seen:
            seen.add(key)
            unique.append(r)
    rows = unique
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "results.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=header, lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    written = write_views(load_results(out / "results.csv"), out)
    print("wrote " + ", ".join(str(p) for p in [out / "results.csv", *written]))
    return 0


if __name__ == "__main__":
    from mapf_gpt_core.cli import run_main

    raise SystemExit(run_main(main, None))
