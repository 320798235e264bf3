# The paper's learner as it is: pure HerdDQN on the paper's frames and reward radii, no
# demonstrations, no labels, one episode at a time, a long run ("millions of agent steps";
# the paper trains about 20 hours on a GPU). Every key here changes params.yaml's (the
# pipeline's state learner); the rest is params.yaml's. --resume continues a run.
#   herdflow train --params experiments/params/paper.yaml --out data/models-paper
extends: ../../params.yaml

env:
  n_sheep: [5, 6]          # paper: 5-6 sheep on the perturbed training maps
  observation:
    kind: frames           # paper: the stacked frames
    lines_from_circle: false  # paper: the lines' inner part is cut
  reward:
    radius_penalty_m: 6.0      # paper: 30 px
    radius_terminate_m: 8.0    # paper: 40 px
    distance_penalty_m: 12.0   # paper: 60 px
    distance_terminate_m: 16.0 # paper: 80 px

train:
  learning_rate: 1.0e-4    # paper: Adam, lr 1e-4
  buffer_size: 25000       # paper: replay memory of 25 000 transitions
  batch_size: 32           # paper
  learning_starts: 1000    # Nature DQN: a random warm-up before the first gradient step
  n_envs: 1                # paper: one episode at a time
  train_freq: 4            # Nature DQN: a gradient step every 4 agent steps
  gradient_steps: 1
  sigma0: 0.5              # Fortunato et al. 2018
  timesteps: 5000000       # ours: "millions of agent steps"; --resume continues it
  checkpoint_every: 10000  # ours
  eval_every: 10000        # ours: a point of the learning curve every 10 000 agent steps
  eval_episodes: 4         # ours
  keep: last               # ours: model.zip is the run's last model
  budget_s: null           # ours: no wall-clock cap
  stop_steps: null         # ours: the run goes to timesteps
  expert: none             # paper: no labels
  expert_roadmap_nodes: null
  torch_threads: null      # ours: torch's default, the machine's cores
  margin_loss_weight: 0.0  # paper: no supervised loss
