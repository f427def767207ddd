"""Gather the ablation's per-iteration files (val.json, eval.json, eval16.json, the expert-call
logs, state.json; eval32.json, the 32-instance rerun of the maze rows, as "wide")
from the snapshot it ran in into one JSON, paths relative to the snapshot:

    python benchmarks/ablation/collect_results.py SNAPSHOT OUT.json

CSR_se is the binomial standard error sqrt(p (1 - p) / n) of one row; CSR_mean_se that of
the mean of the 32/48/64-agent rows (independent instances)."""
import json
import math
import sys
from pathlib import Path

if len(sys.argv) != 3:
    print("usage: python benchmarks/ablation/collect_results.py SNAPSHOT OUT.json", file=sys.stderr)
    sys.exit(2)
ROOT = Path(sys.argv[1])
MODES = ("ddg", "dagger", "plain")


def read(path):
    p = ROOT / path
    return json.loads(p.read_text()) if p.exists() else None


def maze_scores(ev: dict) -> dict:
    """Per-row CSR (with its binomial standard error), ISR and SoC of one evaluation file, and
    their means over the rows."""
    rows = {}
    for r in ev["rows"]:
        p, n = r["model"]["CSR"], r["instances"]
        rows[str(r["agents"])] = {"instances": n, "CSR": p, "CSR_se": math.sqrt(p * (1 - p) / n),
                                  "ISR": r["model"]["ISR"], "SoC": r["model"]["SoC"],
                                  "seconds": r["model_seconds"]}
    return {"maze": rows,
            "CSR_mean": sum(v["CSR"] for v in rows.values()) / len(rows),
            "CSR_mean_se": math.sqrt(sum(v["CSR_se"] ** 2 for v in rows.values())) / len(rows),
            "ISR_mean": sum(v["ISR"] for v in rows.values()) / len(rows)}


def scores(folder):
    ev, val = read(f"{folder}/eval.json"), read(f"{folder}/val.json")
    out = {}
    if val:
        out.update(val_loss=val["val_loss"], val_acc=val["val_acc"], val_samples=val["val_samples"])
    if ev:
        out.update(maze_scores(ev))
    ev32 = read(f"{folder}/eval32.json")  # the same rows on 32 instances (start and last iterations)
    if ev32:
        out["wide"] = maze_scores(ev32)
    ev16 = read(f"{folder}/eval16.json")
    if ev16:
        r = ev16["rows"][0]
        p, n = r["model"]["CSR"], r["instances"]
        out.update(CSR_maze16=p, CSR_maze16_se=math.sqrt(p * (1 - p) / n), ISR_maze16=r["model"]["ISR"],
                   maze16_instances=n)
    return out


def calls(path):
    p = ROOT / path
    if not p.exists():
        return None
    by = {}
    for line in p.read_text().splitlines():
        d = json.loads(line)
        key = f"{d['algorithm']}@{d['time_limit']}s"
        c = by.setdefault(key, {"calls": 0, "seconds": 0.0, "unsolved": 0})
        c["calls"] += 1
        c["seconds"] += d["runtime"]
        c["unsolved"] += d["status"] != "solved"
    return by


def finetune_seconds(folder):
    p = ROOT / folder / "run" / "log.jsonl"
    if not p.exists():
        return None
    ends = [json.loads(l) for l in p.read_text().splitlines() if '"end"' in l]
    return sum(e["train_seconds_this_run"] for e in ends) if ends else None


result = {"start": {"weights": "runs/bc/weights.pt", **scores("runs/bc")}, "modes": {}}
for mode in MODES:
    state = read(f"runs/ablation/{mode}/state.json") or {"iterations": []}
    rows = []
    for rec in state["iterations"]:
        k = rec["iteration"]
        folder = f"runs/ablation/{mode}/iter_{k:02d}"
        manifest = read(f"{folder}/data/manifest.json")
        shards = manifest["splits"]["train"]["shards"] if manifest else []
        row = {"iteration": k, "new_pairs": rec["samples"], "collect_policy_CSR": rec.get("collect_policy_CSR"),
               "episodes": sum(s.get("num_episodes", s.get("num_instances", 0)) for s in shards),
               "iteration_seconds": rec.get("seconds"), "finetune_seconds": finetune_seconds(folder),
               "train_steps": rec.get("train_steps"), "expert_calls": calls(f"runs/ablation/{mode}/calls_iter_{k:02d}.jsonl"),
               **scores(folder)}
        if row["iteration_seconds"] is not None and row["finetune_seconds"] is not None:
            row["collect_seconds"] = row["iteration_seconds"] - row["finetune_seconds"]
        rows.append(row)
    result["modes"][mode] = rows
Path(sys.argv[2]).write_text(json.dumps(result, indent=1) + "\n")
print(json.dumps({m: len(r) for m, r in result["modes"].items()}))
