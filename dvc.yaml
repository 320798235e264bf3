# The pipeline: one module per stage in stages/, each called through the `herdflow` CLI (run
# with the venv's bin first on PATH; the Makefile does this). Each stage lists the leaf
# params it really reads, so that it re-runs only for those.
stages:
  scenarios:
    cmd: herdflow scenarios generate --params params.yaml --out data/scenarios
    deps:
      - herdflow/scenario
      - herdflow/geometry.py
      - herdflow/atomic.py
      - herdflow/loader.py
      - stages/scenarios.py
    params:
      - scenarios
      - world
    outs:
      - data/scenarios

  # Optimise the potential field per environment (docs/method.md, the paper's Sec. IV). The
  # unperturbed six-fence three-layer map's parameters serve all its perturbed variants (as
  # the paper). field.optimize.workers is left out: it changes how fast, not what; so are
  # engine and ray, everywhere (docs/cluster.md: `dvc exp run --force -S engine=ray`).
  field:
    foreach:
      - lattice-goal1
      - lattice-goal2
      - lattice-goal3
      - lattice-goal4
      - lattice-goal5
      - pachinko-goal1
      - pachinko-goal2
      - pachinko-goal3
      - three-layer-3gap
    do:
      cmd: herdflow field optimize data/scenarios/${item}.yaml --out data/fields/${item} --params params.yaml --timings data/timings
      deps:
        - data/scenarios/${item}.yaml
        - herdflow/field/potential.py
        - herdflow/field/flow.py
        - herdflow/field/optimize.py
        - herdflow/field/draw.py
        - herdflow/sim
        - herdflow/params.py
        - herdflow/loader.py
        - herdflow/atomic.py
        - herdflow/timings.py
        - herdflow/engine.py
        - stages/field.py
      params:
        - field.potential
        - field.optimize.runs
        - field.optimize.n_sheep
        - field.optimize.seed
        - field.optimize.beta_grid
        - field.optimize.gamma_grid
        - field.optimize.delta_grid
        - field.optimize.weight_time
        - field.optimize.weight_radius
        - field.optimize.radius_norm_m
        - field.optimize.max_steps
        - sim
        - behaviour
      outs:
        - data/fields/${item}/field.npz
        - data/fields/${item}/field.png
        - data/fields/${item}/sweep.csv
      metrics:
        - data/fields/${item}/field.json:
            cache: false
      plots:
        - data/fields/${item}/sweep_beta.csv:
            cache: false
            x: beta
            y: objective
            title: "${item}: step 1, objective over beta (gamma = delta = 0)"
        - data/fields/${item}/sweep_repulsion.csv:
            cache: false
            x: gamma
            y: objective
            template: scatter
            title: "${item}: step 2, objective over gamma (all delta) at beta*"

  # Train the DQN shepherd (HerdDQN: noisy nets, prioritized replay, double Q): every model
  # of train.models (predefined: the lattice and pachinko goal maps, each with its own
  # field; perturbed: the perturbed three-layer family with the domain randomisation of
  # docs/env.md and three-layer-3gap's field), once per seed of train.seeds, train.workers
  # runs side by side (the default: two runs, one per core, each within train.budget_s).
  # Its evaluations' recordings are sampled by train.record_every, not record.every, and go
  # to data/recordings/train/<model>/seed-<n>/ (no stage declares them: their bytes differ
  # on every run, docs/recordings.md).
  train:
    cmd: herdflow train --params params.yaml --scenarios data/scenarios --fields data/fields --out data/models --timings data/timings --recordings data/recordings
    deps:
      - data/scenarios
      - data/fields
      - herdflow/rl
      - herdflow/env
      - herdflow/sim
      - herdflow/field
      - herdflow/scenario
      - herdflow/record
      - herdflow/shepherds
      - herdflow/evaluate/suites.py
      - herdflow/training
      - herdflow/params.py
      - herdflow/loader.py
      - herdflow/atomic.py
      - herdflow/timings.py
      - herdflow/engine.py
      - stages/train.py
    params:
      - train
      - env
      - sim
      - behaviour
      - shepherds
      - world
      - scenarios.lattice_goals
      - scenarios.pachinko_goals
      - scenarios.three_layer_gaps
      - scenarios.perturbation
      - scenarios.geometry
      - scenarios.max_steps
      - field.potential
      - record.train
      - record.trail_steps
      - record.max_episode_views
      - record.arrow_spacing_m
      - record.field_opacity
      - record.sheep_radius_m
      - record.shepherd_radius_m
    outs:  # one folder per model of train.models (each run's folder in it whole)
      - data/models/predefined
      - data/models/perturbed
    metrics:
      - data/models/train.json:
          cache: false
    plots:
      - data/models/learning_curves.csv:
          cache: false
          x: timesteps
          y: success_rate
          template: scatter
          title: "train: success rate on held-out seeds, every model and seed (columns model, seed)"

  # Distil each train stage run (the state observation) into a frames model (the paper's
  # observation: four stacked 84 x 84 pixel-blob frames, its network and noisy layers): the
  # student acts on the frames and fits its teacher's Q-values on the states it reaches
  # (docs/learning.md). Section distill holds its own keys; every train key it leaves out is
  # train's, so the whole train section is a param. Same run folders as the train stage.
  # distill.models is [] by default: the stage then writes empty summaries (the frames
  # models are opt-in, docs/learning.md: dvc exp run -S 'distill.models=[...]' ...).
  distill:
    cmd: herdflow distill --params params.yaml --teachers data/models --scenarios data/scenarios --fields data/fields --out data/models-frames --timings data/timings --recordings data/recordings
    deps:
      - data/scenarios
      - data/fields
      - data/models/predefined
      - data/models/perturbed
      - herdflow/rl
      - herdflow/env
      - herdflow/sim
      - herdflow/field
      - herdflow/scenario
      - herdflow/record
      - herdflow/shepherds
      - herdflow/evaluate/suites.py
      - herdflow/training
      - herdflow/params.py
      - herdflow/loader.py
      - herdflow/atomic.py
      - herdflow/timings.py
      - herdflow/engine.py
      - stages/distill.py
    params:
      - distill
      - train
      - env
      - sim
      - behaviour
      - shepherds
      - world
      - scenarios.lattice_goals
      - scenarios.pachinko_goals
      - scenarios.three_layer_gaps
      - scenarios.perturbation
      - scenarios.geometry
      - scenarios.max_steps
      - field.potential
      - record.train
      - record.trail_steps
      - record.max_episode_views
      - record.arrow_spacing_m
      - record.field_opacity
      - record.sheep_radius_m
      - record.shepherd_radius_m
    outs:  # the whole folder: its models depend on distill.models (train.json, learning_curves.csv in it)
      - data/models-frames

  # The paper's experiments (its Sec. V), one stage per (experiment, method), so
  # `dvc repro evaluate@lattice-complex-rule` re-runs one alone (one cell alone, outside
  # DVC: `herdflow evaluate --cell lattice-goal3-complex-rule`). Experiments and methods
  # come from params eval.experiments / eval.methods. Perturbed maps are generated in the
  # stage from eval.perturbed.map_seed (the scenarios stage's recipe); field-flow reads the
  # field stage's field.json per map family (three-layer-3gap serves every three-layer map).
  # One Rerun recording per cell goes to data/recordings/<experiment>-<method>/<cell>.rrd
  # (none with record.evaluate: false), which no stage declares, as data/timings: a
  # recording's bytes differ on every run, so a re-run leaves dvc.lock as it was.
  evaluate:
    matrix:
      experiment: ${eval.experiments}
      method: ${eval.methods}
    cmd: herdflow evaluate --params params.yaml --out data/eval --group ${item.experiment} --method ${item.method} --timings data/timings --recordings data/recordings
    deps:
      - data/scenarios
      - data/fields
      - herdflow/evaluate
      - herdflow/shepherds
      - herdflow/sim
      - herdflow/field
      - herdflow/scenario
      - herdflow/record
      - herdflow/params.py
      - herdflow/loader.py
      - herdflow/atomic.py
      - herdflow/timings.py
      - herdflow/engine.py
      - stages/evaluate.py
    params:
      - eval.scale
      - eval.seed
      - eval.${item.experiment}
      - sim
      - behaviour
      - shepherds
      - field.potential
      - scenarios.perturbation
      - scenarios.geometry
      - record.every
      - record.evaluate
      - record.trail_steps
      - record.max_episode_views
      - record.arrow_spacing_m
      - record.field_opacity
      - record.sheep_radius_m
      - record.shepherd_radius_m
    outs:
      - data/eval/${item.experiment}-${item.method}/cells
    metrics:
      - data/eval/${item.experiment}-${item.method}/metrics.json:
          cache: false
    plots:
      - data/eval/${item.experiment}-${item.method}/summary.csv:
          cache: false
          x: x_value
          y: success_rate
          title: "${item.experiment}, ${item.method}: success rate (95 % Wilson bounds in ci95_low/ci95_high)"

  # The learned shepherd: its own stage, so it depends on the train stage's models
  # (keep dqn out of eval.methods). One stage per experiment of eval.dqn_models, played by
  # every training run of the model it names (data/models/<model>/seed-<n>/model.zip, the
  # same episodes for each; the outputs carry their mean and each run's result). Its
  # observation's field line uses the field stage's field.json of each map family, as
  # field-flow does.
  evaluate-dqn:
    foreach: ${eval.dqn_models}
    do:
      cmd: herdflow evaluate --params params.yaml --out data/eval --group ${key} --method dqn --timings data/timings --recordings data/recordings --models data/models/${item}
      deps:
        - data/scenarios
        - data/fields
        - data/models/${item}
        - herdflow/evaluate
        - herdflow/shepherds
        - herdflow/rl
        - herdflow/env
        - herdflow/sim
        - herdflow/field
        - herdflow/scenario
        - herdflow/record
        - herdflow/params.py
        - herdflow/loader.py
        - herdflow/atomic.py
        - herdflow/timings.py
        - herdflow/engine.py
        - stages/evaluate.py
        - stages/models.py
      params:
        - eval.scale
        - eval.seed
        - eval.${key}
        - sim
        - behaviour
        - shepherds
        - env
        - world
        - field.potential
        - scenarios.perturbation
        - scenarios.geometry
        - record.every
        - record.evaluate
        - record.trail_steps
        - record.max_episode_views
        - record.arrow_spacing_m
        - record.field_opacity
        - record.sheep_radius_m
        - record.shepherd_radius_m
      outs:
        - data/eval/${key}-dqn/cells
      metrics:
        - data/eval/${key}-dqn/metrics.json:
            cache: false
      plots:
        - data/eval/${key}-dqn/summary.csv:
            cache: false
            x: x_value
            y: success_rate
            title: "${key}, dqn: success rate (95 % Wilson bounds in ci95_low/ci95_high)"

  # The distilled frames models on the same episodes as the state models and the rules
  # (method dqn-frames: the paper's observation), one stage per experiment of
  # distill.experiments ([] by default), each with the frames runs of the model
  # eval.dqn_models names for it (data/models-frames/<model>/seed-<n>/model.zip).
  evaluate-dqn-frames:
    foreach: ${distill.experiments}
    do:
      cmd: herdflow evaluate --params params.yaml --out data/eval --group ${item} --method dqn-frames --timings data/timings --recordings data/recordings
      deps:
        - data/scenarios
        - data/fields
        - data/models-frames
        - herdflow/evaluate
        - herdflow/shepherds
        - herdflow/rl
        - herdflow/env
        - herdflow/sim
        - herdflow/field
        - herdflow/scenario
        - herdflow/record
        - herdflow/params.py
        - herdflow/loader.py
        - herdflow/atomic.py
        - herdflow/timings.py
        - herdflow/engine.py
        - stages/evaluate.py
        - stages/models.py
      params:
        - eval.scale
        - eval.dqn_models
        - eval.seed
        - eval.${item}
        - sim
        - behaviour
        - shepherds
        - env
        - world
        - field.potential
        - scenarios.perturbation
        - scenarios.geometry
        - record.every
        - record.evaluate
        - record.trail_steps
        - record.max_episode_views
        - record.arrow_spacing_m
        - record.field_opacity
        - record.sheep_radius_m
        - record.shepherd_radius_m
      outs:
        - data/eval/${item}-dqn-frames/cells
      metrics:
        - data/eval/${item}-dqn-frames/metrics.json:
            cache: false
      plots:
        - data/eval/${item}-dqn-frames/summary.csv:
            cache: false
            x: x_value
            y: success_rate
            title: "${item}, dqn-frames: success rate (95 % Wilson bounds in ci95_low/ci95_high)"

  # Figures mirroring the paper's Figs. 5-10 and report.md (our numbers beside the
  # paper's, the parameters used, how to re-run a cell), from every evaluate cell; its
  # viewer pictures from the recordings in data/recordings.
  report:
    cmd: herdflow report --eval data/eval --out data/report --params params.yaml --model-dir data/models --model-dir data/models-frames --ablation docs/ablation.csv --timings data/timings --recordings data/recordings
    deps:
      - data/eval
      - data/models/train.json
      - data/models/learning_curves.csv
      - data/models-frames
      - docs/ablation.csv
      - herdflow/evaluate/report.py
      - herdflow/evaluate/markdown.py
      - herdflow/record/viewer.py
      - herdflow/atomic.py
      - herdflow/timings.py
      - stages/report.py
      - stages/models.py
    params:
      - report
    outs:
      - data/report

# The learning curves of the train stage against agent steps: the return (`dvc plots show`),
# every model and seed. Their wall times are in data/timings/train/learning_curves.csv, which
# no stage declares (outputs hold no wall clock, so a re-run leaves dvc.lock as it was):
# `dvc plots show data/timings/train/learning_curves.csv -x wall_s -y success_rate`.
plots:
  - train-return-vs-steps:
      x: timesteps
      y:
        data/models/learning_curves.csv: mean_reward
      template: scatter
      title: "train: mean return on held-out seeds, against agent steps"
