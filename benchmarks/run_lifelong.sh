#!/usr/bin/env bash
# The committed lifelong benchmark run: every suite and agent count of the published lifelong
# scenarios, in rounds of growing instance counts (each round resumes the last), as processes
# side by side: `search` on random, mazes and puzzles; `search` on the warehouse; `search` on
# cities tiles; `pibt`; the policy with the cs-pibt shield, then the plain policy, on random, mazes
# and puzzles and, in a process of its own, on the warehouse and cities (the puzzles' 2-4-agent
# episodes side by side through batched forward passes, --policy-batch; larger fleets gain
# nothing from it on a CPU).
# Results land in runs/lifelong/<part>/results.csv (the search
# processes share one file: disjoint suites, one append per row); the committed views are
# written from them with
#   python -m training.benchmark_lifelong_views runs/lifelong/*/results.csv --out benchmarks/results/lifelong
# Usage: nohup nice -n 5 bash benchmarks/run_lifelong.sh [PART] > runs/lifelong/log.txt 2>&1 &
# PART: all (default), search-a, search-b, search-c, pibt, policy-a or policy-b; or stall, the
# stall rule's runs (not in all): pibt with --planner-patience 4 everywhere, the shielded policy
# with --shield-patience 4 on puzzles, mazes and the warehouse at 32 agents
# (benchmarks/results/lifelong/stall/); stall-b, the shielded policy with the rule at the points
# where it fell below a published peer without it (warehouse 64, cities tiles 64 and 128).
set -u
cd "$(dirname "$0")/.."
OUT=runs/lifelong
export MAPF_GPT_LMAPF_CACHE="$PWD/$OUT/cache"
mkdir -p "$OUT"
run() {  # DIR ALGORITHMS INSTANCES [more options]
  local dir=$1 alg=$2 n=$3
  shift 3
  .venv/bin/mapf-gpt benchmark --lifelong --algorithms "$alg" --instances "$n" \
      --out "$OUT/$dir" --no-views --quiet "$@"
}
part=${1:-all}
if [ "$part" = all ] || [ "$part" = search-a ]; then
  (
    for n in 16 32; do run search search $n --suite random,mazes,puzzles; done
    echo "search-a done $(date -u +%H:%M:%S)"
  ) > "$OUT/search-a.log" 2>&1 &
fi
if [ "$part" = all ] || [ "$part" = search-b ]; then
  (
    for n in 16 32; do run search search $n --suite warehouse; done
    echo "search-b done $(date -u +%H:%M:%S)"
  ) > "$OUT/search-b.log" 2>&1 &
fi
if [ "$part" = all ] || [ "$part" = search-c ]; then
  (
    for n in 16 32; do run search search $n --suite cities; done
    echo "search-c done $(date -u +%H:%M:%S)"
  ) > "$OUT/search-c.log" 2>&1 &
fi
if [ "$part" = all ] || [ "$part" = pibt ]; then
  (
    for n in 16 32; do run pibt pibt $n; done
    echo "pibt done $(date -u +%H:%M:%S)"
  ) > "$OUT/pibt.log" 2>&1 &
fi
if [ "$part" = all ] || [ "$part" = policy-a ]; then
  (
    run policy-puzzles policy+cs-pibt 32 --policy-batch 32 --suite puzzles
    run policy policy+cs-pibt 32 --suite random,mazes
    run plain-puzzles policy 32 --policy-batch 32 --suite puzzles
    for n in 8 16 32; do run plain policy $n --suite random,mazes; done
    echo "policy-a done $(date -u +%H:%M:%S)"
  ) > "$OUT/policy-a.log" 2>&1 &
fi
if [ "$part" = all ] || [ "$part" = policy-b ]; then
  (
    for n in 8 16 32; do run policy-wc policy+cs-pibt $n --suite warehouse,cities; done
    for n in 8 16 32; do run plain-wc policy $n --suite warehouse,cities; done
    echo "policy-b done $(date -u +%H:%M:%S)"
  ) > "$OUT/policy-b.log" 2>&1 &
fi
if [ "$part" = stall ]; then
  (
    run pibt-patience pibt 32 --planner-patience 4
    run patience policy+cs-pibt 32 --shield-patience 4 --policy-batch 32 --suite puzzles
    run patience policy+cs-pibt 32 --shield-patience 4 --suite mazes
    run patience policy+cs-pibt 32 --shield-patience 4 --suite warehouse --agents 32
    echo "stall done $(date -u +%H:%M:%S)"
  ) > "$OUT/stall.log" 2>&1 &
fi
if [ "$part" = stall-b ]; then  # the shielded policy's points below a peer without the rule
  (
    run patience-w policy+cs-pibt 32 --shield-patience 4 --suite warehouse --agents 64
    run patience-w policy+cs-pibt 32 --shield-patience 4 --suite cities --agents 64
  ) > "$OUT/stall-b1.log" 2>&1 &
  (
    run patience-c policy+cs-pibt 32 --shield-patience 4 --suite cities --agents 128
  ) > "$OUT/stall-b2.log" 2>&1 &
fi
wait
echo "$part done $(date -u +%H:%M:%S)"
