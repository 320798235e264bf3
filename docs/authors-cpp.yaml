# The authors' C++ simulator (jmlien/shepherding), simple shepherd, 7 sheep, 10 runs of
# 6000 steps one at a time on one core, measured 2026-12-16 by experiments/authors-cpp/side_by_side.sh
maps:
  lattice-goal5: {env_steps_per_s: 9986}
  pachinko-goal1: {env_steps_per_s: 1163}
