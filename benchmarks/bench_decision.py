"""Decision speed before and after the allocator fix and the inference shortcuts; prints
markdown tables.

    .venv/bin/python benchmarks/bench_decision.py [--agents 16384] [--steps 3] [--rows 512]
        [--repeats 1] [--write benchmarks/results/decision.md]

1. End to end: the shipped weights (weights/default.pt) drive an Episode of `--agents` agents
   on the scale benchmark's instance (empty 2048x2048, goals at most 64 cells from starts,
   seed 0). After the kernels are warm and the first step (which computes every cost-to-go
   patch) is done, `--steps` steps are timed: µs per agent-step of the whole step and of the
   tokenizer, policy and simulator, process CPU time (both threads), system time and minor
   page faults per agent-step.
2. The 2M preset (random-init: the project ships no 2M weights; speed does not depend on the
   values) per decision: `Policy.act` on `--rows` random token rows, best of 5 calls.
3. Shortcuts side by side: in one process, `Policy(shortcuts=False)` and the default
   `Policy(shortcuts=True)` take turns (`--rounds` each, the order alternating) on the same
   rows: the first step's tokens of `--ab-agents` agents of the end-to-end run for the shipped
   weights (and, to time the InferencePlan alone, only the distinct ones of them: the
   shortcuts compute each distinct row once), `--rows` random rows for the 2M preset.
   Medians and their ratio: one process and interleaving make the ratio robust to the VM's
   drift, which separate children are not.
4. Where the time goes (`--profile`): torch.profiler over `Policy.act` (the default shortcuts)
   for the 2M preset in bfloat16-full at batch 1024 on `--rows` random rows, and the shipped
   weights in bfloat16-full at batch 256 on the distinct first-step rows of `--ab-agents`
   agents: self time per aten op in µs per decision and its share. Beside it, torch.exp timed
   alone on as many float32 values as the attention softmaxes exponentiate (layers x heads x
   T x T per decision, the last block's one query aside), one head's T x T block at a time so
   that it stays in cache as in the kernel: how much of the attention kernel is the
   exponential, which no other kernel reproduces bit for bit.

"before" runs with MAPF_GPT_KEEP_FREED_MEMORY=0, i.e. glibc's default malloc as before the
fix, and the plain forward; "allocator" adds the fix (the state of 2026-12-16, before the shortcuts); "now" also runs the
shortcuts (Policy(shortcuts=True), the default since 2026-12-16: each distinct observation
computed once, block 0's token-and-position-only work looked up, the MLPs in row slices).
Every configuration runs in its own process (the allocator setting is process-wide), the
configurations interleaved over `--repeats`. Each child first times a 2048x2048 bf16 matmul:
its GFLOP/s says how much of the CPU the benchmark had (an idle core pair: ~1100-1450).
Page faults and system time do not depend on other jobs; wall time does, CPU time less so.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

from machine import header, load_average

REPO = Path(__file__).resolve().parents[1]
WEIGHTS = REPO / "weights" / "default.pt"
SCALE_MAP = "empty:2048x2048"
GOAL_DISTANCE = 64

# (label, allocator fix on, inference shortcuts on, precision, batch size); "before" = the
# state before both.
END_TO_END = [
    ("before: auto, batch 256 (old default)", False, False, "auto", 256),
    ("before: bfloat16-full, batch 2048 (issue's run)", False, False, "bfloat16-full", 2048),
    ("allocator: auto, batch 256", True, False, "auto", 256),
    ("allocator: bfloat16-full, batch 256", True, False, "bfloat16-full", 256),
    ("now: auto, batch 256 (default)", True, True, "auto", 256),
    ("now: bfloat16-full, batch 256", True, True, "bfloat16-full", 256),
    ("now: bfloat16-full, batch 2048", True, True, "bfloat16-full", 2048),
]
PRESET_2M = [
    ("before: auto, batch 256", False, False, "auto", 256),
    ("before: bfloat16-full, batch 256", False, False, "bfloat16-full", 256),
    ("allocator: bfloat16-full, batch 1024", True, False, "bfloat16-full", 1024),
    ("now: auto, batch 256 (default)", True, True, "auto", 256),
    ("now: bfloat16-full, batch 256", True, True, "bfloat16-full", 256),
    ("now: bfloat16-full, batch 1024", True, True, "bfloat16-full", 1024),
]


def torch_setup() -> str:
    """The GPU (if any), torch's version and its intra-op threads: what the machine header of
    machine.py leaves out and the policy's speed depends on."""
    import torch
    gpu = torch.cuda.get_device_name() if torch.cuda.is_available() else "no GPU"
    return f"{gpu}, torch {torch.__version__}, {torch.get_num_threads()} intra-op threads"


def matmul_gflops() -> float:
    """Best wall GFLOP/s of a 2048x2048 bf16 matmul: the share of the CPU we have right now."""
    import torch
    a = torch.randn(2048, 2048, dtype=torch.bfloat16)
    b = torch.randn(2048, 2048, dtype=torch.bfloat16)
    best = float("inf")
    for _ in range(4):
        t0 = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - t0)
    return 2 * 2048 ** 3 / best / 1e9


class Usage:
    """Wall, process CPU, system time and minor faults between start() and stop()."""

    def start(self):
        self._wall = time.perf_counter()
        self._ru = resource.getrusage(resource.RUSAGE_SELF)
        return self

    def stop(self) -> dict:
        ru = resource.getrusage(resource.RUSAGE_SELF)
        return {"wall_s": time.perf_counter() - self._wall,
                "cpu_s": (ru.ru_utime + ru.ru_stime) - (self._ru.ru_utime + self._ru.ru_stime),
                "sys_s": ru.ru_stime - self._ru.ru_stime,
                "minflt": ru.ru_minflt - self._ru.ru_minflt}


# ------------------------------------------------------------------------------ children

def scale_instance(agents: int, seed: int = 0):
    from mapf_gpt_core.instances import generate_instance
    from mapf_gpt_core.maps import load_map
    return generate_instance(load_map(SCALE_MAP), agents, seed=seed, max_distance=GOAL_DISTANCE)


def child_end_to_end(precision: str, batch: int, shortcuts: bool, agents: int, steps: int) -> dict:
    import numpy as np
    from mapf_gpt_core.allocator import keep_freed_memory
    from mapf_gpt_core.episode import Episode, warm_up
    from mapf_gpt_core.policy import Policy
    from mapf_gpt_core.tokenizer import NUM_TOKENS

    gflops = matmul_gflops()
    instance = scale_instance(agents)
    warm_up(instance)
    policy = Policy(WEIGHTS, precision=precision, batch_size=batch, shortcuts=shortcuts)
    episode = Episode(instance, max_steps=steps + 1, keep_trajectory=False)
    buffer = np.empty((agents, NUM_TOKENS), np.uint8)

    def one_step():
        tokens = episode.observe(buffer)
        t0 = time.perf_counter()
        actions = policy.act(tokens)
        episode.timings["policy_s"] += time.perf_counter() - t0
        episode.step(actions)

    first = Usage().start()
    one_step()
    first = first.stop()
    before = dict(episode.timings)
    usage = Usage().start()
    for _ in range(steps):
        one_step()
    usage = usage.stop()
    per = 1e6 / (agents * steps)
    parts = {k: (episode.timings[k] - before[k]) * per for k in before}
    return {"agents": agents, "steps": steps, "gflops": gflops,
            "allocator": keep_freed_memory(), "first_step_us": first["wall_s"] * 1e6 / agents,
            "wall_us": usage["wall_s"] * per, "cpu_us": usage["cpu_s"] * per,
            "sys_us": usage["sys_s"] * per, "minflt": usage["minflt"] / (agents * steps),
            "tokenizer_us": parts["tokenizer_s"], "policy_us": parts["policy_s"],
            "simulator_us": parts["simulator_s"],
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def child_preset(precision: str, batch: int, shortcuts: bool, rows: int) -> dict:
    import numpy as np
    from mapf_gpt_core.allocator import keep_freed_memory
    from mapf_gpt_core.model import random_model
    from mapf_gpt_core.policy import Policy

    gflops = matmul_gflops()
    policy = Policy(random_model("2M", seed=0), precision=precision, batch_size=batch,
                    shortcuts=shortcuts)
    tokens = np.random.default_rng(0).integers(0, 67, size=(rows, 256), dtype=np.uint8)
    policy.act(tokens)
    runs = []
    for _ in range(5):
        usage = Usage().start()
        policy.act(tokens)
        runs.append(usage.stop())
    best = min(runs, key=lambda r: r["wall_s"])
    return {"rows": rows, "gflops": gflops, "allocator": keep_freed_memory(),
            "wall_ms": best["wall_s"] * 1e3 / rows,
            "cpu_ms": min(r["cpu_s"] for r in runs) * 1e3 / rows,
            "sys_ms": sum(r["sys_s"] for r in runs) * 1e3 / (5 * rows),
            "minflt": sum(r["minflt"] for r in runs) / (5 * rows),
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def child_shortcuts(agents: int, rows: int, rounds: int) -> dict:
    """Policy.act µs per decision with and without the shortcuts, interleaved."""
    import statistics
    import numpy as np
    from mapf_gpt_core.episode import Episode, warm_up
    from mapf_gpt_core.model import random_model
    from mapf_gpt_core.policy import Policy

    instance = scale_instance(agents)
    warm_up(instance)
    shipped_tokens = Episode(instance, max_steps=1, keep_trajectory=False).observe().copy()
    distinct_tokens = np.unique(shipped_tokens, axis=0)
    random_tokens = np.random.default_rng(0).integers(0, 67, size=(rows, 256), dtype=np.uint8)
    cases = [("shipped weights, bfloat16-full, batch 256", WEIGHTS, "bfloat16-full", 256,
              shipped_tokens),
             ("shipped weights, bfloat16-full, batch 256, distinct rows only", WEIGHTS,
              "bfloat16-full", 256, distinct_tokens),
             ("shipped weights, auto, batch 256 (default)", WEIGHTS, "auto", 256, shipped_tokens),
             ("2M preset, bfloat16-full, batch 1024", random_model("2M", seed=0),
              "bfloat16-full", 1024, random_tokens),
             ("2M preset, auto, batch 256 (default)", random_model("2M", seed=0), "auto", 256,
              random_tokens)]
    out = {}
    for label, model, precision, batch, tokens in cases:
        policies = {on: Policy(model, precision=precision, batch_size=batch, greedy=True,
                               shortcuts=on) for on in (False, True)}
        if not np.array_equal(policies[False].logits(tokens[:512]),
                              policies[True].logits(tokens[:512])):
            raise RuntimeError(f"{label}: the shortcuts changed the logits")
        times = {False: [], True: []}
        for r in range(rounds):
            for on in ((False, True) if r % 2 == 0 else (True, False)):
                t0 = time.perf_counter()
                policies[on].act(tokens)
                times[on].append((time.perf_counter() - t0) * 1e6 / len(tokens))
        out[label] = {"plain_us": statistics.median(times[False]),
                      "shortcuts_us": statistics.median(times[True]), "rows": len(tokens),
                      "distinct": len(np.unique(tokens, axis=0))}
    out["gflops"] = matmul_gflops()
    return out


def child_profile(agents: int, rows: int) -> dict:
    """Self time per aten op (µs per decision) of Policy.act under torch.profiler."""
    import numpy as np
    import torch
    from torch.profiler import ProfilerActivity, profile
    from mapf_gpt_core.episode import Episode, warm_up
    from mapf_gpt_core.model import random_model
    from mapf_gpt_core.policy import Policy

    instance = scale_instance(agents)
    warm_up(instance)
    shipped = np.unique(Episode(instance, max_steps=1, keep_trajectory=False).observe(), axis=0)
    cases = [("2M preset, bfloat16-full, batch 1024", random_model("2M", seed=0), 1024,
              np.random.default_rng(0).integers(0, 67, size=(rows, 256), dtype=np.uint8)),
             ("shipped weights, bfloat16-full, batch 256", WEIGHTS, 256, shipped)]
    out = {"gflops": matmul_gflops(), "cases": {}}
    for label, model, batch, tokens in cases:
        policy = Policy(model, precision="bfloat16-full", batch_size=batch, greedy=True)
        policy.act(tokens)
        calls = 3
        t0 = time.perf_counter()
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            for _ in range(calls):
                policy.act(tokens)
        wall_us = (time.perf_counter() - t0) * 1e6 / (calls * len(tokens))
        per = 1.0 / (calls * len(tokens))  # profiler times are µs
        ops = {e.key: e.self_cpu_time_total * per for e in prof.key_averages()}
        # one head's T x T scores at a time, in cache as in the kernel; softmax-like range
        config = policy.model.config
        scores = torch.randn(config.block_size ** 2).clamp_(max=0)
        result = torch.empty_like(scores)
        heads = (config.n_layer - 1) * config.n_head  # per decision
        best = float("inf")
        for _ in range(5):
            t1 = time.perf_counter()
            for _ in range(heads * 32):
                torch.exp(scores, out=result)
            best = min(best, (time.perf_counter() - t1) / 32)
        out["cases"][label] = {"rows": len(tokens), "wall_us": wall_us, "ops": ops,
                               "exp_us": best * 1e6}
    return out


# ------------------------------------------------------------------------------ parent

def child_json(cmd: list[str], env: dict | None = None) -> dict:
    """Run a child of this script and return the JSON result on its last line."""
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env).stdout
    return json.loads(out.strip().splitlines()[-1])


def run_child(kind: str, fixed: bool, shortcuts: bool, precision: str, batch: int,
              args) -> dict:
    env = dict(os.environ)
    env["MAPF_GPT_KEEP_FREED_MEMORY"] = "1" if fixed else "0"
    cmd = [sys.executable, __file__, "--child", kind, "--precision", precision,
           "--batch", str(batch), "--agents", str(args.agents), "--steps", str(args.steps),
           "--rows", str(args.rows)] + ([] if shortcuts else ["--no-shortcuts"])
    result = child_json(cmd, env)
    if result["allocator"] != fixed:
        raise RuntimeError(f"allocator setting is {result['allocator']}, expected {fixed}")
    return result


def median_row(results: list[dict]) -> dict:
    """Per field the median over repeats (one repeat: that run)."""
    import statistics
    return {k: statistics.median(r[k] for r in results) for k in results[0]}


def end_to_end_table(rows: dict, args) -> str:
    lines = [f"Shipped weights, {args.agents:,} agents, empty 2048x2048, {args.steps} timed steps "
             "after the first; µs per agent-step (median over repeats).", "",
             "| configuration | whole step, wall | tokenizer | policy | simulator | CPU (2 threads) "
             "| system | minor faults / agent-step | first step µs/agent | peak RSS MB "
             "| matmul GFLOP/s |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for label, r in rows.items():
        lines.append(f"| {label} | {r['wall_us']:.0f} | {r['tokenizer_us']:.1f} | "
                     f"{r['policy_us']:.0f} | {r['simulator_us']:.1f} | {r['cpu_us']:.0f} | "
                     f"{r['sys_us']:.0f} | {r['minflt']:.1f} | {r['first_step_us']:.0f} | "
                     f"{r['peak_rss_mb']:.0f} | {r['gflops']:.0f} |")
    return "\n".join(lines)


def preset_table(rows: dict, args) -> str:
    lines = [f"2M preset (random init), {args.rows} random token rows per call; ms per decision, "
             "wall best of 5 calls, CPU best, system and faults mean (median over repeats).", "",
             "| configuration | wall ms | CPU ms (2 threads) | system ms | minor faults / decision "
             "| peak RSS MB | matmul GFLOP/s |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for label, r in rows.items():
        lines.append(f"| {label} | {r['wall_ms']:.2f} | {r['cpu_ms']:.2f} | {r['sys_ms']:.3f} | "
                     f"{r['minflt']:.1f} | {r['peak_rss_mb']:.0f} | {r['gflops']:.0f} |")
    return "\n".join(lines)


def profile_table(result: dict, args) -> str:
    lines = ["Where the time goes: torch.profiler self time per aten op over 3 calls of "
             "`Policy.act` (shortcuts on), µs per decision; ops under 1 % are summed.", "",
             "| model and rows | op | µs per decision | share of profiled time |",
             "|---|---|---:|---:|"]
    for label, r in result["cases"].items():
        total = sum(r["ops"].values())
        named = f"{label}, {r['rows']:,} rows"
        rest = 0.0
        for op, us in sorted(r["ops"].items(), key=lambda kv: -kv[1]):
            if us < 0.01 * total:
                rest += us
                continue
            lines.append(f"| {named} | `{op}` | {us:.0f} | {100 * us / total:.1f} % |")
            named = ""
        lines.append(f"| | other ops | {rest:.0f} | {100 * rest / total:.1f} % |")
        lines.append(f"| | all (wall under the profiler: {r['wall_us']:.0f}) | {total:.0f} | |")
        lines.append(f"| | reference: `torch.exp` alone on the attention's exponentials | "
                     f"{r['exp_us']:.0f} | |")
    lines += ["", f"Matmul GFLOP/s at the start: {result['gflops']:.0f}."]
    return "\n".join(lines)


def shortcuts_table(result: dict, args) -> str:
    lines = [f"Inference shortcuts side by side in one process, {args.rounds} interleaved rounds; "
             "µs per decision of `Policy.act`, median (same logits checked first).", "",
             "| model and precision | rows | distinct rows | plain forward | shortcuts | speed-up |",
             "|---|---:|---:|---:|---:|---:|"]
    for label, r in result.items():
        if label == "gflops":
            continue
        lines.append(f"| {label} | {r['rows']:,} | {r['distinct']:,} | {r['plain_us']:.0f} | "
                     f"{r['shortcuts_us']:.0f} | {r['plain_us'] / r['shortcuts_us']:.3f}x |")
    lines += ["", f"Matmul GFLOP/s at the end: {result['gflops']:.0f}."]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--agents", type=int, default=16_384, help="end-to-end agents (16384)")
    ap.add_argument("--steps", type=int, default=3, help="timed end-to-end steps (3)")
    ap.add_argument("--rows", type=int, default=512, help="2M preset rows per call (512)")
    ap.add_argument("--repeats", type=int, default=1, help="runs of each configuration (1)")
    ap.add_argument("--skip-end-to-end", action="store_true")
    ap.add_argument("--skip-2m", action="store_true")
    ap.add_argument("--skip-shortcuts", action="store_true", help="skip the side-by-side table")
    ap.add_argument("--ab-agents", type=int, default=8192,
                    help="shipped-weights rows in the side-by-side table (8192)")
    ap.add_argument("--rounds", type=int, default=10,
                    help="interleaved rounds in the side-by-side table (10)")
    ap.add_argument("--profile", action="store_true",
                    help="also profile where the time goes, per aten op (item 4 above)")
    ap.add_argument("--write", default=None, help="also write the tables to this .md file")
    ap.add_argument("--child", choices=("end-to-end", "2m", "shortcuts", "profile"), help=argparse.SUPPRESS)
    ap.add_argument("--precision", default="auto", help=argparse.SUPPRESS)
    ap.add_argument("--batch", type=int, default=256, help=argparse.SUPPRESS)
    ap.add_argument("--no-shortcuts", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if min(args.agents, args.steps, args.rows, args.repeats, args.ab_agents, args.rounds) < 1:
        ap.error("--agents, --steps, --rows, --repeats, --ab-agents and --rounds must be positive")
    if args.child == "end-to-end":
        print(json.dumps(child_end_to_end(args.precision, args.batch, not args.no_shortcuts,
                                          args.agents, args.steps)))
        return 0
    if args.child == "2m":
        print(json.dumps(child_preset(args.precision, args.batch, not args.no_shortcuts, args.rows)))
        return 0
    if args.child == "shortcuts":
        print(json.dumps(child_shortcuts(args.ab_agents, args.rows, args.rounds)))
        return 0
    if args.child == "profile":
        print(json.dumps(child_profile(args.ab_agents, args.rows)))
        return 0

    report = ["# Decision speed (`benchmarks/bench_decision.py`)", "",
              f"{header()} (1/5/15 min, at the start); {torch_setup()}."]
    suites = []
    if not args.skip_end_to_end:
        suites.append(("end-to-end", END_TO_END, end_to_end_table))
    if not args.skip_2m:
        suites.append(("2m", PRESET_2M, preset_table))
    for kind, configs, table in suites:
        results = {label: [] for label, *_ in configs}
        for repeat in range(args.repeats):
            for label, fixed, shortcuts, precision, batch in configs:
                print(f"{kind} {repeat + 1}/{args.repeats}: {label} ...", file=sys.stderr,
                      flush=True)
                results[label].append(run_child(kind, fixed, shortcuts, precision, batch, args))
        text = table({k: median_row(v) for k, v in results.items()}, args)
        print(text, flush=True)
        report += ["", text]
    if not args.skip_shortcuts:
        print("shortcuts side by side ...", file=sys.stderr, flush=True)
        cmd = [sys.executable, __file__, "--child", "shortcuts", "--ab-agents",
               str(args.ab_agents), "--rows", str(args.rows), "--rounds", str(args.rounds)]
        text = shortcuts_table(child_json(cmd), args)
        print(text, flush=True)
        report += ["", text]
    if args.profile:
        print("profile ...", file=sys.stderr, flush=True)
        cmd = [sys.executable, __file__, "--child", "profile", "--ab-agents", str(args.ab_agents),
               "--rows", str(args.rows)]
        text = profile_table(child_json(cmd), args)
        print(text, flush=True)
        report += ["", text]
    report += ["", f"Load average at the end: {load_average()}."]
    text = "\n".join(report)
    print(text)
    if args.write:
        Path(args.write).parent.mkdir(parents=True, exist_ok=True)
        Path(args.write).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
