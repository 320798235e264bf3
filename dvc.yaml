# The pipeline (DESIGN §11). Every stage's cmd calls the `herdflow` CLI; run with the
# venv's bin first on PATH (the Makefile does this). Later issues append stages below.
stages:
  scenarios:
    cmd: herdflow scenarios generate --params params.yaml --out data/scenarios
    deps:
      - herdflow/scenario
      - herdflow/geometry.py
      - herdflow/commands/scenario.py
    params:
      - scenarios
      - world
    outs:
      - data/scenarios

  # Issue 3: optimise the potential field per environment (DESIGN §4). The unperturbed
  # six-fence three-layer map's parameters serve all its perturbed variants (as the paper).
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
      cmd: herdflow field optimize data/scenarios/${item}.yaml --out data/fields/${item} --params params.yaml
      deps:
        - data/scenarios/${item}.yaml
        - herdflow/field/potential.py
        - herdflow/field/flow.py
        - herdflow/field/optimize.py
        - herdflow/field/draw.py
        - herdflow/sim
        - herdflow/commands/field.py
      params:
        - field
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

  # Issue 6: train the DQN shepherd (HerdDQN: noisy nets, prioritized replay, double Q) on
  # the perturbed three-layer family with the domain randomisation of DESIGN §5, using the
  # six-fence three-layer map's optimised field. ~15 min on 2 cores at the default budget.
  train:
    cmd: herdflow train --params params.yaml --field data/fields/three-layer-3gap/field.json --out data/models/dqn
    deps:
      - data/fields/three-layer-3gap/field.json
      - herdflow/rl
      - herdflow/env
      - herdflow/sim
      - herdflow/field
      - herdflow/scenario
      - herdflow/record
      - herdflow/commands/train.py
    params:
      - train
      - env
      - sim
      - behaviour
      - scenarios
      - field
      - world
      - record
    outs:
      - data/models/dqn/model.zip
      - data/models/dqn/checkpoints
      - data/models/dqn/logs
      - data/models/dqn/eval
      - data/models/dqn/monitor.csv
    metrics:
      - data/models/dqn/train.json:
          cache: false
    plots:
      - data/models/dqn/learning_curve.csv:
          cache: false
          x: timesteps
          y: success_rate
          title: "train: success rate on held-out seeds (perturbed three-layer maps)"

  # Issue 7: the paper's experiments (DESIGN §8), one stage per (experiment, method), so
  # `dvc repro evaluate@lattice-complex-rule` re-runs one alone (one cell alone, outside
  # DVC: `herdflow evaluate --cell lattice-goal3-complex-rule`). Experiments and methods
  # come from params eval.experiments / eval.methods. Perturbed maps are generated in the
  # stage from eval.perturbed.map_seed (the scenarios stage's recipe); field-flow reads the
  # field stage's field.json per map family (three-layer-3gap serves every three-layer map).
  evaluate:
    matrix:
      experiment: ${eval.experiments}
      method: ${eval.methods}
    cmd: herdflow evaluate --params params.yaml --out data/eval --group ${item.experiment} --method ${item.method}
    deps:
      - data/scenarios
      - data/fields
      - herdflow/evaluate
      - herdflow/shepherds
      - herdflow/sim
      - herdflow/field
      - herdflow/scenario
      - herdflow/commands/evaluate.py
      - herdflow/commands/rollout.py
      - herdflow/record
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
      - record
    outs:
      - data/eval/${item.experiment}-${item.method}/cells
      # One Rerun recording per cell (issue 8; empty with record.evaluate: false).
      - data/eval/${item.experiment}-${item.method}/recordings
    metrics:
      - data/eval/${item.experiment}-${item.method}/metrics.json:
          cache: false
    plots:
      - data/eval/${item.experiment}-${item.method}/summary.csv:
          cache: false
          x: x_value
          y: success_rate
          title: "${item.experiment}, ${item.method}: success rate (95 % Wilson bounds in ci95_low/ci95_high)"

  # The learned shepherd (issue 6): its own stage, so it depends on the train stage's model
  # (keep dqn out of eval.methods). Its observation's field line uses the field stage's
  # field.json of each map family, as field-flow does (the model trained on three-layer-3gap's).
  evaluate-dqn:
    foreach: ${eval.experiments}
    do:
      cmd: herdflow evaluate --params params.yaml --out data/eval --group ${item} --method dqn --model data/models/dqn/model.zip
      deps:
        - data/scenarios
        - data/fields
        - data/models/dqn/model.zip
        - herdflow/evaluate
        - herdflow/shepherds
        - herdflow/rl
        - herdflow/env
        - herdflow/sim
        - herdflow/field
        - herdflow/scenario
        - herdflow/commands/evaluate.py
        - herdflow/commands/rollout.py
        - herdflow/record
      params:
        - eval.scale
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
        - record
      outs:
        - data/eval/${item}-dqn/cells
        - data/eval/${item}-dqn/recordings
      metrics:
        - data/eval/${item}-dqn/metrics.json:
            cache: false
      plots:
        - data/eval/${item}-dqn/summary.csv:
            cache: false
            x: x_value
            y: success_rate
            title: "${item}, dqn: success rate (95 % Wilson bounds in ci95_low/ci95_high)"

  # Issue 7: figures mirroring the paper's Figs. 5-10 and report.md (our numbers beside the
  # paper's, the parameters used, how to re-run a cell), from every evaluate cell.
  report:
    cmd: herdflow report --eval data/eval --out data/report --params params.yaml --model-dir data/models/dqn --ablation docs/ablation.csv
    deps:
      - data/eval
      - data/models/dqn/train.json
      - data/models/dqn/learning_curve.csv
      - docs/ablation.csv
      - herdflow/evaluate/report.py
      - herdflow/commands/report.py
      - herdflow/commands/view.py
    params:
      - report
    outs:
      - data/report

# The learning curve of the train stage from the other sides: return against agent steps,
# and success and return against wall time (`dvc plots show`).
plots:
  - train-return-vs-steps:
      x: timesteps
      y:
        data/models/dqn/learning_curve.csv: mean_reward
      title: "train: mean return on held-out seeds, against agent steps"
  - train-success-vs-wall:
      x: wall_s
      y:
        data/models/dqn/learning_curve.csv: success_rate
      title: "train: success rate on held-out seeds, against wall time (s)"
  - train-return-vs-wall:
      x: wall_s
      y:
        data/models/dqn/learning_curve.csv: mean_reward
      title: "train: mean return on held-out seeds, against wall time (s)"
