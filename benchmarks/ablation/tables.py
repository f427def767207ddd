"""Markdown tables of the ablation's results.json: one row per mode and iteration (numbered
as the plot numbers them, iterations done: 1 follows iteration_00), then the
32-instance rerun of the start and the last iterations where it exists:

    python benchmarks/ablation/tables.py benchmarks/results/ablation/results.json
"""
import json
import sys

d = json.load(open(sys.argv[1]))


def fmt(v, f="{:.3f}"):
    return "" if v is None else f.format(v)


def score_cells(r):
    m = r.get("maze", {})
    cells = []
    for n in ("32", "48", "64"):
        cells.append(f"{m[n]['CSR']:.3f} / {m[n]['ISR']:.3f}" if n in m else "")
    cells.append(f"{r['CSR_mean']:.3f} ± {r['CSR_mean_se']:.3f}" if "CSR_mean" in r else "")
    cells.append(fmt(r.get("ISR_mean")))
    cells.append(f"{r['CSR_maze16']:.3f} ± {r['CSR_maze16_se']:.3f} / {r['ISR_maze16']:.3f}" if "CSR_maze16" in r else "")
    return cells


print("| mode | iterations done | new pairs | LaCAM* calls (s) | LaCAM calls (s) | collect s | fine-tune s | val loss | maze 32 CSR / ISR | maze 48 | maze 64 | CSR mean ± SE | ISR mean | maze 16 CSR ± SE / ISR |")
print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- | --- | --- | --- | ---: | --- |")
s = d["start"]
print("| BC start | | | | | | | " + " | ".join([fmt(s.get("val_loss"), "{:.4f}")] + score_cells(s)) + " |")
for mode, rows in d["modes"].items():
    for r in rows:
        c = r.get("expert_calls") or {}
        acc = c.get("lacam*@1.0s", {})
        fast = c.get("lacam@0.2s", {})
        cells = [mode, str(r["iteration"] + 1), f"{r['new_pairs']:,}",
                 f"{acc.get('calls', 0)} ({acc.get('seconds', 0):.0f})",
                 f"{fast.get('calls', 0)} ({fast.get('seconds', 0):.1f})" if fast else "0",
                 fmt(r.get("collect_seconds"), "{:.0f}"), fmt(r.get("finetune_seconds"), "{:.0f}"),
                 fmt(r.get("val_loss"), "{:.4f}")] + score_cells(r)
        print("| " + " | ".join(cells) + " |")

# The start and the last iterations rerun on 32 instances a row (eval32.json), where present.
wide = [("BC start", "", s["wide"])] if "wide" in s else []
wide += [(mode, str(r["iteration"] + 1), r["wide"]) for mode, rows in d["modes"].items() for r in rows if "wide" in r]
if wide:
    print()
    print("| mode | iterations done | maze 32 CSR ± SE / ISR | maze 48 | maze 64 | CSR mean ± SE | ISR mean |")
    print("| --- | ---: | --- | --- | --- | --- | ---: |")
    for mode, it, w in wide:
        cells = [f"{w['maze'][n]['CSR']:.3f} ± {w['maze'][n]['CSR_se']:.3f} / {w['maze'][n]['ISR']:.3f}"
                 for n in ("32", "48", "64")]
        print(f"| {mode} | {it} | " + " | ".join(cells) + f" | {w['CSR_mean']:.3f} ± {w['CSR_mean_se']:.3f} | {w['ISR_mean']:.3f} |")
