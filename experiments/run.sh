#!/usr/bin/env bash
# The learner's ablation at equal wall-clock budget, as before: now one sweep (experiments/sweep.py,
# the rows in experiments/ablation.yaml).
#
#   experiments/run.sh OUT [BUDGET_S] [EPISODES] [ROW ...]
#
# SEED (default 0; several: "0,1,2") picks the training seeds, TORCH_THREADS (default 1) each
# trial's torch threads, EVAL_SHEEP (default 7) the evaluated flock sizes, PARALLEL (default 1) the
# trials run at a time, ENGINE=ray (with RAY_ADDRESS) sends the trials to a Ray cluster. Each trial
# goes in OUT/ROW/seed-K; the table in OUT/sweep.md.
set -euo pipefail
out=${1:?usage: run.sh OUT [BUDGET_S] [EPISODES] [ROW ...]}
budget=${2:-600}
episodes=${3:-20}
shift $(( $# < 3 ? $# : 3 ))
rows=()
for row in "$@"; do rows+=(--row "$row"); done
here=$(cd "$(dirname "$0")" && pwd)
exec python "$here/sweep.py" "$out" --budget-s "$budget" --episodes "$episodes" --seeds "${SEED:-0}" \
  --torch-threads "${TORCH_THREADS:-1}" --eval-sheep "${EVAL_SHEEP:-7}" --parallel "${PARALLEL:-1}" \
  --engine "${ENGINE:-local}" --address "${RAY_ADDRESS:-}" "${rows[@]}"
