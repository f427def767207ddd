"""What goal changes cost the tokenizer in lifelong episodes.

A lifelong episode (POGEMA's on_target="restart", mapf_gpt_core.lifelong, next goals from
POGEMA's seeded generator) is driven by the agents' own observations: each takes the greedy
move of its tokens (80 %) or a random action (20 %), under POGEMA's soft collisions. Pass A
times `Tokenizer.update` along that episode, goals changing on arrival. Pass B replays the
same positions and actions with every agent's goal frozen at its first one. The difference
A - B is what the goal changes cost. The two passes run in lockstep (A then B at each step,
so load changes on the shared machine hit both), `--repeats` times on fresh tokenizers, and
the per-step minimum is kept. The first step (every window
computed from nothing in both passes) is left out of the sums.

Scenarios:
- 64x64 random map (density 0.2), 256 agents, 256 steps (15 repeats), first goals where
  POGEMA puts them;
- 2048x2048 random map (density 0.2), 8,192 agents, 32 steps (one repeat), first goals within 64 cells of
  the start (so that arrivals, and far next goals, start early: a heavier load of goal changes
  than the steady state).

    .venv/bin/python benchmarks/bench_lifelong_tokenizer.py [--quick] [--out FILE.md]
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from machine import header, load_average

SCENARIOS = {
    "64x64, 256 agents": dict(side=64, agents=256, steps=256, max_distance=None, repeats=15),
    "2048x2048, 8192 agents": dict(side=2048, agents=8192, steps=32, max_distance=64, repeats=1),
}
QUICK = {
    "64x64, 256 agents": dict(side=64, agents=256, steps=64, max_distance=None),
    "512x512, 2048 agents": dict(side=512, agents=2048, steps=16, max_distance=64),
}
SEED = 20261222


def episode(spec):
    """The lifelong episode: per step the positions, goals and last actions the tokenizer
    gets, and the arrivals."""
    from mapf_gpt_core.instances import generate_instance
    from mapf_gpt_core.lifelong import GoalGenerator, LifelongSimulator, lifelong_instance
    from mapf_gpt_core.tokenizer import Tokenizer

    rng = np.random.default_rng(SEED)
    side = spec["side"]
    grid = rng.random((side, side)) < 0.2
    inst = lifelong_instance(generate_instance(grid, spec["agents"], seed=SEED,
                                               max_distance=spec["max_distance"]),
                             GoalGenerator(SEED))
    sim = LifelongSimulator(inst, spec["steps"], keep_history=False)
    tok = Tokenizer(inst.grid)
    tok.reset(inst.starts, inst.goals)
    n = inst.num_agents
    last = np.full(n, -1, np.int64)
    steps = []
    while not sim.done:
        pos, goals = sim.positions.copy(), sim.goals.copy()
        tokens = tok.update(pos, goals, last)
        bits = tokens[:, 130].astype(np.int64) - 50
        greedy = np.select([(bits & m) > 0 for m in (8, 4, 2, 1)], [1, 2, 3, 4], 0)
        actions = np.where(rng.random(n) < 0.8, greedy, rng.integers(0, 5, n))
        steps.append((pos, goals, last))
        sim.step(actions)
        last = actions
        steps[-1] += (int(sim.arrived.size),)
    return inst, steps


def _stats(tok):
    ctg = tok._costtogo
    if ctg.fields is not None:
        return "fields", ctg.fields.fields_computed, ctg.fields.nbytes
    return "patches", ctg.patches_computed, ctg.pool.nbytes


def timed_passes(inst, steps):
    """Both passes in lockstep, A then B at every step (a load change on the shared machine
    then hits both alike)."""
    from mapf_gpt_core.tokenizer import Tokenizer

    tok_a, tok_b = Tokenizer(inst.grid), Tokenizer(inst.grid)
    for tok in (tok_a, tok_b):
        tok.reset(inst.starts, inst.goals)
    out = np.empty((inst.num_agents, 256), np.uint8)
    ta, tb = [], []
    for pos, goals, last, _ in steps:
        t0 = time.perf_counter()
        tok_a.update(pos, goals, last, out=out)
        t1 = time.perf_counter()
        tok_b.update(pos, inst.goals, last, out=out)
        t2 = time.perf_counter()
        ta.append(t1 - t0)
        tb.append(t2 - t1)
    return np.array(ta), np.array(tb), _stats(tok_a), _stats(tok_b)


def run(name, spec, repeats):
    t0 = time.perf_counter()
    inst, steps = episode(spec)
    a = b = None
    for _ in range(spec.get("repeats", repeats)):
        ta, tb, (mode, comp_a, mem), (_, comp_b, _) = timed_passes(inst, steps)
        a = ta if a is None else np.minimum(a, ta)
        b = tb if b is None else np.minimum(b, tb)
    arrivals = np.array([s[3] for s in steps])
    changed = np.concatenate([[0], arrivals[:-1]])   # goals seen changed at step t
    sa, sb = a[1:].sum(), b[1:].sum()
    with_change = changed[1:] > 0
    return {
        "scenario": name, "steps": len(steps), "mode": mode,
        "arrivals": int(arrivals.sum()), "arrivals/step": arrivals.mean(),
        "B ms/step": 1e3 * sb / (len(steps) - 1), "A ms/step": 1e3 * sa / (len(steps) - 1),
        "overhead": (sa - sb) / sb,
        "overhead, steps with changes": ((a[1:][with_change].sum() - b[1:][with_change].sum())
                                         / b[1:][with_change].sum()) if with_change.any() else 0.0,
        "us/goal change": 1e6 * (sa - sb) / max(int(changed[1:].sum()), 1),
        "computed A/B": f"{comp_a}/{comp_b}", "cache MiB": mem / 2**20,
        "wall s": time.perf_counter() - t0,
    }


def table(rows) -> str:
    keys = list(rows[0])
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    for r in rows:
        cells = []
        for k in keys:
            v = r[k]
            if k.startswith("overhead"):
                cells.append(f"{100 * v:+.1f} %")
            elif isinstance(v, float):
                cells.append(f"{v:.2f}")
            else:
                cells.append(str(v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="smaller scenarios (a smoke run)")
    p.add_argument("--repeats", type=int, default=5, help="passes per variant (minimum kept)")
    p.add_argument("--only", default=None, help="run only the scenarios whose name has this text")
    p.add_argument("--out", default=None, help="also write the table to this Markdown file")
    args = p.parse_args(argv)
    import numba
    first = f"{header()}; numba threads {numba.get_num_threads()}"
    print(first, flush=True)
    rows = []
    for name, spec in (QUICK if args.quick else SCENARIOS).items():
        if args.only and args.only not in name:
            continue
        rows.append(run(name, spec, args.repeats))
        print(table(rows[-1:]), flush=True)
    text = (f"{first}; load average after: {load_average()}\n\n{table(rows)}\n\n"
            "A: goals change on arrival (lifelong); B: the same positions, goals frozen. "
            "overhead = (A - B) / B over steps 1..T-1 (per-step minimum of the repeats).\n")
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
