#!/usr/bin/env bash
# The learner's ablation at equal wall-clock budget (README, "The learned shepherd").
#
# Every row trains with the same `train.budget_s` (wall time of demonstrations, pre-training
# and env steps together), then its model is evaluated on held-out perturbed three-layer
# maps (the evaluate stage's perturbed cells with 7 sheep: map and episode seeds the
# training never used). Rows run one after another on the same machine.
#
#   experiments/run.sh OUT [BUDGET_S] [EPISODES] [ROW ...]
#
# OUT gets one folder per row (params.yaml, models/perturbed/seed-0 the run, the evaluation) and
# ablation.csv / ablation.md (experiments/table.py). ROW picks rows by name (default:
# all, in order); TORCH_THREADS sets each run's torch threads (e.g. 1 to run two rows at
# once on two cores). SEED trains the rows from that training seed into OUT/ROW/seed-SEED
# (several seeds of one row: run it once per seed, e.g. two at a time with xargs -P 2);
# EVAL_SHEEP (default 7) lists the evaluated flock sizes, e.g. "7,8".
set -euo pipefail
out=${1:?usage: run.sh OUT [BUDGET_S] [EPISODES] [ROW ...]}
budget=${2:-600}
episodes=${3:-20}
shift $(( $# < 3 ? $# : 3 ))
wanted=" $* "
here=$(cd "$(dirname "$0")" && pwd)
root=$(cd "$here/.." && pwd)
mkdir -p "$out"
# row name, then its setup (state: params.yaml, the pipeline's learner; frames or paper:
# experiments/params/<setup>.yaml), then overrides (key=value, YAML values; a key of section train, or a dotted path)
rows=(
  "paper|paper|"
  "dqfd|frames|expert=none"
  "dqfd+rule-labels|frames|"
  "dqfd+rule-labels+n-step|frames|n_steps=3"
  "dqfd+rule-labels+curriculum|frames|curriculum_advance_m=80 curriculum_steps=20000"
  "dqfd+rule-labels+curriculum-100k|frames|curriculum_advance_m=80 curriculum_steps=100000"
  "dqfd+rule-labels+goal-curriculum|frames|goal_curriculum_m=10"
  "goal-curriculum-no-demos|frames|demos=none expert=none pretrain_steps=0 learning_starts=1000 goal_curriculum_m=10"
  "dqfd+rule-labels+progress|frames|env.reward.progress_scale=1"
  "progress-no-demos|frames|demos=none expert=none pretrain_steps=0 learning_starts=1000 env.reward.progress_scale=1"
  "dqfd+rule-labels+replay-100k|frames|buffer_size=100000"
  "behaviour-cloning|frames|pretrain_loss=bc expert=none timesteps=0 pretrain_steps=1000000"
  "state+rule-labels|state|"
  "state-no-labels|state|expert=none"
  "state+rule-labels+n-step|state|n_steps=3"
  "state+rule-labels+batch-256|state|batch_size=256 gradient_steps=1"
  "state+rule-labels+sheep-5-8|state|env.n_sheep=[5,8]"
  "state+rule-labels+roadmap-400|state|shepherds.roadmap.nodes=400"
  "state+rule-labels+roadmap-400+weight-5|state|shepherds.roadmap.nodes=400 margin_loss_weight=5"
  "state+rule-labels+roadmap-400+sigma-0.1|state|shepherds.roadmap.nodes=400 sigma0=0.1"
  "state+rule-labels+roadmap-400+weight-5+sigma-0.1|state|shepherds.roadmap.nodes=400 margin_loss_weight=5 sigma0=0.1"
  "state+rule-labels+roadmap-400+weight-20+sigma-0.1|state|shepherds.roadmap.nodes=400 margin_loss_weight=20 sigma0=0.1"
  "state+faster-noisy-step|state|keep=last eval_episodes=8"
  "state+faster-noisy-step+keep-best|state|"
  "state+keep-best+sheep-5-8|state|env.n_sheep=[5,8]"
  "state+keep-best+nearest-5|state|env.observation.nearest_sheep=5"
  # The sixteenth batch ran to step budgets, not to a time: give these a BUDGET_S that never binds (e.g. 100000).
  "state+batch-32x8|state|batch_size=32 gradient_steps=8 stop_steps=840000"
  "state+batch-64x4|state|stop_steps=1040000"
  "state+batch-128x2|state|batch_size=128 gradient_steps=2 stop_steps=1400000"
  # The levers on the labels, over seeds (SEED=0,1,2), to a step budget of 300 000 agent steps (give a BUDGET_S that
  # never binds, e.g. 100000: the rows' steps cost the same, the TD targets are computed for the priorities either way).
  "state-300k|state|stop_steps=300000"
  "state-300k+q-filter|state|stop_steps=300000 label_filter=q_filter"
  "state-300k+label-decay|state|stop_steps=300000 label_decay_start=60000 label_decay_steps=160000 label_weight_final=1"
  "state-300k+labels-only|state|stop_steps=300000 td_loss_weight=0"
)
threads=${TORCH_THREADS:-null}
for row in "${rows[@]}"; do
  name=${row%%|*}
  rest=${row#*|}
  setup=${rest%%|*}
  overrides="${rest#*|} torch_threads=$threads"
  base="$root/params.yaml"
  if [ "$setup" != state ]; then base="$root/experiments/params/$setup.yaml"; fi
  if [ "$wanted" != "  " ] && [[ "$wanted" != *" $name "* ]]; then continue; fi
  dir="$out/$name${SEED:+/seed-$SEED}"
  mkdir -p "$dir"
  git -C "$root" rev-parse --short HEAD > "$dir/commit"  # the row's batch (table.py)
  python "$here/params_for.py" "$base" "$dir/params.yaml" "$budget" "$episodes" $overrides
  herdflow train --params "$dir/params.yaml" --scenarios "$root/data/scenarios" --fields "$root/data/fields" \
    --out "$dir/models" --model perturbed --seed "${SEED:-0}" --overwrite --no-progress  # a re-run row starts afresh
  herdflow evaluate --params "$dir/params.yaml" --out "$dir/eval" --group perturbed --method dqn \
    --models "$dir/models/perturbed" --scenarios "$root/data/scenarios" --fields "$root/data/fields"
done
python "$here/table.py" "$out" || true  # the table of the rows finished so far
