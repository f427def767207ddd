#!/usr/bin/env bash
# The budget benchmarks of two checkouts side by side, on one machine in one run: each benchmark
# at BASE, then at HEAD, before the next, so that both see the same machine state (run it on an
# otherwise idle machine). The tables land in OUT/<benchmark>-{base,head}.txt with a README that
# names both commits, the CPU and the load.
# Usage: bash benchmarks/compare_budgets.sh BASE_CHECKOUT [OUT]   (BASE_CHECKOUT: a worktree of
#        the older commit, e.g. `git worktree add --detach ../base <commit>`; HEAD is this one)
set -uo pipefail
cd "$(dirname "$0")/.."
head_dir=$PWD
base_dir=$(cd "${1:?usage: compare_budgets.sh BASE_CHECKOUT [OUT]}" && pwd)
out=${2:-benchmarks/results/budgets/compare}
mkdir -p "$out"
py=$head_dir/.venv/bin/python
{
  echo "# Budget benchmarks, two commits side by side ($(date -u '+%Y-%m-%d %H:%M UTC'))"
  echo
  echo "base: $(git -C "$base_dir" log --oneline -1)"
  echo "head: $(git -C "$head_dir" log --oneline -1)"
  echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs); AVX512/AMX flags: $(grep -m1 '^flags' /proc/cpuinfo | tr ' ' '\n' | grep -E '^(avx512|amx)' | xargs | sed 's/^$/none/')"
  echo "load average before: $(cut -d' ' -f1-3 /proc/loadavg)"
} > "$out/README.md"
run() {  # name, args of the benchmark script...
  local name=$1 script=$2; shift 2
  for side in base head; do
    local dir=$base_dir
    [ "$side" = head ] && dir=$head_dir
    echo "== $name ($side): $script $*"
    ( cd "$dir" && time PYTHONPATH="$dir" "$py" "benchmarks/$script" "$@" ) > "$out/$name-$side.txt" 2>&1
    echo "   exit $?"
  done
}
run simulator bench_simulator.py --steps 20 --actions random
run tokenizer bench_tokenizer.py
run policy bench_policy.py --preset 2M --repeats 5 --skip-agreement
run expert bench_expert.py --quick
echo "load average after: $(cut -d' ' -f1-3 /proc/loadavg)" >> "$out/README.md"
