#!/usr/bin/env bash
# First small reproduction on grf/academy_3_vs_1_with_keeper: QMIX, QMIX-RSP, MAPPO,
# MAPPO-RSP x 2 seeds, one run at a time (a shared 2-core machine), then the
# summary table and curves in results/testbeds/ (scripts/grf_summary.py).
# Resumable: a run whose summary.json exists is not rerun.
#
# Usage: scripts/grf_reproduction.sh [STEPS]   (default 25000 env steps per run)
#        scripts/grf_reproduction.sh --summary-only   (tables/curves of finished runs)
# Run directories go to results/testbeds/runs/ (gitignored).
set -euo pipefail
cd "$(dirname "$0")/.."

summary_only=0
if [ "${1:-}" = "--summary-only" ]; then
  summary_only=1
  shift
fi
STEPS=${1:-25000}
TASK=grf/academy_3_vs_1_with_keeper
RUNS=results/testbeds/runs
export OMP_NUM_THREADS=1

for seed in 0 1; do
  [ "$summary_only" = 1 ] && break
  for algo in mappo mappo-rsp qmix qmix-rsp; do
    out="$RUNS/grf_${algo}_s${seed}"
    if [ -f "$out/summary.json" ]; then
      echo "skip $out (done)"
      continue
    fi
    echo "$(date -u +%H:%M:%S) start $algo seed $seed"
    .venv/bin/rsp-rllib train --algo "$algo" --env "$TASK" \
      --env-config checkpoint_reward=True --steps "$STEPS" --seed "$seed" \
      --eval-every 8000 --out "$out" --quiet
    echo "$(date -u +%H:%M:%S) done $algo seed $seed"
  done
done

.venv/bin/python scripts/grf_summary.py "$RUNS" results/testbeds
