# The learner's ablation rows (experiments/sweep.py runs every row x seed as one trial).
#
# Each row: its name, its setup (state: params.yaml, the pipeline's learner; frames or paper:
# experiments/params/<setup>.yaml) and its overrides (a key of section train, or a dotted path
# from the top: env.reward.progress_scale). Every trial of a sweep gets the same wall-clock
# budget (--budget-s) and the same held-out evaluation.
rows:
  - {name: paper, setup: paper}
  - {name: dqfd, setup: frames, overrides: {expert: none}}
  - {name: dqfd+rule-labels, setup: frames}
  - {name: dqfd+rule-labels+n-step, setup: frames, overrides: {n_steps: 3}}
  - {name: dqfd+rule-labels+curriculum, setup: frames, overrides: {curriculum_advance_m: 80, curriculum_steps: 20000}}
  - {name: dqfd+rule-labels+curriculum-100k, setup: frames, overrides: {curriculum_advance_m: 80, curriculum_steps: 100000}}
  - {name: dqfd+rule-labels+goal-curriculum, setup: frames, overrides: {goal_curriculum_m: 10}}
  - {name: goal-curriculum-no-demos, setup: frames, overrides: {demos: none, expert: none, pretrain_steps: 0, learning_starts: 1000, goal_curriculum_m: 10}}
  - {name: dqfd+rule-labels+progress, setup: frames, overrides: {env.reward.progress_scale: 1}}
  - {name: progress-no-demos, setup: frames, overrides: {demos: none, expert: none, pretrain_steps: 0, learning_starts: 1000, env.reward.progress_scale: 1}}
  - {name: dqfd+rule-labels+replay-100k, setup: frames, overrides: {buffer_size: 100000}}
  - {name: behaviour-cloning, setup: frames, overrides: {pretrain_loss: bc, expert: none, timesteps: 0, pretrain_steps: 1000000}}
  - {name: state+rule-labels, setup: state}
  - {name: state-no-labels, setup: state, overrides: {expert: none}}
  - {name: state+rule-labels+n-step, setup: state, overrides: {n_steps: 3}}
  - {name: state+rule-labels+batch-256, setup: state, overrides: {batch_size: 256, gradient_steps: 1}}
  - {name: state+rule-labels+sheep-5-8, setup: state, overrides: {env.n_sheep: [5,8]}}
  - {name: state+rule-labels+roadmap-400, setup: state, overrides: {shepherds.roadmap.nodes: 400}}
  - {name: state+rule-labels+roadmap-400+weight-5, setup: state, overrides: {shepherds.roadmap.nodes: 400, margin_loss_weight: 5}}
  - {name: state+rule-labels+roadmap-400+sigma-0.1, setup: state, overrides: {shepherds.roadmap.nodes: 400, sigma0: 0.1}}
  - {name: state+rule-labels+roadmap-400+weight-5+sigma-0.1, setup: state, overrides: {shepherds.roadmap.nodes: 400, margin_loss_weight: 5, sigma0: 0.1}}
  - {name: state+rule-labels+roadmap-400+weight-20+sigma-0.1, setup: state, overrides: {shepherds.roadmap.nodes: 400, margin_loss_weight: 20, sigma0: 0.1}}
  - {name: state+faster-noisy-step, setup: state, overrides: {keep: last, eval_episodes: 8}}
  - {name: state+faster-noisy-step+keep-best, setup: state}
  - {name: state+keep-best+sheep-5-8, setup: state, overrides: {env.n_sheep: [5,8]}}
  - {name: state+keep-best+nearest-5, setup: state, overrides: {env.observation.nearest_sheep: 5}}
  # The sixteenth batch ran to step budgets, not to a time: give these a --budget-s that never binds (e.g. 100000).
  - {name: state+batch-32x8, setup: state, overrides: {batch_size: 32, gradient_steps: 8, stop_steps: 840000}}
  - {name: state+batch-64x4, setup: state, overrides: {stop_steps: 1040000}}
  - {name: state+batch-128x2, setup: state, overrides: {batch_size: 128, gradient_steps: 2, stop_steps: 1400000}}
  # The levers on the labels, over seeds (--seeds 0,1,2), to a step budget of 300 000 agent steps (a --budget-s
  # that never binds, e.g. 100000: the rows' steps cost the same).
  - {name: state-300k, setup: state, overrides: {stop_steps: 300000}}
  - {name: state-300k+q-filter, setup: state, overrides: {stop_steps: 300000, label_filter: q_filter}}
  - {name: state-300k+label-decay, setup: state, overrides: {stop_steps: 300000, label_decay_start: 60000, label_decay_steps: 160000, label_weight_final: 1}}
  - {name: state-300k+labels-only, setup: state, overrides: {stop_steps: 300000, td_loss_weight: 0}}
