"""How fast hostile map specs are refused: `load_map` on specs far over the size limits must fail
with MapSizeError before anything of their size is built (test/core/test_hostile_input.py checks
that nothing is allocated; this measures the time, which a unit test must not assert).

    python benchmarks/bench_refusals.py [--repeat 20]

Prints a table of the median and worst refusal time per spec, and the machine header.
"""
from __future__ import annotations

import argparse
import statistics
import time

from machine import header, load_average

from mapf_gpt_core.maps import MapSizeError, load_map

SPECS = ("empty:100000x100000", "empty:20000x20000", "random:30000x30000:0.2", "maze:20000x20000",
         "perfect-maze:20000x20000", "warehouse:5000x5000")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=20, help="refusals timed per spec")
    args = ap.parse_args()
    print(header())
    print("| spec | median ms | worst ms |\n| --- | ---: | ---: |")
    for spec in SPECS:
        times = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            try:
                load_map(spec)
            except MapSizeError:
                times.append(time.perf_counter() - t0)
            else:
                raise SystemExit(f"{spec} was not refused")
        print(f"| `{spec}` | {statistics.median(times) * 1e3:.3f} | {max(times) * 1e3:.3f} |")
    print(f"load average after: {load_average()}")


if __name__ == "__main__":
    main()
