"""`mapf-gpt benchmark`: the POGEMA benchmark protocol, one-shot MAPF (training.benchmark) or,
with --lifelong, the published lifelong scenarios (training.benchmark_lifelong); both take the
options of training.benchmark.BenchmarkOptions."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from training import benchmark, benchmark_lifelong, benchmark_lifelong_views

DESCRIPTION = benchmark.DESCRIPTION
add_arguments = benchmark.add_arguments


def main(args: argparse.Namespace) -> int:
    if not args.lifelong:
        return benchmark.main(args)
    status = benchmark_lifelong.main(args)
    if status == 0 and not args.no_views:
        out = Path(args.out or benchmark_lifelong.DEFAULT_OUT)
        written = benchmark_lifelong_views.write_views(
            benchmark_lifelong_views.load_results(out / "results.csv"), out)
        print("wrote " + ", ".join(str(p) for p in written))
    return status


if __name__ == "__main__":
    from mapf_gpt_core.cli import run_main

    _parser = argparse.ArgumentParser(prog="python -m training.benchmark_command", description=DESCRIPTION,
                                      formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_arguments(_parser)
    sys.exit(run_main(main, _parser.parse_args()))
