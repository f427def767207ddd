"""The paper's scale table (MAPF-GPT-DDG, Table "million"): one episode per size on an empty
2048x2048 map, goals at most 64 cells (BFS) from their starts, 8,192 agents upward by doubling.

    .venv/bin/python benchmarks/bench_scale.py --max-agents 16384          # CPU: small sizes
    .venv/bin/python benchmarks/bench_scale.py                             # GPU: to 2^20

Per size: ISR, CSR, episode length, total time, decision time per agent-step (total time /
(agents x episode length), the paper's definition) split into tokenizer, model (policy) and
simulator, process CPU time per agent-step, peak memory (RSS; and CUDA's peak allocation), and
the share of observations the policy computed (on the CPU it computes each distinct observation
once) with the model's time per computed observation: the work that does not shrink as agents
arrive and share observations.
Total time is the episode (every step, the first one's cost-to-go patches included); kernel
compilation (warm_up) and instance generation are outside it and reported apart.

Each size runs in its own process (so peak memory is its own) and its row is appended to
`--out` (JSON lines) when it finishes: a rerun skips the sizes already there for the same
weights, precision, batch size, device, seed and step limit (resumable per size; an
interrupted size starts over). `--markdown` renders every row of `--out` as a table, with the
paper's published numbers beside ours.
"""
from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

from bench_decision import GOAL_DISTANCE, SCALE_MAP, matmul_gflops, torch_setup
from machine import description, load_average

REPO = Path(__file__).resolve().parents[1]

SMALLEST = 8_192
LARGEST = 1_048_576
DEFAULT_OUT = REPO / "benchmarks" / "results" / "scale" / "results.jsonl"
# The paper's Table (MAPF-GPT-DDG 2M on a GPU): agents -> (ISR %, episode length, total s, µs).
PAPER = {8_192: (100, 89, 117.4, 161.0), 16_384: (100, 86, 229.3, 162.8),
         32_768: (100, 100, 533.2, 162.7), 65_536: (100, 99, 1057.6, 163.0),
         131_072: (100, 92, 1941.2, 163.4), 262_144: (100, 92, 3935.7, 163.2),
         524_288: (100, 128, 10968.8, 163.4), 1_048_576: (99.9, 512, 87778.4, 163.5)}
RUN_KEYS = ("weights_id", "precision", "batch_size", "device", "seed", "max_steps")


def sizes(max_agents: int) -> list[int]:
    out, n = [], SMALLEST
    while n <= max_agents:
        out.append(n)
        n *= 2
    return out


# ------------------------------------------------------------------------------ one size

def run_size(args) -> dict:
    import torch
    from mapf_gpt_core.episode import warm_up
    from mapf_gpt_core.instances import generate_instance
    from mapf_gpt_core.maps import load_map
    from mapf_gpt_core.policy import Policy

    n = args.child
    load_start, gflops = load_average(), matmul_gflops()
    t0 = time.perf_counter()
    instance = generate_instance(load_map(SCALE_MAP), n, seed=args.seed,
                                 max_distance=GOAL_DISTANCE)
    generate_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    warm_up(instance)
    policy = Policy(args.weights, device=args.device, precision=args.precision,
                    batch_size=args.batch_size, seed=args.seed)
    policy.act(instance_tokens(instance, min(n, policy.batch_size)))  # kernels, not timed
    warm_s = time.perf_counter() - t0
    if policy.device.type == "cuda":
        torch.cuda.reset_peak_memory_stats()
    seen0, computed0 = policy.rows_seen, policy.rows_computed
    started = time.perf_counter()
    cpu0 = time.process_time()
    result, isr_curve = run_episode(instance, policy, args.max_steps, args.log_every, started)
    total_s = time.perf_counter() - started
    cpu_s = time.process_time() - cpu0
    steps = int(result.metrics["ep_length"])
    per = 1e6 / (n * steps)
    timings = result.timings
    seen, computed = policy.rows_seen - seen0, policy.rows_computed - computed0
    gpu_mb = (torch.cuda.max_memory_allocated() / 2**20 if policy.device.type == "cuda"
              else None)
    return {
        "agents": n, "ISR": float(result.metrics["ISR"]), "CSR": float(result.metrics["CSR"]),
        "ep_length": steps, "total_s": total_s,
        "decision_us": total_s * per, "tokenizer_us": timings["tokenizer_s"] * per,
        "model_us": timings["policy_s"] * per, "simulator_us": timings["simulator_s"] * per,
        "cpu_us": cpu_s * per,
        "computed_share": computed / seen,
        "model_us_per_computed": timings["policy_s"] * 1e6 / computed,
        "generate_s": generate_s, "warm_up_s": warm_s,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "peak_gpu_mb": gpu_mb, "isr_every_log_step": isr_curve,
        "weights_id": policy.checkpoint_id, "precision": args.precision,
        "batch_size": policy.batch_size, "device": str(policy.device), "seed": args.seed,
        "max_steps": args.max_steps, "machine": f"{description()}; {torch_setup()}",
        "matmul_gflops": gflops,
        "load_start": load_start, "load_end": load_average(),
        "finished": time.strftime("%Y-%m-%d %H:%M:%S"),
    }


def run_episode(instance, policy, max_steps: int, log_every: int, started: float):
    """rollout()'s loop (same calls, same order), with a progress line and the ISR every
    `log_every` steps: a long run shows how far it is and whether agents still arrive."""
    import numpy as np
    from mapf_gpt_core.episode import Episode
    from mapf_gpt_core.tokenizer import NUM_TOKENS

    episode = Episode(instance, max_steps, keep_trajectory=False)
    policy.reset()
    buffer = np.empty((instance.num_agents, NUM_TOKENS), dtype=np.uint8)
    curve = []
    while not episode.done:
        if episode.step_count % log_every == 0:
            isr = float(episode.metrics()["ISR"])
            curve.append(isr)
            print(f"  {instance.num_agents:,} agents: step {episode.step_count}, ISR "
                  f"{isr:.4f}, {time.perf_counter() - started:.0f} s", file=sys.stderr,
                  flush=True)
        tokens = episode.observe(buffer)
        t0 = time.perf_counter()
        actions = policy.act(tokens)
        episode.timings["policy_s"] += time.perf_counter() - t0
        episode.step(actions)
    return episode.result(), curve


def instance_tokens(instance, rows: int):
    """The first `rows` agents' opening observations (for the policy's warm-up call)."""
    import numpy as np
    from mapf_gpt_core.tokenizer import Tokenizer
    tokenizer = Tokenizer(instance.grid)
    tokenizer.reset(instance.starts[:rows], instance.goals[:rows])
    return tokenizer.update(instance.starts[:rows], instance.goals[:rows],
                            np.full(rows, -1, np.int64))


# ------------------------------------------------------------------------------ the table

def read_rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]


def same_run(row: dict, key: dict) -> bool:
    return all(row.get(k) == v for k, v in key.items())


def markdown(rows: list[dict]) -> str:
    lines = ["| agents | ISR | CSR | episode length | total time s | decision µs/agent-step "
             "| tokenizer | model | simulator | CPU µs/agent-step | vs smallest "
             "| observations computed | model µs per computed one | peak RSS MB "
             "| peak GPU MB | paper: ISR, length, total s, µs | device, precision, batch "
             "| load avg start / end | matmul GFLOP/s |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---|---|---:|"]
    base = {}
    for r in sorted(rows, key=lambda r: (tuple(str(r[k]) for k in RUN_KEYS), r["agents"])):
        key = tuple(str(r[k]) for k in RUN_KEYS)
        base.setdefault(key, r["decision_us"])
        paper = PAPER.get(r["agents"])
        paper_text = (f"{paper[0]} %, {paper[1]}, {paper[2]:,}, {paper[3]}" if paper else "")
        gpu = f"{r['peak_gpu_mb']:.0f}" if r.get("peak_gpu_mb") is not None else "-"
        # rows from before these two columns existed render as "-"
        share = (f"{r['computed_share'] * 100:.1f} %" if "computed_share" in r else "-")
        per_computed = (f"{r['model_us_per_computed']:.1f}" if "model_us_per_computed" in r
                        else "-")
        lines.append(
            f"| {r['agents']:,} | {r['ISR'] * 100:.2f} % | {r['CSR']:.0f} | {r['ep_length']} | "
            f"{r['total_s']:,.1f} | {r['decision_us']:.1f} | {r['tokenizer_us']:.1f} | "
            f"{r['model_us']:.1f} | {r['simulator_us']:.2f} | {r['cpu_us']:.1f} | "
            f"{r['decision_us'] / base[key]:.2f}x | {share} | {per_computed} | "
            f"{r['peak_rss_mb']:,.0f} | {gpu} | "
            f"{paper_text} | {r['device']}, {r['precision']}, {r['batch_size']} | "
            f"{r['load_start']} / {r['load_end']} | {r['matmul_gflops']:.0f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--max-agents", type=int, default=LARGEST,
                    help=f"largest size (sizes double from {SMALLEST:,}; default {LARGEST:,})")
    ap.add_argument("--weights", default=str(REPO / "weights" / "default.pt"))
    ap.add_argument("--precision", default="auto")
    ap.add_argument("--batch-size", type=int, default=None,
                    help="rows per policy call (default: the Policy's for the device)")
    ap.add_argument("--device", default=None, help="cpu, cuda[:N] (default: best available)")
    ap.add_argument("--seed", type=int, default=0, help="instance and sampler seed")
    ap.add_argument("--max-steps", type=int, default=512, help="episode step limit (512)")
    ap.add_argument("--out", default=str(DEFAULT_OUT), help="JSON lines, one row per size")
    ap.add_argument("--markdown", default=None, help="write the table of --out to this file")
    ap.add_argument("--table-only", action="store_true",
                    help="only render the rows of --out (to stdout and --markdown); run nothing")
    ap.add_argument("--log-every", type=int, default=16, help="progress line every N steps")
    ap.add_argument("--child", type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.max_agents < SMALLEST:
        ap.error(f"--max-agents must be at least {SMALLEST:,}")
    if args.max_steps < 1 or args.log_every < 1:
        ap.error("--max-steps and --log-every must be positive")
    if args.child is not None:
        print(json.dumps(run_size(args)))
        return 0
    if not Path(args.weights).is_file():
        print(f"error: no weights file {args.weights}", file=sys.stderr)
        return 2

    out = Path(args.out)
    if args.table_only:
        return write_table(out, args.markdown)
    out.parent.mkdir(parents=True, exist_ok=True)
    passthrough = ["--weights", args.weights, "--precision", args.precision,
                   "--seed", str(args.seed), "--max-steps", str(args.max_steps),
                   "--log-every", str(args.log_every)]
    if args.batch_size is not None:
        passthrough += ["--batch-size", str(args.batch_size)]
    if args.device is not None:
        passthrough += ["--device", args.device]
    from mapf_gpt_core.checkpoint import file_digest
    from mapf_gpt_core.policy import DEFAULT_BATCH_SIZE, ID_LENGTH, resolve_device
    device = str(resolve_device(args.device))
    key = {"weights_id": file_digest(args.weights)[:ID_LENGTH], "precision": args.precision,
           "batch_size": args.batch_size or DEFAULT_BATCH_SIZE.get(device.split(":")[0], 1024),
           "device": device, "seed": args.seed, "max_steps": args.max_steps}
    for n in sizes(args.max_agents):
        done = [r for r in read_rows(out) if r["agents"] == n and same_run(r, key)]
        if done:
            print(f"{n:,} agents: done already ({done[-1]['finished']}), skipped",
                  file=sys.stderr, flush=True)
            continue
        print(f"{n:,} agents ...", file=sys.stderr, flush=True)
        cmd = [sys.executable, __file__, "--child", str(n)] + passthrough
        text = subprocess.run(cmd, check=True, stdout=subprocess.PIPE, text=True).stdout
        row = json.loads(text.strip().splitlines()[-1])
        with open(out, "a") as f:
            f.write(json.dumps(row) + "\n")
        print(markdown([row]).splitlines()[-1], flush=True)
    return write_table(out, args.markdown)


def write_table(out: Path, markdown_file: str | None) -> int:
    table = markdown(read_rows(out))
    print(table)
    if markdown_file:
        Path(markdown_file).write_text(table + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
