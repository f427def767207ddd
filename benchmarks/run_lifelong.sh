#!/usr/bin/env bash
# The committed lifelong benchmark run: every suite and agent count of the published lifelong
# scenarios, in rounds of growing instance counts (each round resumes the last), three
# processes side by side: `search`, then `pibt` followed by the policy with the cs-pibt shield
# and the plain policy. Results land in runs/lifelong/{search,pibt,policy}/results.csv;
# benchmarks/results/lifelong/ is written from them by
#   python -m training.benchmark_lifelong_views runs/lifelong/*/results.csv --out benchmarks/results/lifelong
# Usage: nohup nice -n 5 bash benchmarks/run_lifelong.sh > runs/lifelong/log.txt 2>&1 &
set -u
cd "$(dirname "$0")/.."
OUT=runs/lifelong
export MAPF_GPT_LMAPF_CACHE="$PWD/$OUT/cache"
mkdir -p "$OUT"
run() {  # DIR ALGORITHMS INSTANCES
  .venv/bin/mapf-gpt benchmark --lifelong --algorithms "$2" --instances "$3" \
      --out "$OUT/$1" --no-views --quiet
}
(
  for n in 16 32; do run search search $n; done
  echo "search done $(date -u +%H:%M:%S)"
) > "$OUT/search.log" 2>&1 &
(
  for n in 16 32; do run pibt pibt $n; done
  echo "pibt done $(date -u +%H:%M:%S)"
  for n in 1 2 4 8 16 32; do run policy policy+cs-pibt $n; done
  for n in 1 2 4 8; do run policy-plain policy $n; done
  echo "policy done $(date -u +%H:%M:%S)"
) > "$OUT/policy.log" 2>&1 &
wait
echo "all done $(date -u +%H:%M:%S)"
