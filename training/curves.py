"""A training run as a picture: the losses and throughput `mapf-gpt train` logs in OUT/log.jsonl
against steps, with resumptions marked. `mapf-gpt train` redraws OUT/curves.png at every
validation; for any log, and with selection-draw results (`mapf-gpt evaluate --json`) added as
a success-rate panel:

    .venv/bin/python -m training.curves RUN/log.jsonl [--out RUN/curves.png]
        [--evaluation STEP:EVAL.json ...]
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from mapf_gpt_core.fileio import atomic_write

CURVES_NAME = "curves.png"  # beside the log; `mapf-gpt train` redraws it at every validation


def read_log(path) -> dict[str, list[dict]]:
    """The records of a log.jsonl grouped by event, in file order. A last line cut short (a run
    killed while writing it) is skipped; a bad line elsewhere is an error naming it."""
    path = Path(path)
    lines = path.read_text().splitlines()
    events: dict[str, list[dict]] = {}
    for number, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            record = json.loads(line)
        except json.JSONDecodeError as error:
            if number == len(lines):
                break
            raise ValueError(f"{path}:{number}: not a JSON record ({error.msg})") from None
        if not isinstance(record, dict) or "event" not in record:
            raise ValueError(f"{path}:{number}: a log record needs an 'event' field")
        events.setdefault(record["event"], []).append(record)
    return events


def read_evaluation(spec: str) -> tuple[int, dict]:
    """'STEP:FILE' -> (step, the first row's policy metrics) of an `evaluate --json` file."""
    step, sep, file = spec.partition(":")
    if not sep or not step.isdigit():
        raise ValueError(f"--evaluation wants STEP:FILE (e.g. 3497:runs/eval.json), got {spec!r}")
    try:
        rows = json.loads(Path(file).read_text())["rows"]
        metrics = rows[0]["model"]
        label = f"{rows[0]['map']}, {rows[0]['agents']} agents, {rows[0]['instances']} instances"
    except (OSError, ValueError, KeyError, IndexError, TypeError) as error:
        raise ValueError(f"{file}: not a `mapf-gpt evaluate --json` result ({error})") from None
    return int(step), {"CSR": float(metrics["CSR"]), "ISR": float(metrics["ISR"]), "label": label}


def _smoothed(values: np.ndarray, window: int) -> np.ndarray:
    """Mean over a centred window of `window` points (narrower at the ends)."""
    sums = np.cumsum(np.insert(values, 0, 0.0))
    idx = np.arange(len(values))
    lo = np.maximum(idx - window // 2, 0)
    hi = np.minimum(idx + window - window // 2, len(values))
    return (sums[hi] - sums[lo]) / (hi - lo)


def plot_curves(log_path, out_path, evaluations: list[tuple[int, dict]] = (),
                smooth: int = 20) -> Path:
    """Draw `log_path`'s run into `out_path` (PNG); returns the path."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    events = read_log(log_path)
    train, val = events.get("train", []), events.get("val", [])
    if not train and not val:
        raise ValueError(f"{log_path}: no training or validation records to draw")
    panels = 3 if evaluations else 2
    fig, axes = plt.subplots(1, panels, figsize=(4.4 * panels, 3.4), squeeze=False)
    axes = axes[0]
    loss_ax, speed_ax = axes[0], axes[1]
    if train:
        steps = np.array([r["step"] for r in train])
        loss = np.array([r["loss"] for r in train], dtype=float)
        loss_ax.plot(steps, loss, color="tab:blue", alpha=0.25, lw=0.8)
        loss_ax.plot(steps, _smoothed(loss, smooth), color="tab:blue",
                     label=f"training loss (mean of {smooth} logs)")
        speed_ax.plot(steps, [r["samples_per_s"] for r in train], ".", ms=2.5, color="tab:gray")
    if val:
        loss_ax.plot([r["step"] for r in val], [r["val_loss"] for r in val], "o-", ms=3,
                     color="tab:red", label="validation loss")
    for r in events.get("start", [])[1:]:  # resumptions
        for ax in (loss_ax, speed_ax):
            ax.axvline(r["step"], color="k", ls=":", lw=0.8, alpha=0.5)
    loss_ax.set_yscale("log")  # the first steps' loss is several times the rest
    loss_ax.set_title("loss (dotted: resumed)", fontsize=10)
    loss_ax.legend(fontsize=8)
    speed_ax.set_title("samples/s between log lines", fontsize=10)
    if evaluations:
        ax = axes[2]
        points = sorted(evaluations, key=lambda e: e[0])
        labels = {m["label"] for _, m in points}
        if len(labels) > 1:
            raise ValueError("the evaluations were run on different settings: "
                             + "; ".join(sorted(labels)))
        for key, color in (("CSR", "tab:green"), ("ISR", "tab:purple")):
            ax.plot([s for s, _ in points], [m[key] for _, m in points], "o-", ms=4,
                    color=color, label=key)
        ax.set_ylim(-0.02, 1.02)
        ax.set_title("selection draw: " + points[-1][1]["label"], fontsize=9)
        ax.legend(fontsize=8)
    for ax in axes:
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    try:  # atomic: a viewer never sees half a picture
        atomic_write(out, lambda f: fig.savefig(f, format="png", dpi=110))
    finally:
        plt.close(fig)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m training.curves", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("log", help="a run's log.jsonl")
    ap.add_argument("--out", help=f"PNG to write (default: {CURVES_NAME} beside the log)")
    ap.add_argument("--evaluation", action="append", default=[], metavar="STEP:FILE",
                    help="a selection-draw result at a step (repeatable)")
    args = ap.parse_args(argv)
    try:
        evaluations = [read_evaluation(spec) for spec in args.evaluation]
        out = plot_curves(args.log, args.out or Path(args.log).with_name(CURVES_NAME),
                          evaluations)
    except (OSError, ValueError) as error:  # OutputError is an OSError
        print(f"curves: {error}", file=sys.stderr)
        return 2
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
