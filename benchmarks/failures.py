"""Why episodes fail: where the agents that are not home at the last step are, and what they
were doing. For every episode that misses CSR it reports the agents off their goals at the
end, their shortest-path distance to it, whether they had reached it earlier and left, and how
often they moved in the last --window steps (0 moves = stuck, many = shuffling in congestion).

Runs on the selection draw (`evaluate --seed 1`) by default, so it can inform training choices
without touching the reported held-out set. Prints markdown tables.

    .venv/bin/python benchmarks/failures.py --weights weights/default.pt \\
        [--map maze:21x21] [--agents 32] [--instances 16] [--steps 128] [--window 32] \\
        [--picture first_failure.gif]
"""
from __future__ import annotations

import argparse
import sys

import numpy as np

from machine import description

from mapf_gpt_core.commands.run import PICTURE_SUFFIXES, save_picture
from mapf_gpt_core.distances import bfs_distances
from mapf_gpt_core.policy import Policy
from mapf_gpt_core.rollout import rollout_many
from training.evaluate import SELECTION_SEED, held_out_instances


def episode_failures(instance, trajectory: np.ndarray, window: int) -> dict | None:
    """What the off-goal agents of one episode look like at its end (None if all are home)."""
    goals = instance.goals
    on_goal = (trajectory == goals[None]).all(-1)  # (T+1, N)
    off = np.flatnonzero(~on_goal[-1])
    if off.size == 0:
        return None
    fields = bfs_distances(instance.grid, goals[off])  # one distance field per off-goal agent
    end = trajectory[-1, off]
    dist = fields[np.arange(off.size), end[:, 0], end[:, 1]]
    tail = trajectory[-window - 1:, off]
    moves = (np.abs(np.diff(tail, axis=0)).sum(-1) > 0).sum(0)
    return {"name": instance.name, "off": off.size, "distance": dist, "left_goal": on_goal[:, off].any(0),
            "moves": moves, "window": len(tail) - 1}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--weights", default="weights/default.pt", help="checkpoint to analyse")
    p.add_argument("--map", default="maze:21x21", help="map generator spec of the draw")
    p.add_argument("--agents", type=int, default=32, help="agents per instance")
    p.add_argument("--instances", type=int, default=16, help="instances of the draw")
    p.add_argument("--seed", type=int, default=SELECTION_SEED, help="evaluate --seed of the draw (0 is the reported set)")
    p.add_argument("--steps", type=int, default=128, help="episode length")
    p.add_argument("--window", type=int, default=32, help="last steps in which moves are counted")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    p.add_argument("--picture", default=None,
                   help="also save the first failed episode here: .gif animates it, .png draws the paths")
    args = p.parse_args(argv)
    if args.picture and not args.picture.lower().endswith(PICTURE_SUFFIXES):
        p.error(f"--picture must end in .gif or .png, got {args.picture!r}")
    import torch

    torch.set_num_threads(args.threads)
    insts = held_out_instances(args.map, args.agents, args.instances, args.seed)
    policy = Policy(args.weights, device="cpu", greedy=False, seed=0)
    results = rollout_many(insts, policy, max_steps=args.steps, keep_trajectory=True)
    failed, first = [], None  # summaries of the episodes that miss CSR; (instance, result) of the first
    for inst, res in zip(insts, results):
        summary = episode_failures(inst, np.asarray(res.trajectory), args.window)
        if summary is not None:
            failed.append(summary)
            first = first or (inst, res)
    print(f"# Failed episodes: {args.weights} (id {policy.checkpoint_id}), {args.map}, {args.agents} agents, "
          f"seed {args.seed}, {args.steps} steps; {description()}\n")
    print(f"{len(failed)} of {len(insts)} episodes end with agents off their goals.\n")
    if not failed:
        return 0
    if args.picture:
        inst, res = first
        save_picture(args.picture, inst.grid, res.trajectory, inst.goals,
                     title=f"{inst.name}, weights {policy.checkpoint_id}")
        print(f"first failed episode ({inst.name}) saved to {args.picture}\n")
    print("| instance | agents off goal | distance to goal | had reached it and left | moves in last steps |")
    print("| --- | --- | --- | --- | --- |")
    for f in failed:
        print(f"| {f['name']} | {f['off']} | {' '.join(map(str, f['distance']))} | {int(f['left_goal'].sum())} "
              f"| {' '.join(map(str, f['moves']))} (of {f['window']}) |")
    dist = np.concatenate([f["distance"] for f in failed])
    left = np.concatenate([f["left_goal"] for f in failed])
    moves = np.concatenate([f["moves"] for f in failed])
    window = failed[0]["window"]
    print("\n| off-goal agents | within 2 of goal | within 4 | had reached and left | never moved in the window | moved in over half of it |")
    print("| --- | --- | --- | --- | --- | --- |")
    print(f"| {dist.size} ({dist.size / len(failed):.1f} per failed episode) | {np.mean(dist <= 2):.2f} | "
          f"{np.mean(dist <= 4):.2f} | {left.mean():.2f} | {np.mean(moves == 0):.2f} | {np.mean(moves > window / 2):.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
