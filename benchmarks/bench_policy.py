"""Policy inference speed and bf16 agreement (prints markdown tables).

    .venv/bin/python benchmarks/bench_policy.py [--preset 2M] [--write benchmarks/results/policy.md]

Speed: ms (CPU) / µs (CUDA) per agent decision, best and median over interleaved repeats:
- naive fp32: the reference computation, `forward_full` (every block on all 256 positions);
- optimised: `Policy.act` (last-query shortcut in the final block, inference_mode, batching)
  in fp32 and in bf16 autocast, optionally torch.compile'd.

Agreement of bf16 with fp32 decisions, greedy (argmax) and sampled (same seeded generator),
and the mean total-variation distance between the two action distributions, on
- uniformly random tokens, with a random-init model (near-uniform logits: the worst case);
- real observations (tokenizer output along shortest-path-baseline episodes), with a
  trained-like model: weights/default.pt if present, else the preset briefly trained by
  behavioural cloning on those observations (cached under $TMPDIR).
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from machine import header

from mapf_gpt_core.baseline import ShortestPathPolicy
from mapf_gpt_core.instances import make_instance
from mapf_gpt_core.checkpoint import load_checkpoint, save_checkpoint
from mapf_gpt_core.model import GPT, preset, random_model
from mapf_gpt_core.policy import Policy, native_bf16
from mapf_gpt_core.simulator import Simulator
from mapf_gpt_core.tokenizer import Tokenizer

REPO = Path(__file__).resolve().parents[1]


def torch_setup() -> str:
    """torch's version, threads and native bf16: what the machine header leaves out."""
    return (f"torch {torch.__version__}, {torch.get_num_threads()} threads, "
            f"native bf16: {native_bf16(torch.device('cpu'))}")


# ------------------------------------------------------------------------------ data

def real_observations(n_instances: int, steps: int, seed: int = 0):
    """Tokens and baseline actions along shortest-path episodes on random maps."""
    tokens, labels = [], []
    for k in range(n_instances):
        inst = make_instance("random:24x24:0.2", 48, seed=seed + k)
        sim = Simulator(inst.grid, inst.starts, inst.goals, steps, keep_history=False)
        tok = Tokenizer(inst.grid)
        tok.reset(inst.starts, inst.goals)
        baseline = ShortestPathPolicy(inst.grid, inst.goals)
        last = np.full(inst.num_agents, -1, np.int64)
        while not sim.done:
            obs = tok.update(sim.positions, sim.goals, last)
            actions = baseline.act_from_positions(sim.positions)
            tokens.append(obs.copy())
            labels.append(actions.copy())
            sim.step(actions)
            last = actions
    return np.concatenate(tokens), np.concatenate(labels)


def trained_like_model(preset_name: str, steps: int, tokens, labels, log) -> tuple[GPT, str]:
    default = REPO / "weights" / "default.pt"
    if default.exists():
        model = load_checkpoint(default)
        c = model.config
        return model, f"weights/default.pt ({c.n_layer} layers, width {c.n_embd})"
    cache = Path(tempfile.gettempdir()) / "mapf_gpt_bench" / f"bc_{preset_name}_{steps}.pt"
    if cache.exists():
        return load_checkpoint(cache), f"{preset_name} BC-trained {steps} steps (cached)"
    log(f"training a trained-like {preset_name} model: {steps} BC steps on "
        f"{len(tokens)} observations ...")
    torch.manual_seed(0)
    model = GPT(preset(preset_name)).train()
    opt = torch.optim.AdamW(model.parameters(), lr=2e-3, weight_decay=0.1)
    x_all = torch.from_numpy(tokens).long()
    y_all = torch.from_numpy(labels).long()
    gen = torch.Generator().manual_seed(0)
    t0 = time.perf_counter()
    for step in range(steps):
        idx = torch.randint(0, len(x_all), (64,), generator=gen)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=native_bf16(torch.device("cpu"))):
            loss = torch.nn.functional.cross_entropy(model(x_all[idx]).float(), y_all[idx])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if step % 10 == 0 or step == steps - 1:
            log(f"  step {step}: loss {loss.item():.3f} ({time.perf_counter() - t0:.0f} s)")
    model.eval()
    save_checkpoint(cache, model, bc_steps=steps)
    return model, f"{preset_name} BC-trained {steps} steps"


# ------------------------------------------------------------------------------ timing

def sync(device):
    if device.type == "cuda":
        torch.cuda.synchronize()


def time_variants(variants: dict, batch: np.ndarray, repeats: int, device) -> dict:
    """{name: (best wall, median wall, best CPU time) seconds per agent}, variants interleaved
    to share the noise. CPU time (all threads of this process) is much less sensitive than
    wall time to other jobs on a shared machine."""
    wall = {name: [] for name in variants}
    cpu = {name: [] for name in variants}
    for fn in variants.values():   # warm-up (oneDNN primitives, CUDA kernels, compile)
        fn(batch)
        fn(batch)
    sync(device)
    for _ in range(repeats):
        for name, fn in variants.items():
            c0, t0 = time.process_time(), time.perf_counter()
            fn(batch)
            sync(device)
            wall[name].append((time.perf_counter() - t0) / len(batch))
            cpu[name].append((time.process_time() - c0) / len(batch))
    return {name: (min(wall[name]), statistics.median(wall[name]), min(cpu[name]))
            for name in variants}


def naive_forward(model, device):
    def run(tokens):
        with torch.no_grad():
            x = torch.from_numpy(tokens).to(device).long()
            logits = model.forward_full(x)[:, -1, :5]
            return torch.argmax(logits, dim=1).cpu()
    return run


def speed_table(model, batch_sizes, repeats, device, with_compile, unit, scale, log):
    rows = []
    policies = {
        "optimised fp32": Policy(model, device=device, greedy=True, precision="float32"),
        "optimised bf16 autocast": Policy(model, device=device, greedy=True, precision="bfloat16"),
        "optimised bf16 full": Policy(model, device=device, greedy=True,
                                      precision="bfloat16-full"),
    }
    if with_compile:
        log("compiling (one-off cost, not in the table) ...")
        policies["optimised bf16 full + compile"] = Policy(
            model, device=device, greedy=True, precision="bfloat16-full", compile=True)
    naive_model = policies["optimised fp32"].model
    rng = np.random.default_rng(0)
    columns = ["batch", "naive fp32 (full forward)"] + list(policies)
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    for bs in batch_sizes:
        for p in policies.values():
            p.batch_size = bs
        tokens = rng.integers(0, 67, size=(bs, 256), dtype=np.uint8)
        variants = {"naive": naive_forward(naive_model, device)}
        variants.update({name: p.act for name, p in policies.items()})
        log(f"  timing batch {bs} ...")
        res = time_variants(variants, tokens, repeats, device)
        if device.type == "cpu":
            cells = [f"{res[k][0] * scale:.3f} ({res[k][1] * scale:.3f}) [{res[k][2] * scale:.3f}]"
                     for k in variants]
        else:
            cells = [f"{res[k][0] * scale:.3f} ({res[k][1] * scale:.3f})" for k in variants]
        lines.append(f"| {bs} | " + " | ".join(cells) + " |")
        rows.append((bs, res))
    note = f"{unit} per agent decision, wall-clock best (median) of {repeats} interleaved repeats"
    if device.type == "cpu":
        note += (f"; [CPU time of all {torch.get_num_threads()} threads, best]: on an idle "
                 f"machine wall time is at most this")
    return "\n".join(lines), note, rows


# ------------------------------------------------------------------------------ agreement

def agreement(model, tokens, precision="bfloat16", device="cpu", seed=0) -> dict:
    """bf16 vs fp32 on the same rows. Sampled agreement uses one shared Exp(1) draw per row
    and vocabulary entry, i.e. exactly torch.multinomial's draw (argmax of p / q), so both
    precisions see the same random numbers."""
    fp32 = Policy(model, device=device, greedy=True, precision="float32", batch_size=256)
    bf16 = Policy(model, device=device, greedy=True, precision=precision, batch_size=256)
    lf, lb = fp32.logits(tokens), bf16.logits(tokens)
    pf = torch.softmax(torch.from_numpy(lf), 1)
    pb = torch.softmax(torch.from_numpy(lb), 1)
    tv = 0.5 * (pf - pb).abs().sum(1)
    greedy = float((lf.argmax(1) == lb.argmax(1)).mean())
    q = torch.empty_like(pf).exponential_(1, generator=torch.Generator().manual_seed(seed))
    sampled = float(((pf / q).argmax(1) == (pb / q).argmax(1)).float().mean())
    top2 = np.sort(lf, axis=1)[:, -2:]
    return {"greedy": greedy, "sampled": sampled, "tv_mean": float(tv.mean()),
            "tv_max": float(tv.max()), "margin_median": float(np.median(top2[:, 1] - top2[:, 0])),
            "n": len(tokens), "max_logit_diff": float(np.abs(lf - lb).max())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="2M", help="model preset to time (default 2M)")
    ap.add_argument("--batch-sizes", default="16,64,256", help="CPU batch sizes, comma-separated")
    ap.add_argument("--cuda-batch-sizes", default="1024,8192,32768",
                    help="CUDA batch sizes, comma-separated (only when CUDA exists)")
    ap.add_argument("--repeats", type=int, default=5, help="timed repeats per cell")
    ap.add_argument("--threads", type=int, default=None, help="torch.set_num_threads")
    ap.add_argument("--compile", action="store_true", help="also time torch.compile'd bf16")
    ap.add_argument("--bc-steps", type=int, default=60,
                    help="behavioural-cloning steps of the trained-like model (no default.pt)")
    ap.add_argument("--skip-agreement", action="store_true")
    ap.add_argument("--skip-speed", action="store_true")
    ap.add_argument("--rows", type=int, default=2048, help="token rows per agreement test")
    ap.add_argument("--write", default=None, help="also write the report to this .md file")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)

    def log(msg):
        print(msg, file=sys.stderr, flush=True)

    report = [f"# Policy inference ({args.preset} preset)", "",
              f"{header()}; {torch_setup()}.", ""]
    model = random_model(args.preset, seed=0)
    cpu = torch.device("cpu")
    if not args.skip_speed:
        log("CPU speed ...")
        table, note, _ = speed_table(model, [int(b) for b in args.batch_sizes.split(",")],
                                     args.repeats, cpu, args.compile, "ms", 1e3, log)
        report += ["## CPU", "", note + ".", "", table, ""]
        log(table)
    if args.skip_speed:
        pass
    elif torch.cuda.is_available():
        gpu = torch.device("cuda")
        log("CUDA speed ...")
        table, note, _ = speed_table(model, [int(b) for b in args.cuda_batch_sizes.split(",")],
                                     args.repeats, gpu, args.compile, "µs", 1e6, log)
        report += [f"## CUDA: {torch.cuda.get_device_name()}", "", note + ".", "", table, ""]
        log(table)
    else:
        report += ["## CUDA", "", "No CUDA device on this machine: not measured "
                   "(the script prints this table when one exists).", ""]
    if not args.skip_agreement:
        log("agreement: random tokens, random-init model ...")
        rng = np.random.default_rng(1)
        rand_tokens = rng.integers(0, 67, size=(args.rows, 256), dtype=np.uint8)
        tokens, labels = real_observations(6, 48)
        trained, what = trained_like_model(args.preset, args.bc_steps, tokens, labels, log)
        eval_tokens, eval_labels = real_observations(2, 48, seed=100)
        pick = np.random.default_rng(2).permutation(len(eval_tokens))[:args.rows]
        eval_tokens, eval_labels = eval_tokens[pick], eval_labels[pick]
        rows = []
        for precision in ("bfloat16", "bfloat16-full"):
            label = {"bfloat16": "autocast", "bfloat16-full": "full"}[precision]
            log(f"agreement ({precision}) ...")
            rows.append((f"{label}: random tokens, random-init model",
                         agreement(model, rand_tokens, precision)))
            rows.append((f"{label}: real observations, random-init model",
                         agreement(model, eval_tokens, precision)))
            rows.append((f"{label}: real observations, {what}",
                         agreement(trained, eval_tokens, precision)))
        acc = float((Policy(trained, device="cpu", greedy=True, precision="float32")
                     .act(eval_tokens) == eval_labels).mean())
        lines = ["| bf16 mode: tokens, model | rows | greedy agree | sampled agree | mean TV | "
                 "max TV | max logit diff | median top-2 logit margin |",
                 "|---|---|---|---|---|---|---|---|"]
        for name, r in rows:
            lines.append(f"| {name} | {r['n']} | {r['greedy']:.4f} | {r['sampled']:.4f} | "
                         f"{r['tv_mean']:.2e} | {r['tv_max']:.2e} | {r['max_logit_diff']:.2e} | "
                         f"{r['margin_median']:.3g} |")
        report += ["## bf16 (autocast and full) vs fp32 decisions", "", "\n".join(lines), "",
                   f"Trained-like model: {what}; its greedy fp32 actions match the baseline's "
                   f"on {acc:.1%} of the held-out observations.", ""]
    text = "\n".join(report)
    print(text)
    if args.write:
        Path(args.write).parent.mkdir(parents=True, exist_ok=True)
        Path(args.write).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
