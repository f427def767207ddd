"""ROS fleet vs in-process rollout: step latency and episode time, same model and instance.

For each fleet size and mode (per-agent topics, shard topics) it runs `mapf-gpt fleet` (real
processes, real DDS, loopback only) and the in-process `mapf_gpt_core.rollout` on the same
instance with the same weights, greedy, and reports per-step latency (median and mean over the
episode, from the simulator's own timing: tokenize, publish, wait for every action, step) and
the episode time (sum of steps; start-up of the processes shown separately). The ROS overhead
is the median ROS step minus the median in-process step.

Run inside the loopback-only namespace:
    bash scripts/netns.sh .venv/bin/python benchmarks/bench_ros.py [--agents 8 32 128 1024]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]

# (map, shards in shard mode) per fleet size. Per-agent mode hosts as many agents per policy
# process as `mapf-gpt fleet` does by default (launcher.default_agents_per_process) unless
# --per-process says otherwise.
LAYOUT = {8: ("random:32x32:0.2", 1), 32: ("random:32x32:0.2", 1),
          128: ("random:32x32:0.2", 2), 1024: ("random:64x64:0.1", 4)}


def layout(n: int):
    from mapf_gpt_ros.launcher import default_agents_per_process

    if n in LAYOUT:
        spec, shards = LAYOUT[n]
    else:
        side = max(32, int(np.ceil(np.sqrt(n * 4))))
        spec, shards = f"random:{side}x{side}:0.1", max(1, n // 256)
    return spec, default_agents_per_process(n), shards


def in_process(spec: str, n: int, seed: int, weights: str, steps: int, threads: int) -> dict:
    from mapf_gpt_core.instances import make_instance
    from mapf_gpt_core.policy import Policy
    from mapf_gpt_core.rollout import rollout

    instance = make_instance(spec, n, seed=seed)
    policy = Policy(weights, greedy=True, num_threads=threads)
    rollout(instance, policy, max_steps=2)  # warm-up: kernels and torch first-call costs
    # The callback fires once per step (after the decision, before the simulator step), so
    # successive marks are exactly one whole step apart: tokenize + decide + step.
    marks = []
    t0 = time.perf_counter()
    result = rollout(instance, policy, max_steps=steps,
                     callback=lambda s, tok, act: marks.append(time.perf_counter()))
    total = time.perf_counter() - t0
    step_times = np.diff(np.asarray(marks)) * 1e3 if len(marks) > 2 else np.asarray([total * 1e3])
    steps_done = max(1, result.metrics["ep_length"])
    return {"median_ms": float(np.median(step_times)), "mean_ms": total * 1e3 / steps_done,
            "policy_ms": result.timings["policy_s"] * 1e3 / steps_done,
            "episode_s": total, "steps": int(result.metrics["ep_length"]), "trajectory": result.trajectory}


def ros_fleet(spec: str, n: int, seed: int, weights: str, steps: int, mode: str, per_process: int,
              shards: int, domain: int, threads: int, workdir: Path) -> dict:
    out = workdir / f"ros_{n}_{mode}.json"
    argv = [sys.executable, "-m", "mapf_gpt_core.cli", "fleet", "--map", spec, "--agents", str(n),
            "--seed", str(seed), "--weights", weights, "--greedy", "--max-steps", str(steps),
            "--output", str(out), "--domain-id", str(domain), "--threads", str(threads),
            "--action-timeout", "30", "--startup-timeout", "600"]
    argv += (["--shards", "0", "--agents-per-process", str(per_process)] if mode == "per-agent"
             else ["--shards", str(shards)])
    t0 = time.perf_counter()
    proc = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=1800)
    wall = time.perf_counter() - t0
    if proc.returncode != 0 or not out.exists():
        return {"error": (proc.stdout + proc.stderr)[-1500:]}
    r = json.loads(out.read_text())
    lat = np.asarray(r["step_latency_ms"])
    timing = {k: np.asarray(v) for k, v in r["step_timing_ms"].items()}
    # What ROS adds to a step: publishing the observations plus the part of the wait that
    # is not the policy node's own decision (serialization, DDS, wake-ups, executor).
    overhead = timing["publish_ms"] + timing["wait_ms"] - timing["decision_ms"]
    return {"median_ms": float(np.median(lat)), "mean_ms": float(lat.mean()), "max_ms": float(lat.max()),
            "decision_ms": float(np.median(timing["decision_ms"])),
            "overhead_ms": float(np.median(overhead)), "overhead_p90_ms": float(np.percentile(overhead, 90)),
            "episode_s": float(lat.sum() / 1e3), "wall_s": wall, "steps": len(lat),
            "missed": r["metrics"]["missed_actions"], "processes": r["fleet"]["processes"],
            "trajectory": np.asarray(r["trajectory"])}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--agents", type=int, nargs="+", default=[8, 32, 128, 1024])
    parser.add_argument("--modes", nargs="+", default=["per-agent", "shards"], choices=["per-agent", "shards"])
    parser.add_argument("--skip", nargs="*", default=["1024:per-agent"],
                        help="N:mode pairs not to run (1,024 per-agent nodes do not fit this machine)")
    parser.add_argument("--steps", type=int, default=64)
    parser.add_argument("--per-process", type=int, default=None,
                        help="per-agent nodes per policy process (default: as `mapf-gpt fleet`)")
    parser.add_argument("--preset", default="tiny", help="model preset of the random-init weights")
    parser.add_argument("--weights", default=None, help="checkpoint (default: random-init --preset)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads per process (both paths)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--domain-id", type=int, default=77)
    parser.add_argument("--markdown", default=None, help="also write the table to this file")
    args = parser.parse_args()

    workdir = Path(tempfile.mkdtemp(prefix="bench_ros_"))
    weights = args.weights
    if weights is None:
        from mapf_gpt_core.checkpoint import save_checkpoint
        from mapf_gpt_core.model import random_model
        weights = str(save_checkpoint(workdir / "bench.pt", random_model(args.preset, seed=1)))
    rows = []
    header = ("| agents | mode | processes | in-process step median / mean ms (policy part) "
              "| ROS step median / mean / max ms | ROS decision median ms | ROS overhead median / p90 ms "
              "| ROS - in-process (medians) ms | episode in-process / ROS s | ROS wall incl. start-up s "
              "| missed | same trajectory | load avg |")
    ncol = header.count("|") - 1
    print(header)
    print("|" + "---|" * ncol)
    for n in args.agents:
        spec, per_process, shards = layout(n)
        per_process = args.per_process or per_process
        base = in_process(spec, n, args.seed, weights, args.steps, args.threads)
        for mode in args.modes:
            if f"{n}:{mode}" in args.skip:
                continue
            r = ros_fleet(spec, n, args.seed, weights, args.steps, mode, per_process, shards,
                          args.domain_id, args.threads, workdir)
            label = (f"per-agent ({per_process}/process)" if mode == "per-agent" else f"{shards} shards")
            load = open("/proc/loadavg").read().split()[0]
            if "error" in r:
                line = (f"| {n} | {label} | - | {base['median_ms']:.1f} / {base['mean_ms']:.1f} "
                        f"({base['policy_ms']:.1f}) | FAILED |" + " |" * (ncol - 5))
                print(line, flush=True)
                print(r["error"], file=sys.stderr)
            else:
                same = np.array_equal(r["trajectory"], base["trajectory"])
                line = (f"| {n} | {label} | {r['processes']} "
                        f"| {base['median_ms']:.1f} / {base['mean_ms']:.1f} ({base['policy_ms']:.1f}) "
                        f"| {r['median_ms']:.1f} / {r['mean_ms']:.1f} / {r['max_ms']:.0f} "
                        f"| {r['decision_ms']:.1f} | {r['overhead_ms']:.1f} / {r['overhead_p90_ms']:.1f} "
                        f"| {r['median_ms'] - base['median_ms']:+.1f} "
                        f"| {base['episode_s']:.2f} / {r['episode_s']:.2f} | {r['wall_s']:.0f} "
                        f"| {r['missed']} | {'yes' if same else 'NO'} | {load} |")
                print(line, flush=True)
            rows.append(line)
    if args.markdown:
        Path(args.markdown).write_text("\n".join([header, "|" + "---|" * ncol, *rows]) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
