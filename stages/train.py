"""Stage ``train`` (``herdflow train``): HerdDQN, one run per model and seed (docs/method.md).

``herdflow train`` trains every model of ``train.models`` once per seed of ``train.seeds``
(:mod:`stages.train_fanout`: each run in ``OUT/<model>/seed-<seed>/``, ``train.workers``
side by side). :func:`train` is one whole run: the environment of its model (by default the
domain randomisation of docs/env.md: a new perturbed three-layer map every episode,
``env.n_sheep`` sheep, behaviour coefficients drawn per episode), HerdDQN with the ``train``
section's hyper-parameters, and the outputs of one run directory::

    DIR/run.json                  the run's id (:mod:`herdflow.rl.runs`), written before training: one run a folder
    DIR/model.zip                 the run's model: the last (``keep: last``) or the best evaluated (``keep: best``)
    DIR/best_model.zip            the model of the best evaluation so far (success rate, then mean return)
    DIR/checkpoints/herd_dqn_<run id>_<steps>_steps.zip  periodic checkpoints and the run's last model
                                  (``--resume`` continues from the last of the folder's own run)
    DIR/logs/progress.csv         SB3's training log, less its wall-clock columns (time/fps, time/time_elapsed)
    DIR/monitor.csv               one row per training episode (SB3's VecMonitor, less its wall clock)
    DIR/learning_curve.csv        periodic evaluation on held-out seeds (``dvc plots``): every
                                  evaluation plays the same episodes, so its points compare
    DIR/eval/evaluations.npz      the same evaluations, per episode (SB3's EvalCallback)
    DIR/eval/recordings/eval-<steps>.rrd  each evaluation's episodes as one Rerun recording
                                  (``record`` section, sampled every ``train.record_every``
                                  steps; none with ``record.train: false``; in a folder of
                                  their own with ``recordings``)
    DIR/train.json                the run's summary (``dvc metrics``)

The same run (params, seed, steps, maps) writes the same bytes into DIR; its wall-clock
figures go to a folder of their own, ``timings`` (:mod:`stages.timings`)::

    TIMINGS/timings.json          the run's wall time, its agent steps per second and when it started
    TIMINGS/learning_curve.csv    the wall time of each row of the learning curve
    TIMINGS/tensorboard/          SB3's TensorBoard files, when TensorBoard is installed

A run that ``budget_s`` stops depends on the machine's speed, so it is the same run only
when it gets as far again. A recording's bytes differ on every run (:mod:`stages.recordings`):
``recordings`` puts them in a folder apart from DIR, where a fresh run first removes the
``eval-*.rrd`` an earlier run left.

A fresh run refuses a folder that holds another run's files (``--overwrite`` removes them
first); ``--resume`` continues the folder's own run, and its logs (``monitor.csv``,
``logs/progress.csv``, ``learning_curve.csv``, ``eval/evaluations.npz``) go on after the
earlier rows. SIGINT (Ctrl-C) or SIGTERM stops a run at its next agent step with a
checkpoint, ``model.zip`` and ``train.json`` (``stopped_by: interrupt``); exit 130 / 143.

Before the first env step a run may learn from **demonstrations** (``train.demos``): a
rule shepherd plays ``demo_episodes`` episodes of the same training environment
(:mod:`herdflow.rl.demos`), they stay in the prioritized replay for the whole run
(:class:`~herdflow.rl.buffers.DemoPrioritizedReplayBuffer`, DQfD), and ``pretrain_steps``
gradient steps learn from them alone: with ``pretrain_loss: dqfd`` the TD loss plus the
large-margin loss, with ``pretrain_loss: bc`` cross-entropy only (behaviour cloning, the
baseline; ``timesteps: 0`` then stops there). ``budget_s`` caps the run's wall time
(demonstrations, pre-training and env steps together), so runs can be compared at equal
wall-clock budget.
``curriculum_advance_m`` > 0 starts the training episodes with the flock part of the way
to the goal, less and less over ``curriculum_steps`` agent steps (:mod:`herdflow.rl.curriculum`);
``goal_curriculum_m`` > 0 instead starts them near the goal's edge and farther back as the
learner wins there (a reverse curriculum).

The replay buffer is not checkpointed (0.7 GB); a resumed run refills it for
``learning_starts`` steps before updating again.
"""

from __future__ import annotations

import csv
import datetime
import hashlib
import json
import shutil
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import typer

from herdflow.atomic import atomic_file, atomic_path
from herdflow.errors import HerdflowError, ParamsError
from herdflow.params import dataclass_from_section, read_params
from herdflow.ranges import RangeChecked, at_least, between, non_negative, positive
from herdflow.rl.config import (
    POLICY_FOR_OBSERVATION,
    SECTION,
    STAGE_KEYS,
    learner_params_from,
)

# CHECKPOINT_PREFIX stays importable from here, as before the run folder had a module of its own.
from herdflow.rl.runs import (  # noqa: F401
    CHECKPOINT_PREFIX,
    CHECKPOINTS,
    RUN_ID_ATTRIBUTE,
    StopSignals,
    begin_run,
    last_checkpoint,
    plan_run,
    read_run_record,
    run_id_for,
)
from stages.recordings import TRAIN_FOLDER, recordings_option
from stages.timings import timings_option

if TYPE_CHECKING:
    from herdflow.rl.dqn import HerdDQN
    from stages.train_fanout import TrainingMaps

# Evaluation episodes use seeds this far from the training seed: never seen in training.
HELD_OUT_SEED_OFFSET = 1_000_000
# Rule episodes played together while collecting demonstrations (one batched simulator).
DEMO_ENVS = 16
PRETRAIN_LOSSES = ("dqfd", "bc")
KEEP_CHOICES = ("last", "best")
BEST_MODEL = "best_model.zip"
# The run's SB3 pieces, defined in herdflow.rl.callbacks and still importable from here
# (on first use: they import stable-baselines3, which this module defers).
_FROM_CALLBACKS = (
    "CURVE_FIELDS",
    "BestModelCallback",
    "HeldOutEvalCallback",
    "LearningCurveCallback",
    "RecordEvaluationCallback",
    "StepBudget",
    "WallClockBudget",
    "best_row",
)
# Gradient steps between wall-clock budget (and stop request) checks during pre-training.
PRETRAIN_CHUNK = 250
# The run's wall-clock figures, in its timings folder.
RUN_TIMINGS = "timings.json"


@dataclass(frozen=True)
class TrainStageParams(RangeChecked):
    """The run's budget and bookkeeping (section ``train``; the learner's keys are in
    :class:`herdflow.rl.config.LearnerParams`).

    :param timesteps: agent steps of training, all environments together
    :param seed: the run's seed: the networks, the replay sampling and the training episodes.
        ``herdflow train`` fills it in from ``train.seeds`` (one run per seed,
        :mod:`stages.train_fanout`), so params.yaml does not set it
    :param n_envs: training episodes stepped together (one batched simulator)
    :param checkpoint_every: agent steps between checkpoints
    :param eval_every: agent steps between evaluations on held-out seeds
    :param eval_episodes: episodes per evaluation (stepped together; every evaluation plays
        the same held-out episodes)
    :param keep: which model ``model.zip`` is: ``last`` (the run's last) or ``best`` (the
        best evaluation's, by success rate and then mean return; the last model is
        evaluated too). Either way ``best_model.zip`` holds the best one
    :param max_steps: episode limit in simulation steps (None: each map's own, 11 000 on
        the three-layer maps)
    :param budget_s: wall-clock cap of the whole run, seconds (None: none)
    :param stop_steps: agent steps after which the run stops (None: at ``timesteps``). The
        schedules (β) still run over ``timesteps``, so a run stopped here is the first
        ``stop_steps`` steps of the full run, step for step, on any machine that gets there
        within ``budget_s``
    :param demos: demonstrations: ``none``, a rule method (``complex-rule``,
        ``simple-rule``, ``strombom``) that plays them now, or a ``.npz`` file written by
        :func:`herdflow.rl.demos.save`
    :param expert: ``none``, or a rule that labels every transition the learner makes with
        its own action (:class:`~herdflow.rl.demos.RuleLabels`; the large-margin loss then
        applies to those transitions too)
    :param expert_roadmap_nodes: roadmap nodes of that labelling rule (None: ``shepherds.roadmap.nodes``,
        the rules' own). More nodes give steadier labels; the evaluated rules keep theirs
    :param demo_episodes: successful rule episodes to keep
    :param demo_seed: seed of the demonstration episodes (apart from the training and the
        held-out seeds)
    :param pretrain_steps: gradient steps on the demonstrations alone before the first env step
    :param pretrain_loss: ``dqfd`` (TD + large margin) or ``bc`` (cross-entropy)
    :param torch_threads: torch's intra-op threads (None: torch's default)
    :param record_every: simulation steps between two samples of the evaluations'
        recordings (the train stage's own, so that ``record.every`` of the evaluation's
        recordings does not re-run the training)
    :param curriculum_advance_m: the curriculum's largest head start at the first agent
        step: training episodes start with the flock up to that many metres along the
        field toward the goal (:mod:`herdflow.rl.curriculum`; 0: none, every episode the
        full task)
    :param curriculum_steps: agent steps over which the largest head start falls to 0
    :param goal_curriculum_m: a reverse curriculum's first reach instead (0: none): training
        episodes start up to that many metres back from the goal's edge along the field,
        farther as the learner wins (:class:`herdflow.rl.curriculum.GoalEdgeCurriculum`)
    :param goal_curriculum_grow_m: metres the reach grows at each promotion
    :param goal_curriculum_promote_at: the training episodes' success rate that promotes
    :param goal_curriculum_window: finished training episodes judged together
    :param goal_curriculum_steps_per_m: a curriculum episode's step limit per metre of its
        start's distance from the goal's edge
    """

    timesteps: int = non_negative(2_000_000, "0: pre-training only")
    seed: int = non_negative(0)
    n_envs: int = at_least(1, 16)
    checkpoint_every: int = at_least(1, 20_000)
    eval_every: int = at_least(1, 20_000)
    eval_episodes: int = at_least(1, 8)
    keep: str = "last"
    max_steps: int | None = at_least(1, None, "or null: each map's own")
    budget_s: float | None = positive(900.0, "or null: none")
    stop_steps: int | None = at_least(1, None, "or null: at timesteps")
    demos: str = "complex-rule"
    expert: str = "complex-rule"
    expert_roadmap_nodes: int | None = at_least(1, None, "or null: shepherds.roadmap.nodes")
    demo_episodes: int = at_least(1, 240)
    demo_seed: int = non_negative(2_000_000)
    pretrain_steps: int = non_negative(3_000, "0: none")
    pretrain_loss: str = "dqfd"
    torch_threads: int | None = at_least(1, None, "or null: torch's default")
    record_every: int = at_least(1, 5)
    curriculum_advance_m: float = non_negative(0.0, "0: off")
    curriculum_steps: int = at_least(1, 100_000)
    goal_curriculum_m: float = non_negative(0.0, "0: off")
    goal_curriculum_grow_m: float = positive(10.0)
    goal_curriculum_promote_at: float = between(0.0, 1.0, 0.5, low_open=True, note="a success rate")
    goal_curriculum_window: int = at_least(1, 32)
    goal_curriculum_steps_per_m: float = positive(100.0)

    @property
    def uses_demos(self) -> bool:
        """Whether the run has demonstrations (``demos`` is not ``none``)."""
        return self.demos not in ("none", "", None)

    @property
    def uses_expert(self) -> bool:
        """Whether a rule labels the learner's transitions (``expert`` is not ``none``)."""
        return self.expert != "none"


def rule_shepherd(method: str, params: dict, source: str, roadmap_nodes: int | None = None):
    """The rule shepherd ``method`` with the ``shepherds`` section's constants: the demonstrator
    and the labeller of the train stage, and of the experiments that play or label as it does.

    :param method: a rule method (``simple-rule``, ``complex-rule``, ...)
    :param params: the whole params mapping (its ``shepherds`` section is read)
    :param source: the params file's name, for the errors
    :param roadmap_nodes: the rule's roadmap size instead of ``shepherds.roadmap.nodes``
    :return: the shepherd, as :func:`herdflow.shepherds.make_shepherd` builds it
    """
    from herdflow.shepherds import ShepherdsParams, make_shepherd

    constants = dataclass_from_section(ShepherdsParams, params.get("shepherds"), source, "shepherds")
    if roadmap_nodes is not None:
        constants = replace(constants, roadmap=replace(constants.roadmap, nodes=int(roadmap_nodes)))
    return make_shepherd(method, constants)


def stage_params_from(params: dict, source: str = "params.yaml") -> TrainStageParams:
    """The stage part of section ``train``."""
    data = {k: v for k, v in (params.get(SECTION) or {}).items() if k in STAGE_KEYS}
    stage = dataclass_from_section(TrainStageParams, data, source, SECTION)
    if stage.pretrain_loss not in PRETRAIN_LOSSES:
        raise ParamsError(
            source,
            f"{SECTION}.pretrain_loss",
            f"expected one of {', '.join(PRETRAIN_LOSSES)}, got {stage.pretrain_loss!r}",
        )
    from herdflow.shepherds import RULE_METHODS

    if stage.keep not in KEEP_CHOICES:
        raise ParamsError(source, f"{SECTION}.keep", f"expected one of {', '.join(KEEP_CHOICES)}, got {stage.keep!r}")
    if stage.expert not in ("none", *RULE_METHODS):
        raise ParamsError(
            source, f"{SECTION}.expert", f"expected none or a rule ({', '.join(RULE_METHODS)}), got {stage.expert!r}"
        )
    if stage.goal_curriculum_m > 0 and stage.curriculum_advance_m > 0:
        raise ParamsError(
            source,
            f"{SECTION}.goal_curriculum_m",
            "one curriculum at a time: curriculum_advance_m is also > 0 (set one of them to 0)",
        )
    return stage


def check_demos_source(stage: TrainStageParams, source: str = "params.yaml") -> None:
    """Refuse, before anything is written, a ``demos`` that is neither a rule nor an existing ``.npz``.

    :raises HerdflowError: naming the params file and the field
    """
    from herdflow.shepherds import RULE_METHODS

    if not stage.uses_demos or stage.demos in RULE_METHODS:
        return
    path = Path(stage.demos)
    if path.suffix != ".npz" or not path.is_file():
        raise HerdflowError(
            f"{source}: {SECTION}.demos: {stage.demos!r} is neither a rule "
            f"({', '.join(RULE_METHODS)}, or none) nor an existing demonstrations .npz file"
        )


def check_demos(stage: TrainStageParams, params: dict, source: str = "params.yaml") -> str:
    """Refuse demonstrations the run cannot use (:func:`check_demos_source`, or an observation
    without frames); the run's observation kind.

    :raises HerdflowError: naming the params file and the field
    """
    from herdflow.env.config import env_params_from_params

    check_demos_source(stage, source)
    observation = env_params_from_params(params, source).observation.kind
    if observation != "frames" and stage.uses_demos:
        raise HerdflowError(
            f"{source}: {SECTION}.demos: demonstrations keep frames, but env.observation.kind is not "
            f"frames: set demos: none (the rule labels of {SECTION}.expert still apply)"
        )
    return observation


def demonstrations_for(
    stage: TrainStageParams, params: dict, options: dict[str, Any], observation_shape, source: str = "params.yaml"
):
    """The run's demonstrations (None for ``demos: none``): played now by a rule, or read from a file
    (:func:`check_demos_source` has vetted the name).

    :raises HerdflowError: for a file that does not fit the learner
    """
    from herdflow.rl import demos as demo_io
    from herdflow.shepherds import RULE_METHODS

    if not stage.uses_demos:
        return None
    if stage.demos in RULE_METHODS:
        from herdflow.env.vec_env import HerdVecEnv

        env = HerdVecEnv.from_options(DEMO_ENVS, **options)
        env.seed(stage.demo_seed)
        return demo_io.collect(env, rule_shepherd(stage.demos, params, source), stage.demo_episodes)
    return demo_io.load(Path(stage.demos), observation_shape).take_episodes(stage.demo_episodes)


def __getattr__(name: str) -> Any:
    """The names that moved to :mod:`herdflow.rl.callbacks`, imported on first use."""
    if name in _FROM_CALLBACKS:
        from herdflow.rl import callbacks

        return getattr(callbacks, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def env_options(params: dict, field: str | Path | None, max_steps: int | None = None) -> dict[str, Any]:
    """The options (``HerdVecEnv.from_options``) of the training distribution: the paper's domain randomisation."""
    options: dict[str, Any] = dict(
        family="three-layer", perturb=True, randomize_coefficients=True, params=params, max_steps=max_steps
    )
    if field is not None:
        options["field"] = str(field)
    return options


def check_device(device: str) -> None:
    """Refuse a ``--device`` torch does not know, before any environment or model is built.

    :raises HerdflowError: naming the option
    """
    if device == "auto":
        return
    import torch  # deferred: the CLI imports this module for every command

    try:
        torch.device(device)
    except (RuntimeError, TypeError) as exc:
        raise HerdflowError(f"--device: {device!r} is not a torch device (cpu, cuda, cuda:0, auto ...)") from exc


def train(
    params: dict,
    out: Path,
    *,
    timesteps: int | None = None,
    field: str | Path | None = None,
    maps: TrainingMaps | None = None,
    resume: bool = False,
    overwrite: bool = False,
    device: str = "auto",
    progress: bool = True,
    source: str = "params.yaml",
    record=None,
    stop: StopSignals | None = None,
    timings: Path | None = None,
    recordings: Path | None = None,
) -> HerdDQN:
    """Train HerdDQN and write the run directory ``out`` (see the module docstring).

    Every input is checked, and the environments, the model and the demonstrations are
    built, before anything is written in ``out``; then the run's folders and its
    ``run.json`` come first (:func:`herdflow.rl.runs.begin_run`). SIGINT and SIGTERM stop
    the run at its next agent step (or pre-training chunk): it saves a checkpoint, the
    model ``keep`` keeps so far and ``train.json`` with ``stopped_by: interrupt``, and
    returns; ``stop.received`` says which signal came.

    :param params: the parsed params file (sections ``train``, ``env`` and the map sections)
    :param out: run directory
    :param timesteps: total agent steps (default: ``train.timesteps``)
    :param field: ``field.json`` of the three-layer map (default: params ``field.potential``)
    :param maps: a model's training maps instead (:class:`stages.train_fanout.TrainingMaps`;
        None: the perturbed three-layer family with ``field``); its name goes into ``train.json``
    :param resume: continue from the last checkpoint of the folder's own run (``out/run.json``)
    :param overwrite: a fresh run first removes the files of the run ``out`` holds
    :param device: torch device; ``"auto"`` uses CUDA when present
    :param progress: show a progress bar
    :param source: params file name for error messages
    :param record: a :class:`~herdflow.record.RecordParams`: record every evaluation's
        episodes under ``out/eval/recordings``, sampled every ``train.record_every`` steps
        (None: none)
    :param stop: the signals' stop request to honour (None: a new one; SIGINT and SIGTERM
        are handled during training either way)
    :param timings: the folder of the run's wall-clock figures (see the module docstring;
        None: none written)
    :param recordings: the folder of the evaluations' recordings with ``record`` (None:
        ``out/eval/recordings``)
    :return: the trained model
    :raises HerdflowError: for bad input, before anything is written
    """
    started = time.perf_counter()
    learner = learner_params_from(params, source)
    stage = stage_params_from(params, source)
    total = stage.timesteps if timesteps is None else int(timesteps)
    if total < 0 or (total == 0 and stage.pretrain_steps <= 0):
        raise HerdflowError(f"timesteps: expected a positive count (0 only with pretrain_steps), got {total}")
    observation = check_demos(stage, params, source)
    check_device(device)
    recipe = run_recipe(params, total, field, maps)
    plan = plan_run(Path(out), resume=resume, overwrite=overwrite, run_id=run_id_for(recipe))
    stop = StopSignals() if stop is None else stop

    # Read and build everything; nothing is written in `out` until begin_run.
    # Deferred imports: torch and stable-baselines3 load only when a run trains.
    from stable_baselines3.common.callbacks import CallbackList
    from stable_baselines3.common.vec_env import VecMonitor

    from herdflow.env.vec_env import HerdVecEnv
    from herdflow.rl import callbacks as run_callbacks
    from herdflow.rl.dqn import HerdDQN

    if stage.torch_threads is not None:
        import torch

        torch.set_num_threads(int(stage.torch_threads))
    deadline = started + stage.budget_s if stage.budget_s is not None else None
    out = plan.out
    checkpoints = out / CHECKPOINTS
    options = env_options(params, field, stage.max_steps) if maps is None else maps.options(params, stage.max_steps)
    env = HerdVecEnv.from_options(stage.n_envs, **options)
    env.seed(stage.seed)
    observation_shape = env.observation_space.shape
    kwargs = learner.herd_dqn_kwargs(demonstrations=stage.uses_demos or stage.uses_expert, observation=observation)
    # A checkpoint that does not fit is refused before minutes go into demonstrations.
    model = load_checkpoint(plan.start, env, kwargs, device) if plan.start is not None else None
    earlier_evaluations = (
        run_callbacks.earlier_evaluations(out / "eval" / "evaluations.npz", stage.eval_episodes)
        if plan.resumed
        else None
    )
    demos = demonstrations_for(stage, params, options, observation_shape, source)
    curriculum, curriculum_callbacks = None, []
    if stage.curriculum_advance_m > 0:
        from herdflow.rl.curriculum import CurriculumCallback, FlockAdvanceCurriculum

        curriculum = FlockAdvanceCurriculum(stage.curriculum_advance_m, stage.curriculum_steps, seed=stage.seed)
        curriculum.attach(env)  # the training episodes only: the held-out evaluations stay the full task
        curriculum_callbacks.append(CurriculumCallback(curriculum))
    elif stage.goal_curriculum_m > 0:
        from herdflow.rl.curriculum import REACH_ATTRIBUTE, GoalEdgeCallback, GoalEdgeCurriculum

        goal_curriculum = GoalEdgeCurriculum(
            stage.goal_curriculum_m,
            stage.goal_curriculum_grow_m,
            stage.goal_curriculum_promote_at,
            stage.goal_curriculum_window,
            stage.goal_curriculum_steps_per_m,
            seed=stage.seed,
        )
        if model is not None:  # a resumed run goes on from the reach its checkpoint carries
            goal_curriculum.reach_m = float(getattr(model, REACH_ATTRIBUTE, goal_curriculum.reach_m))
        goal_curriculum.attach(env)  # the training episodes only, as above
        curriculum_callbacks.append(GoalEdgeCallback(goal_curriculum))
    if stage.uses_expert:
        from herdflow.rl.demos import RuleLabels

        env = RuleLabels(env, rule_shepherd(stage.expert, params, source, stage.expert_roadmap_nodes))
    monitor = env = run_callbacks.episode_monitor(env, info_keywords=("is_success",))
    eval_env = HerdVecEnv.from_options(stage.eval_episodes, **options)
    held_out_seed = stage.seed + HELD_OUT_SEED_OFFSET
    eval_env.seed(held_out_seed)
    recorder = None
    if record is not None:
        from herdflow.record.vec_env import RecordingVecEnv

        record = replace(record, every=stage.record_every)  # the stage's own sampling, not record.every
        eval_env = recorder = RecordingVecEnv(eval_env, every=record.every)
    eval_env = VecMonitor(eval_env)
    if model is not None:
        model.set_env(env)  # the wrapped env (labels, monitor)
    else:
        model = HerdDQN(POLICY_FOR_OBSERVATION[observation], env, seed=stage.seed, device=device, **kwargs)
    # Every checkpoint (and model) carries the run's id: --resume checks it before loading.
    setattr(model, RUN_ID_ATTRIBUTE, plan.record.run_id)
    if demos is not None:
        model.replay_buffer.add_demonstrations(demos)  # type: ignore[union-attr]

    # The run's folder: a resumed run's logs go on after their earlier rows.
    begin_run(plan)
    run_id = plan.record.run_id
    run_callbacks.monitor_to(monitor, out / "monitor.csv", append=plan.resumed)
    started_at = datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0).isoformat()
    tensorboard = Path(timings) / "tensorboard" if timings is not None else None
    model.set_logger(run_callbacks.run_logger(out / "logs", append=plan.resumed, tensorboard=tensorboard))
    wall_curve = Path(timings) / "learning_curve.csv" if timings is not None else None
    curve = run_callbacks.LearningCurveCallback(out / "learning_curve.csv", started, wall_curve)
    resumed_best = None
    if plan.resumed and (out / "learning_curve.csv").exists():
        earlier = list(csv.DictReader((out / "learning_curve.csv").open(encoding="utf-8")))
        resumed_best = run_callbacks.best_row(earlier) if (out / BEST_MODEL).exists() else None
    best = run_callbacks.BestModelCallback(curve, out / BEST_MODEL, resumed_best)
    if recordings is None:
        recordings = out / TRAIN_FOLDER
    elif not plan.resumed:
        # Outside the run folder nothing else clears them: a fresh run's recordings are its own only.
        for stale in Path(recordings).glob("eval-*.rrd"):
            stale.unlink()

    with stop.installed():
        pretrained = 0
        if demos is not None and not plan.resumed and stage.pretrain_steps > 0:
            from herdflow.rl.bc import clone_behaviour

            while (
                pretrained < stage.pretrain_steps
                and not stop.requested
                and (deadline is None or time.perf_counter() < deadline)
            ):
                chunk = min(PRETRAIN_CHUNK, stage.pretrain_steps - pretrained)
                if stage.pretrain_loss == "bc":
                    clone_behaviour(model, demos, chunk, rng=np.random.default_rng(stage.seed + pretrained))
                else:
                    model.pretrain(chunk)
                pretrained += chunk
            if not stop.requested:
                curve.evaluate_now(model, eval_env, stage.eval_episodes, held_out_seed)
                best.consider(model)
                if recorder is not None:  # the pre-trained policy's episodes, as every evaluation's
                    run_callbacks.RecordEvaluationCallback(recorder, recordings, record).write(model.num_timesteps)

        # SB3 counts callback calls in vector steps: n_envs agent steps each.
        per_call = stage.n_envs
        after_eval: list = [curve, best]
        if recorder is not None:
            after_eval.append(run_callbacks.RecordEvaluationCallback(recorder, recordings, record))
        if curriculum is not None:
            # SB3 resets the env before any callback runs: a resumed run's first episodes continue the schedule.
            curriculum.agent_steps = model.num_timesteps
        callbacks = CallbackList(
            [
                run_callbacks.StopOnRequest(stop),
                *curriculum_callbacks,
                run_callbacks.WallClockBudget(deadline),
                run_callbacks.StepBudget(stage.stop_steps),
                run_callbacks.RunCheckpoints(max(stage.checkpoint_every // per_call, 1), checkpoints, run_id),
                run_callbacks.HeldOutEvalCallback(
                    eval_env,
                    held_out_seed,
                    earlier=earlier_evaluations,
                    n_eval_episodes=stage.eval_episodes,
                    eval_freq=max(stage.eval_every // per_call, 1),
                    log_path=str(out / "eval"),
                    deterministic=True,
                    callback_after_eval=CallbackList(after_eval),
                ),
            ]
        )
        before = model.num_timesteps
        remaining = max(total - model.num_timesteps, 0)
        stopped = stage.stop_steps is not None and model.num_timesteps >= stage.stop_steps
        learn_started = time.perf_counter()
        in_budget = deadline is None or time.perf_counter() < deadline
        if remaining > 0 and not stopped and not stop.requested and in_budget:
            model.learn(remaining, callback=callbacks, reset_num_timesteps=not plan.resumed, progress_bar=progress)
        learn_wall = time.perf_counter() - learn_started
        last_evaluated = curve.last_row is not None and curve.evaluated_updates == model._n_updates
        if not last_evaluated and not stop.requested:
            # The curve ends at the run's last model, so that keep: best can choose it too.
            # An interrupted run skips it: the user asked to stop now.
            curve.evaluate_now(model, eval_env, stage.eval_episodes, held_out_seed)
            best.consider(model)
            if recorder is not None:
                run_callbacks.RecordEvaluationCallback(recorder, recordings, record).write(model.num_timesteps)
            last_evaluated = True
        stepped = model.num_timesteps - before
        last = None
        # --resume continues from the very end (a periodic checkpoint may predate its gradient steps).
        if model.num_timesteps > 0:
            last = run_callbacks.save_checkpoint(model, checkpoints, run_id)
        # The model keep keeps: the best evaluation's, or the last one (which an interrupted
        # run may not have evaluated: train.json then says so).
        if stage.keep == "best" and best.best is not None:
            kept = best.best
            with atomic_path(out / "model.zip") as tmp:  # an interrupted save keeps the previous model whole
                shutil.copyfile(out / BEST_MODEL, tmp)
        else:
            kept = curve.last_row if last_evaluated else None
            with atomic_path(out / "model.zip") as tmp:
                model.save(tmp)  # SB3 appends .zip to a name without it: the temporary ends in .zip
        wall = time.perf_counter() - started

        rows = (
            list(csv.DictReader((out / "learning_curve.csv").open(encoding="utf-8")))
            if (out / "learning_curve.csv").exists()
            else []
        )
        summary = {
            "run_id": run_id,
            "timesteps": int(model.num_timesteps),
            # What ended the run: a run that budget_s stopped depends on the machine's speed.
            "stopped_by": "interrupt" if stop.requested else stopped_by(model.num_timesteps, total, stage.stop_steps),
            "signal": stop.name or None,
            "device": str(model.device),
            "resumed_from": plan.start.name if plan.start is not None else None,
            "last_checkpoint": last.name if last is not None else None,
            "observation": observation,
            "demonstrations": demonstrations_summary(demos, stage),
            "pretrain_steps": pretrained,
            "final_eval_success_rate": float(rows[-1]["success_rate"]) if rows else None,
            "final_eval_mean_reward": float(rows[-1]["mean_reward"]) if rows else None,
            "seed": stage.seed,
            "model": kept_summary(kept, stage.keep, int(model.num_timesteps), maps.name if maps is not None else None),
            "learner": asdict(learner),
            "stage": asdict(stage),
        }
        with atomic_file(out / "train.json", "w", encoding="utf-8") as stream:
            stream.write(json.dumps(summary, indent=2) + "\n")
        if timings is not None:
            from stages.timings import write_timings

            speed = round(stepped / learn_wall, 1) if stepped > 0 and learn_wall > 0 else None
            write_timings(
                Path(timings) / RUN_TIMINGS,
                {"started_at": started_at, "wall_s": round(wall, 1), "agent_steps_per_s": speed},
            )
    env.close()
    eval_env.close()
    return model


def run_recipe(params: dict, timesteps: int, field: str | Path | None, maps: TrainingMaps | None) -> dict[str, Any]:
    """What a fresh run computes, for its run id (:func:`herdflow.rl.runs.run_id_for`): the
    params (the seed in them), its agent steps, and its maps and fields by
    name and content."""

    def digest(path: str | Path | None) -> str | None:
        if path is None or not Path(path).is_file():
            return None if path is None else str(path)
        return f"{Path(path).name}:{hashlib.sha256(Path(path).read_bytes()).hexdigest()}"

    files = [*maps.scenarios, *maps.fields] if maps is not None else [field]
    ranges = maps.ranges if maps is not None else None
    return {
        "params": params,
        "timesteps": int(timesteps),
        "model": maps.name if maps is not None else None,
        "files": [digest(path) for path in files],
        "ranges": {k: list(v) for k, v in ranges.items()} if ranges else ranges,
    }


def demonstrations_summary(demos, stage: TrainStageParams) -> dict[str, Any] | None:
    """``train.json``'s ``demonstrations``: where they came from and how many (None: none)."""
    if demos is None:
        return None
    return {
        "source": stage.demos,
        "episodes": demos.n_episodes,
        "transitions": len(demos),
        "mean_return": round(float(demos.returns().mean()), 2) if demos.n_episodes else None,
    }


def kept_summary(kept: dict | None, keep: str, timesteps: int, name: str | None) -> dict[str, Any]:
    """``train.json``'s ``model``: the model ``model.zip`` holds and its evaluation.

    :param kept: its learning-curve row (None: not evaluated, an interrupted run's last model)
    :param keep: ``train.keep``
    :param timesteps: the run's agent steps (the unevaluated model's)
    :param name: the model's name in ``train.models`` (None: a run outside the fan-out)
    """
    return {
        "name": name,
        "keep": keep,
        # The run ends with an evaluated model unless it was interrupted before one.
        "timesteps": int(kept["timesteps"]) if kept is not None else timesteps,
        "evaluated": kept is not None,
        "eval_success_rate": float(kept["success_rate"]) if kept is not None else None,
        "eval_mean_reward": float(kept["mean_reward"]) if kept is not None else None,
    }


def stopped_by(steps: int, timesteps: int, stop_steps: int | None) -> str:
    """What ended a run of ``steps`` agent steps: ``stop_steps``, ``timesteps`` or ``budget_s``."""
    if stop_steps is not None and steps >= stop_steps and stop_steps <= timesteps:
        return "stop_steps"
    return "timesteps" if steps >= timesteps else "budget_s"


def load_checkpoint(path: Path, env, kwargs: dict[str, Any], device: str) -> HerdDQN:
    """``HerdDQN.load`` of a checkpoint for ``--resume``, refusing one made with other settings.

    The replay is not checkpointed, so the resumed run builds its own with this run's replay
    settings (``per_alpha``, ``n_steps``, ``demo_bonus``), not the checkpoint's.

    :raises HerdflowError: when the checkpoint's observation or action space, or its network
        settings (``policy_kwargs``), differ from this run's
    """
    from herdflow.rl.dqn import HerdDQN  # deferred: torch and stable-baselines3

    try:
        model = HerdDQN.load(
            path,
            env=env,
            device=device,
            train_freq=kwargs["train_freq"],  # this run's; a checkpoint SB3 wrote keeps none of it readable
            replay_buffer_class=kwargs["replay_buffer_class"],
            replay_buffer_kwargs=kwargs["replay_buffer_kwargs"],
        )
    except (ValueError, KeyError, RuntimeError) as exc:  # SB3: "Observation spaces do not match: ..."
        raise HerdflowError(
            f"{path}: --resume: the checkpoint does not fit this run's settings: {str(exc).splitlines()[0]}"
        ) from exc
    wanted = dict(kwargs.get("policy_kwargs") or {})
    saved = {key: model.policy_kwargs.get(key) for key in wanted}
    if saved != wanted:
        raise HerdflowError(
            f"{path}: --resume: the checkpoint's network settings {saved} differ from this run's {wanted}"
        )
    # The arithmetic and the labels' levers are this run's choice too.
    for key in (
        "margin_loss_weight",
        "margin",
        "precision",
        "label_filter",
        "label_weight_final",
        "label_decay_start",
        "label_decay_steps",
        "td_loss_weight",
    ):
        setattr(model, key, kwargs[key])
    return model


def train_command(
    params: Path = typer.Option(Path("params.yaml"), "--params", help="The params file (section train, env, ...)."),
    timesteps: int = typer.Option(None, "--timesteps", help="Agent steps of every run (default: train.timesteps)."),
    scenarios: Path = typer.Option(
        Path("data/scenarios"), "--scenarios", help="The scenarios stage's folder (<map>.yaml of the fixed maps)."
    ),
    fields: Path = typer.Option(
        Path("data/fields"), "--fields", help="The field stage's folder (<map>/field.json, one per map)."
    ),
    out: Path = typer.Option(
        Path("data/models"),
        "--out",
        help="Models folder: each run in OUT/<model>/seed-<seed>/ (new or empty, or --overwrite), "
        "every run's summary in OUT/train.json, their learning curves in OUT/learning_curves.csv.",
    ),
    model_names: list[str] = typer.Option(
        None,
        "--model",
        metavar="NAME",
        help="Train this model of train.models (repeat for several; default: every model).",
    ),
    seeds: list[int] = typer.Option(
        None,
        "--seed",
        metavar="SEED",
        help="Train this seed (repeat for several; default: train.seeds), one run per model.",
    ),
    resume: bool = typer.Option(
        False,
        "--resume",
        help="Continue each run folder's own run (its run.json) from its last checkpoint; logs are appended. A "
        "checkpoint is a zip of JSON settings and torch tensors: loading it never runs code from the file.",
    ),
    overwrite: bool = typer.Option(
        False,
        "--overwrite",
        help="Start afresh in run folders that hold another run: first remove that run's files (only those).",
    ),
    device: str = typer.Option("auto", "--device", help="Torch device; auto uses CUDA when present."),
    progress: bool = typer.Option(
        True, "--progress/--no-progress", help="Show a progress bar (when the runs go one at a time)."
    ),
    timings: Path = timings_option(),
    recordings: Path = recordings_option(),
) -> None:
    """Train the DQN shepherd: every model of train.models, once per seed, into OUT/<model>/seed-<seed>/.

    The models: predefined (the lattice and pachinko goal maps, each with its own field,
    alignment drawn in its ranges) and perturbed (a new perturbed three-layer map per episode,
    coefficients from env.randomization). Each run writes model.zip, checkpoints, logs and its
    learning curve; train.workers runs go side by side, one process each, each the run it
    would be alone. A fresh run needs a new or empty folder (or --overwrite); --resume
    continues each folder's own run. Ctrl-C (SIGINT) or SIGTERM stops every run with a
    checkpoint, model.zip and train.json (exit 130 / 143).
    """
    from stages.train_fanout import describe_stop, train_runs

    settings = read_params(params)
    stop = StopSignals()
    try:
        finished = train_runs(
            settings.raw,
            out,
            scenarios=scenarios,
            fields=fields,
            models=model_names or None,
            seeds=seeds or None,
            timesteps=timesteps,
            resume=resume,
            overwrite=overwrite,
            device=device,
            progress=progress,
            source=settings.source,
            stop=stop,
            report=typer.echo,
            timings=timings,
            recordings=recordings,
        )
    except KeyboardInterrupt:
        # Before training began (nothing of the run written yet), or a second Ctrl-C during
        # the save (every file is whole: the last checkpoint, or the one before it).
        typer.echo(f"interrupted: stopped without saving; what {out} holds is whole", err=True)
        raise typer.Exit(128 + 2) from None
    if stop.requested:
        typer.echo(describe_stop(stop, finished, out), err=True)
        raise typer.Exit(stop.exit_code)
