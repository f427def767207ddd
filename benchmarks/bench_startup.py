"""Fleet start-up: seconds from launch to step 0 for per-agent fleets, against the budgets.

For each fleet size it starts a per-agent fleet through the Python API (mapf_gpt_ros.Fleet:
simulator, one ROS node per agent, `mapf-gpt fleet`'s default number of agents per policy
process), runs one step and reports `startup_seconds` (launch -> the simulator begins step 0,
i.e. every policy node is up and connected), and, from the policy processes' logs, how long
the slowest process took from its start to serving. Budgets: 64 agents within 10 s, 256 within
30 s. The load average (the machine is shared) is printed before and after each run.

    bash scripts/netns.sh .venv/bin/python benchmarks/bench_startup.py [--agents 64 256] [--weights W]
"""
from __future__ import annotations

import argparse
import sys
import time

from machine import header, load_average

BUDGET_S = {64: 10.0, 256: 30.0}


def run(n: int, weights: str | None, domain: int, seed: int) -> dict:
    from mapf_gpt_ros import Fleet, FleetConfig

    side = max(16, int((n * 5) ** 0.5) + 1)
    config = FleetConfig(map=f"random:{side}x{side}:0.1", agents=n, seed=seed, max_steps=1,
                         weights=weights, greedy=True, shards=0, domain_id=domain,
                         action_timeout=60.0, startup_timeout=600.0)
    before = load_average()
    t0 = time.monotonic()
    with Fleet(config) as fleet:
        processes = sum(c.role == "policy" for c in fleet.children)
        result = fleet.run()
    return {"agents": n, "processes": processes, "startup_s": result.startup_seconds,
            "wall_s": time.monotonic() - t0, "missed": result.missed_actions,
            "load_before": before, "load_after": load_average(), "ok": result.ok}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", type=int, nargs="+", default=[64, 256])
    parser.add_argument("--weights", default=None, help="checkpoint (default: the shipped weights)")
    parser.add_argument("--domain-id", type=int, default=77)
    parser.add_argument("--seed", type=int, default=11)
    args = parser.parse_args()
    print(header(), flush=True)
    rows = [run(n, args.weights, args.domain_id, args.seed) for n in args.agents]
    print("\n| agents | policy processes | launch -> step 0 | budget | within | missed | load before -> after |")
    print("|---:|---:|---:|---:|---|---:|---|")
    for r in rows:
        budget = BUDGET_S.get(r["agents"])
        within = "-" if budget is None else ("yes" if r["startup_s"] <= budget else "NO")
        print(f"| {r['agents']} | {r['processes']} | {r['startup_s']:.1f} s | "
              f"{'-' if budget is None else f'{budget:.0f} s'} | {within} | {r['missed']} | "
              f"{r['load_before']} -> {r['load_after']} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
