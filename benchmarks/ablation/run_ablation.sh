#!/usr/bin/env bash
# The fine-tuning ablation (DDG vs DAgger vs plain expert data), as it ran:
#
#   git worktree add ../ablation 7362e8d          # the frozen code the ablation ran with
#   nohup nice -n 10 bash benchmarks/ablation/run_ablation.sh ../ablation > ablation.log 2>&1 &
#
# Everything runs in SNAPSHOT (data/, runs/), one 1-thread job at a time, and every step skips
# what exists (generate, train and ddg also resume by themselves), so the same command resumes
# after an interruption. ROUNDS (default 6) iterations per mode; PY (default this checkout's
# .venv/bin/python) must import torch and numba; the snapshot's code is what runs.
set -euo pipefail
[ $# = 1 ] && [ -d "$1/training" ] || { echo "usage: bash run_ablation.sh SNAPSHOT (a checkout of the project)" >&2; exit 2; }
HERE=$(cd "$(dirname "$0")" && pwd)
REPO=$(cd "$HERE/../.." && pwd)
PY=${PY:-$REPO/.venv/bin/python}
SNAPSHOT=$(cd "$1" && pwd)
RUN="$PY $HERE/count_expert_calls.py $SNAPSHOT"
ROUNDS=${ROUNDS:-6}
cd "$SNAPSHOT"
mkdir -p data runs/ablation
log() { echo "[$(date +%H:%M:%S)] $*"; }

# 1. Behavioural-cloning data (LaCAM* 1 s, 32 agents, 90 % POGEMA-style mazes) and the BC start.
log "BC data"
$RUN data/calls_bc.jsonl training.generate --out data/bc --shards 4 --val-shards 1 --instances-per-shard 16 \
  --time-limit 1.0 --workers 1 --no-progress
log "BC training"
$RUN /dev/null training.train --data data/bc --preset tiny --out runs/bc --max-steps 800 --batch-size 128 \
  --lr 1e-3 --min-lr 1e-4 --warmup-steps 50 --threads 1 --eval-interval 200 --log-interval 100 --resume auto --seed 0
[ -f runs/bc/weights.pt ] || $RUN /dev/null training.train --export runs/bc/ckpt.pt runs/bc/weights.pt
valloss() { [ -f "$2/val.json" ] || $PY "$HERE/val_loss.py" "$SNAPSHOT" data/bc "$1" "$2/val.json"; }
valloss runs/bc/weights.pt runs/bc

# 2. The three modes, interleaved one iteration at a time, with the same 16 accurate-expert
#    (LaCAM*, 1 s) calls per iteration: ddg 16 episodes, one LaCAM* call each at the worst
#    window; dagger 2 episodes, a LaCAM* call at every 16th state; plain 16 instances solved
#    from the start. Each iteration fine-tunes from the previous one on all new data so far,
#    mixed 1:3 with the BC data.
declare -A INSTANCES=([ddg]=16 [dagger]=2 [plain]=16)
for k in $(seq 1 "$ROUNDS"); do
  for mode in ddg dagger plain; do
    out=runs/ablation/$mode
    n=${INSTANCES[$mode]}
    it=$(printf "%02d" $((k - 1)))
    if [ ! -f "$out/iter_$it/weights.pt" ]; then
      log "$mode iteration $((k - 1))"
      $RUN "$out/calls_iter_$it.jsonl" training.ddg --weights runs/bc/weights.pt --data data/bc --out "$out" \
        --mode $mode --iterations $k --instances $n --instances-per-shard $n --workers 1 \
        --stride 16 --horizon 32 --min-delta 3 --fast-algorithm lacam --fast-time-limit 0.2 \
        --agents 32 --maze-ratio 0.9 --time-limit 1.0 \
        --steps 120 --batch-size 128 --lr 5e-4 --min-lr 5e-5 --warmup-steps 20 --mix-fraction 0.25 \
        --all-iterations --threads 1 --eval-instances 0 --no-progress
    fi
    valloss "$out/iter_$it/weights.pt" "$out/iter_$it"
  done
done

# 3. Rollouts on the selection draw (seed 1), 21x21 mazes, 128 steps, sampled actions: "main"
#    is 32/48/64 agents on 8 instances each, "m16" 16 agents on 32 instances, "wide" 32/48/64
#    agents on 32 instances (the start and the last iterations only). The most informative
#    first (the start, the last iteration), so a cut-off run still has comparable points.
evaluate() {  # main|m16|wide folder weights
  local outf args
  case $1 in
    main) outf=eval.json; args="--agents 32,48,64 --instances 8" ;;
    m16) outf=eval16.json; args="--agents 16 --instances 32" ;;
    wide) outf=eval32.json; args="--agents 32,48,64 --instances 32" ;;
  esac
  [ -f "$2/$outf" ] && return 0
  log "evaluate $1 $3"
  $RUN /dev/null training.evaluate --weights "$3" --maps maze:21x21 $args --seed 1 --threads 1 \
    --json "$2/$outf.tmp" && mv "$2/$outf.tmp" "$2/$outf"
}
last=$(printf "%02d" $((ROUNDS - 1)))
evaluate main runs/bc runs/bc/weights.pt
evaluate m16 runs/bc runs/bc/weights.pt
for item in main:$last m16:$last $(for kind in main m16; do seq -f "$kind:%02g" 0 $((ROUNDS - 2)); done); do
  for mode in ddg dagger plain; do
    d=runs/ablation/$mode/iter_${item#*:}
    evaluate ${item%%:*} $d $d/weights.pt
  done
done

# The main rows again on 32 instances for each mode's last iteration and the start ("wide").
for d in runs/ablation/ddg/iter_$last runs/ablation/dagger/iter_$last runs/ablation/plain/iter_$last runs/bc; do
  evaluate wide $d $d/weights.pt
done

# 4. The results file, its table and the plot.
$PY "$HERE/collect_results.py" "$SNAPSHOT" "$REPO/benchmarks/results/ablation/results.json"
$PY "$HERE/tables.py" "$REPO/benchmarks/results/ablation/results.json"
$PY "$REPO/benchmarks/plot_ablation.py"
log "all done"
