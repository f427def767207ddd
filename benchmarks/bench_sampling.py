"""How action selection and episode length move CSR: sampled at several temperatures, and
greedy (argmax), with CSR / ISR read at several step limits from one long episode each.

Runs on the selection draw (`evaluate --seed 1`) by default, so that what it shows can inform
choices without touching the reported held-out set. Prints a markdown table.

    .venv/bin/python benchmarks/bench_sampling.py --weights weights/default.pt \\
        [--map maze:21x21] [--agents 32] [--instances 16] [--temperatures 1.0,0.8,0.6] [--steps 128,256] \\
        [--goal-wait-biases 1.2,2.5,-0.7] [--no-greedy]
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from machine import header

from mapf_gpt_core import tokenizer
from mapf_gpt_core.policy import Policy
from mapf_gpt_core.rollout import rollout_many
from training.evaluate import SELECTION_SEED, held_out_instances

# The observer's own agent block comes first, after the cost-to-go window: [dr, dc, goal_dr,
# goal_dc, ...], offsets stored as value + GOAL_LIMIT.
GOAL_ROW, GOAL_COL = tokenizer.WINDOW_CELLS + 2, tokenizer.WINDOW_CELLS + 3
ZERO_OFFSET = tokenizer.GOAL_LIMIT


class TemperaturePolicy:
    """Samples from softmax(logits / T) of a Policy, with its own seeded stream. With
    goal_wait_bias, agents standing on their goal get that much added to the wait logit (the
    training data drops most of those waits; +log(1 / kept share) would undo that prior)."""

    def __init__(self, policy: Policy, temperature: float, seed: int = 0, goal_wait_bias: float = 0.0):
        self.policy, self.temperature, self.seed = policy, temperature, seed
        self.goal_wait_bias = goal_wait_bias
        self.reset()

    def reset(self) -> None:
        self.rng = np.random.default_rng(self.seed)

    def act(self, tokens) -> np.ndarray:
        z = self.policy.logits(tokens) / self.temperature
        if self.goal_wait_bias:
            t = np.asarray(tokens)
            home = (t[:, GOAL_ROW] == ZERO_OFFSET) & (t[:, GOAL_COL] == ZERO_OFFSET)
            z = z.copy()
            z[home, 0] += self.goal_wait_bias
        p = np.exp(z - z.max(axis=1, keepdims=True))
        p /= p.sum(axis=1, keepdims=True)
        u = self.rng.random((len(p), 1))
        return np.minimum((p.cumsum(axis=1) < u).sum(axis=1), p.shape[1] - 1).astype(np.int64)


def at_limits(results, instances, limits):
    """CSR / ISR of each episode as if it had been cut at each step limit."""
    out = {}
    for T in limits:
        home = [(r.trajectory[min(T, len(r.trajectory) - 1)] == np.asarray(i.goals)).all(-1)
                for r, i in zip(results, instances)]
        out[T] = (float(np.mean([h.all() for h in home])), float(np.mean([h.mean() for h in home])))
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--weights", default="weights/default.pt")
    p.add_argument("--map", default="maze:21x21")
    p.add_argument("--agents", type=int, default=32)
    p.add_argument("--instances", type=int, default=16)
    p.add_argument("--seed", type=int, default=SELECTION_SEED, help="instance draw (1: the selection draw)")
    p.add_argument("--temperatures", default="1.0,0.8,0.6")
    p.add_argument("--steps", default="128,256", help="step limits read off one episode of the longest")
    p.add_argument("--goal-wait-biases", default="", help="extra rows at T = 1 with these bonuses on the wait logit of agents on their goal, e.g. 1.2,2.5,-0.7")
    p.add_argument("--no-greedy", action="store_true", help="skip the greedy row")
    p.add_argument("--threads", type=int, default=2)
    a = p.parse_args()

    import torch

    torch.set_num_threads(a.threads)
    limits = sorted(int(x) for x in a.steps.split(","))
    insts = held_out_instances(a.map, a.agents, a.instances, a.seed)
    base = Policy(a.weights, device="cpu")
    rows = [(f"sampled, T = {float(t):g}", TemperaturePolicy(base, float(t))) for t in a.temperatures.split(",")]
    rows += [(f"T = 1, goal-wait bias {float(b):+g}", TemperaturePolicy(base, 1.0, goal_wait_bias=float(b)))
             for b in a.goal_wait_biases.split(",") if b]
    if not a.no_greedy:
        rows.append(("greedy", Policy(a.weights, device="cpu", greedy=True)))

    print(f"{header()}; weights "
          f"{a.weights} (id {base.checkpoint_id}); {a.map}, {a.agents} agents, {len(insts)} instances, "
          f"draw --seed {a.seed}\n")
    print("| actions | " + " | ".join(f"CSR / ISR at {T}" for T in limits) + " | seconds |")
    print("| --- | " + " | ".join("---" for _ in limits) + " | --- |")
    for name, pol in rows:
        t0 = time.time()
        res = rollout_many(insts, pol, max_steps=limits[-1], keep_trajectory=True)
        got = at_limits(res, insts, limits)
        print(f"| {name} | " + " | ".join(f"{got[T][0]:.3f} / {got[T][1]:.3f}" for T in limits)
              + f" | {time.time() - t0:.0f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
