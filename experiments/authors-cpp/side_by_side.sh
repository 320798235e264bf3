#!/bin/bash
# The rollout benchmark beside the authors' C++ simulator, in one run on one machine.
#
#   SHEPHERDING=/path/to/built/shepherding AUTHORS_EXAMPLES=/path/to/shepherding/simulator/examples \
#       experiments/authors-cpp/side_by_side.sh OUT_DIR [SEEDS]
#
# 1. converts herdflow's lattice goal 5 into the authors' format and times the authors'
#    simple shepherd on it, SEEDS runs (default 10) of 6000 steps, one at a time on core 0;
# 2. times their own pachinko.sh the same way, with 7 sheep instead of its 6;
# 3. writes OUT_DIR/authors-cpp.yaml and runs `herdflow bench --only rollout --authors` with it.
# Nothing of the authors' repository is copied into herdflow: it is fetched and built apart
# (see docs/benchmarks.md).
set -euo pipefail
OUT=$(realpath -m "$1"); SEEDS=${2:-10}
HERE=$(cd "$(dirname "$0")" && pwd); REPO=$(cd "$HERE/../.." && pwd)
: "${SHEPHERDING:?set SHEPHERDING to the built authors' binary}"
: "${AUTHORS_EXAMPLES:?set AUTHORS_EXAMPLES to the authors' simulator/examples folder}"
mkdir -p "$OUT/run/env/objs"
cp "$AUTHORS_EXAMPLES"/env/objs/robot2.g "$AUTHORS_EXAMPLES"/env/objs/stone1_S.obj "$OUT/run/env/objs/"
python -c "from herdflow.scenario.layouts import lattice; from herdflow.scenario import save_scenario; save_scenario(lattice(5), '$OUT/lattice-goal5.yaml')"
# The shepherd starts where the side-by-side calibration runs started it (docs/calibration.md).
python "$HERE/to_authors_env.py" "$OUT/lattice-goal5.yaml" "$OUT/run/env/lattice5.sh" "$OUT/run/env/objs/lattice5.obj" \
  env/objs/lattice5.obj --shepherd 21.422259 1.507183
sed 's/^size  = 6$/size  = 7/' "$AUTHORS_EXAMPLES/env/pachinko.sh" > "$AUTHORS_EXAMPLES/env/pachinko-7sheep.sh"
lattice=$("$HERE/time_runs.sh" "$OUT/run" env/lattice5.sh "$SEEDS" | tee "$OUT/authors-lattice-goal5.txt" | tail -1 | awk '{print $2}')
pachinko=$("$HERE/time_runs.sh" "$AUTHORS_EXAMPLES" env/pachinko-7sheep.sh "$SEEDS" | tee "$OUT/authors-pachinko-goal1.txt" | tail -1 | awk '{print $2}')
cat > "$OUT/authors-cpp.yaml" <<YAML
# The authors' C++ simulator (jmlien/shepherding), simple shepherd, 7 sheep, $SEEDS runs of
# 6000 steps one at a time on one core, measured $(date -u +%Y-%m-%d) by experiments/authors-cpp/side_by_side.sh
maps:
  lattice-goal5: {env_steps_per_s: $lattice}
  pachinko-goal1: {env_steps_per_s: $pachinko}
YAML
cd "$REPO" && herdflow bench --only rollout --authors "$OUT/authors-cpp.yaml" --json "$OUT/bench-rollout.json"
