#!/usr/bin/env bash
# The paper's route on one CUDA GPU: the frames recipe trained by RL alone (no teacher) for
# train.budget_s (10 minutes) on the perturbed three-layer maps, and its agent steps per second.
#
#   experiments/gpu/frames_rl.sh [OUT]      (OUT: default /tmp/herdflow-frames-rl)
#
# Needs herdflow installed with a CUDA build of torch (`pip install -e .` where torch finds the
# GPU); nothing is downloaded. Prints the run's agent steps per second (its timings, the same
# figure `herdflow bench` gives for a learner) and its learning curve; docs/benchmarks.md
# reports them beside the CPU's.
set -euo pipefail
cd "$(dirname "$0")/../.."
OUT=${1:-/tmp/herdflow-frames-rl}
PARAMS=experiments/params/frames-rl.yaml
mkdir -p "$OUT"
python -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 'no CUDA GPU: torch.cuda.is_available() is False')"
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader || true
# The perturbed model's inputs: the maps and the optimised field of the six-fence map.
herdflow scenarios generate --params "$PARAMS" --out "$OUT/scenarios"
herdflow field optimize "$OUT/scenarios/three-layer-3gap.yaml" --params "$PARAMS" --out "$OUT/fields/three-layer-3gap"
herdflow train --params "$PARAMS" --scenarios "$OUT/scenarios" --fields "$OUT/fields" --out "$OUT/models" \
  --model perturbed --seed 0 --device cuda --no-progress --timings "$OUT/timings"
python - "$OUT" <<'PY'
import json, sys
out = sys.argv[1]
run = json.load(open(f"{out}/timings/train/runs.json"))["runs"]["perturbed/seed-0"]
summary = json.load(open(f"{out}/models/perturbed/seed-0/train.json"))
print(f"device {summary['device']}: {summary['timesteps']} agent steps in {run['wall_s']} s, "
      f"{run['agent_steps_per_s']} agent steps/s (stopped by {summary['stopped_by']})")
print(open(f"{out}/models/perturbed/seed-0/learning_curve.csv").read())
PY
