"""Run a training module from a frozen checkout of the project, counting expert calls.

    python benchmarks/ablation/count_expert_calls.py SNAPSHOT CALL_LOG MODULE [ARGS...]

SNAPSHOT (the checkout the ablation ran from) goes first on sys.path, ahead of any editable
install, and mapf_gpt_core.expert.solve is wrapped so that every solver call appends one line
(algorithm, time limit, agents, runtime, status) to CALL_LOG (/dev/null to count nothing).
The modules import `solve` inside their functions, so the wrapper sees every call; behaviour
is unchanged.
"""
import json
import os
import runpy
import sys
import time

if len(sys.argv) < 4:
    print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
    sys.exit(2)
snapshot = os.path.abspath(sys.argv[1])
sys.path.insert(0, snapshot)

import mapf_gpt_core  # noqa: E402
import mapf_gpt_core.expert as expert  # noqa: E402
import training  # noqa: E402

for mod in (mapf_gpt_core, training):
    if not mod.__file__.startswith(snapshot + os.sep):
        print(f"error: {mod.__name__} comes from {mod.__file__}, not the snapshot {snapshot}", file=sys.stderr)
        sys.exit(2)

call_log, module = sys.argv[2], sys.argv[3]
_solve = expert.solve


def counted_solve(grid, starts, goals, *args, **kwargs):
    t0 = time.time()
    sol = _solve(grid, starts, goals, *args, **kwargs)
    if grid.shape != (4, 4):  # expert_data.warm_up's toy instance is not a real call
        with open(call_log, "a") as f:
            f.write(json.dumps({"algorithm": kwargs.get("algorithm"), "time_limit": kwargs.get("time_limit"),
                                "agents": int(len(starts)), "runtime": float(sol.runtime),
                                "wall": time.time() - t0, "status": sol.status, "at": time.time()}) + "\n")
    return sol


expert.solve = counted_solve
sys.argv = [module] + sys.argv[4:]
runpy.run_module(module, run_name="__main__", alter_sys=True)
