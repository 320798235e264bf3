# The paper's own route on one CUDA GPU: HerdDQN on the paper's frames by RL alone (no teacher,
# no demonstrations, no rule labels), 16 episodes batched, for a wall-clock budget. Every key
# here changes params.yaml's; experiments/gpu/frames_rl.sh runs it.
extends: ../../params.yaml

env:
  n_sheep: [5, 6]          # paper: 5-6 sheep on the perturbed training maps
  observation:
    kind: frames           # paper: the stacked frames

train:
  learning_rate: 1.0e-4    # paper: Adam, lr 1e-4
  buffer_size: 100000      # ours: a GPU run fills more than the paper's 25 000
  batch_size: 32           # paper
  gradient_steps: 4        # ours: four gradient steps of 32 per vector step of 16 agent steps (the paper's replay ratio, 1 in 4)
  sigma0: 0.5              # Fortunato et al. 2018
  learning_starts: 1000    # Nature DQN: a random warm-up before the first gradient step
  expert: none             # the paper: no labels
  demos: none              # the paper: no demonstrations
  margin_loss_weight: 0.0  # no supervised term
  eval_every: 50000        # ours: a point of the learning curve every 50 000 agent steps
  eval_episodes: 16        # ours
  keep: last               # ours
  stop_steps: null         # ours: the wall clock stops it
  budget_s: 600            # ours: ten minutes of training
  torch_threads: null      # ours: torch's default (the GPU does the work)
