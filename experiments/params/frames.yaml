# The frames recipe: HerdDQN on the paper's observation (four stacked 84 x 84 pixel-blob frames)
# with the complex rule's demonstrations in the replay (DQfD) and its labels on the learner's
# own states. Every key here changes params.yaml's (the pipeline's state learner); the rest is
# params.yaml's. On this 2-core CPU it wins no episode within its budget (docs/learning.md).
#   herdflow train --params experiments/params/frames.yaml --out data/models-frames
extends: ../../params.yaml

env:
  n_sheep: [5, 6]          # paper: 5-6 sheep on the perturbed training maps
  observation:
    kind: frames           # paper: the stacked frames

train:
  learning_rate: 1.0e-4    # paper: Adam, lr 1e-4
  buffer_size: 25000       # paper: replay memory of 25 000 transitions
  batch_size: 32           # paper
  gradient_steps: 2        # ours: two per vector step, one gradient step of 32 per 8 agent steps (the replay ratio)
  sigma0: 0.5              # ours (Fortunato et al. 2018): noisy-layer sigma0
  eval_every: 20000        # ours: a point of the learning curve every 20 000 agent steps
  eval_episodes: 8         # ours
  keep: last               # ours: model.zip is the run's last model
  budget_s: 900            # ours: the run stops at this wall-clock cap, seconds
  stop_steps: null         # ours: no step budget (the wall clock stops it, so the model depends on the machine)
  demos: complex-rule      # ours: 240 successful complex-rule episodes kept in the replay (~200 000 transitions, 1.4 GB)
  expert_roadmap_nodes: null  # ours: the labelling rule's roadmap is shepherds.roadmap.nodes (80)
  pretrain_steps: 3000     # ours: gradient steps on the demonstrations alone before the first env step
  torch_threads: null      # ours: torch's default, the machine's cores (the Nature CNN's step uses them)
  margin_loss_weight: 1.0  # DQfD: lambda of the supervised loss
