#!/bin/bash
# Time the authors' simulator, one episode at a time, on one core.
#
#   experiments/authors-cpp/time_runs.sh WORKDIR ENV_SH SEEDS
#
# WORKDIR is where the simulator is run from (env paths in ENV_SH are relative to it);
# the built binary is $SHEPHERDING (default: shepherding on the PATH). Prints one line per
# seed (seed, seconds, steps, whether it failed) and the env-steps per second of them all.
set -euo pipefail
BIN=${SHEPHERDING:-shepherding}
cd "$1"
total_steps=0
total_s=0
for seed in $(seq 0 $(( $3 - 1 ))); do
  rm -f .rmap-* env/.rmap-*          # a roadmap per run, as herdflow builds one per episode
  start=$(date +%s.%N)
  out=$(taskset -c 0 "$BIN" "$2" -g -seed "$seed" -budget 6000 2>&1)
  end=$(date +%s.%N)
  steps=$(echo "$out" | grep "Total Time" | tail -1 | awk '{print $3}')
  seconds=$(echo "$end - $start" | bc)
  failed=$(echo "$out" | grep -c "Failed" || true)
  echo "$seed $seconds $steps failed=$failed"
  total_steps=$(( total_steps + steps ))
  total_s=$(echo "$total_s + $seconds" | bc)
done
echo "env-steps/s $(echo "$total_steps / $total_s" | bc)  ($total_steps steps in $total_s s)"
