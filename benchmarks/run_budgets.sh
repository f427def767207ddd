#!/usr/bin/env bash
# Re-measures every budget row of the README's budget table in one go, one benchmark at a time (run it on an
# otherwise idle machine), and keeps the printed tables under benchmarks/results/budgets/.
# Usage: bash benchmarks/run_budgets.sh   (about 15 minutes on the 2-core machine)
set -uo pipefail
cd "$(dirname "$0")/.."
out=benchmarks/results/budgets
mkdir -p "$out"
py=.venv/bin/python
{
  echo "# Budget re-measurement, $(date -u '+%Y-%m-%d %H:%M UTC')"
  echo
  echo "Machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), load average before: $(cut -d' ' -f1-3 /proc/loadavg)"
} > "$out/README.md"
run() {  # name, command...
  local name=$1; shift
  echo "== $name: $*"
  ( time "$@" ) > "$out/$name.txt" 2>&1
  echo "   exit $? ($(tail -3 "$out/$name.txt" | grep real))"
}
run simulator $py benchmarks/bench_simulator.py --steps 20 --actions random
run tokenizer $py benchmarks/bench_tokenizer.py
run policy $py benchmarks/bench_policy.py --preset 2M --repeats 5 --skip-agreement
run ros bash scripts/netns.sh $py benchmarks/bench_ros.py --agents 32 1024 --steps 48 --skip 1024:per-agent
run expert $py benchmarks/bench_expert.py --quick
echo "load average after: $(cut -d' ' -f1-3 /proc/loadavg)" >> "$out/README.md"
