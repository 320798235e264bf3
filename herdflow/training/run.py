"""One training run of HerdDQN (docs/method.md): its environments, model, callbacks and summary.

``herdflow train`` trains every model of ``train.models`` once per seed of ``train.seeds``
(:mod:`herdflow.training.fanout`: each run in ``OUT/<model>/seed-<seed>/``, ``train.workers``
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
figures go to a folder of their own, ``timings`` (:mod:`herdflow.timings`)::

    TIMINGS/timings.json          the run's wall time, its agent steps per second and when it started
    TIMINGS/learning_curve.csv    the wall time of each row of the learning curve
    TIMINGS/tensorboard/          SB3's TensorBoard files, when TensorBoard is installed

A run that ``budget_s`` stops depends on the machine's speed, so it is the same run only
when it gets as far again. A recording's bytes differ on every run (docs/recordings.md):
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

from herdflow.atomic import atomic_file, atomic_path
from herdflow.engine import ENGINE_KEYS
from herdflow.errors import HerdflowError
from herdflow.rl.config import (
    POLICY_FOR_OBSERVATION,
    learner_params_from,
)
from herdflow.rl.runs import (
    CHECKPOINTS,
    RUN_ID_ATTRIBUTE,
    StopSignals,
    begin_run,
    plan_run,
    run_id_for,
)
from herdflow.timings import write_timings
from herdflow.training.settings import (
    BEST_MODEL,
    HELD_OUT_SEED_OFFSET,
    PRETRAIN_CHUNK,
    RUN_RECORDINGS,
    RUN_TIMINGS,
    TrainStageParams,
    check_demos,
    check_device,
    demonstrations_for,
    env_options,
    rule_shepherd,
    stage_params_from,
)

if TYPE_CHECKING:
    from herdflow.rl.dqn import HerdDQN
    from herdflow.training.fanout import TrainingMaps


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
    :param maps: a model's training maps instead (:class:`herdflow.training.fanout.TrainingMaps`;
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
    if stage.torch_threads is not None:
        import torch  # deferred: torch loads only when a run trains

        torch.set_num_threads(int(stage.torch_threads))
    run = build_run(params, stage, learner, observation, plan, field, maps, device, source, record, recordings)
    deadline = started + stage.budget_s if stage.budget_s is not None else None

    # The run's folder: a resumed run's logs go on after their earlier rows.
    begin_run(plan)
    if recordings is not None and not plan.resumed:
        # Outside the run folder nothing else clears them: a fresh run's recordings are its own only.
        for stale in Path(recordings).glob("eval-*.rrd"):
            stale.unlink()
    started_at = datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0).isoformat()
    curve, best = open_logs(run, started, timings)
    with stop.installed():
        pretrained = pretrain(run, curve, best, stop, deadline)
        before = model_steps = run.model.num_timesteps
        remaining = max(total - model_steps, 0)
        stopped = stage.stop_steps is not None and model_steps >= stage.stop_steps
        learn_started = time.perf_counter()
        in_budget = deadline is None or time.perf_counter() < deadline
        if remaining > 0 and not stopped and not stop.requested and in_budget:
            callbacks = run_callbacks_for(run, curve, best, stop, deadline)
            run.model.learn(remaining, callback=callbacks, reset_num_timesteps=not plan.resumed, progress_bar=progress)
        learn_wall = time.perf_counter() - learn_started
        last_evaluated = curve.last_row is not None and curve.evaluated_updates == run.model._n_updates
        if not last_evaluated and not stop.requested:
            # The curve ends at the run's last model, so that keep: best can choose it too.
            # An interrupted run skips it: the user asked to stop now.
            evaluate_now(run, curve, best)
            last_evaluated = True
        last, kept = save_models(run, curve, best, last_evaluated)
        summary = run_summary(run, stop, total, last, kept, pretrained, maps)
        with atomic_file(plan.out / "train.json", "w", encoding="utf-8") as stream:
            stream.write(json.dumps(summary, indent=2) + "\n")
        if timings is not None:
            stepped = run.model.num_timesteps - before
            speed = round(stepped / learn_wall, 1) if stepped > 0 and learn_wall > 0 else None
            wall = round(time.perf_counter() - started, 1)
            write_timings(
                Path(timings) / RUN_TIMINGS, {"started_at": started_at, "wall_s": wall, "agent_steps_per_s": speed}
            )
    run.env.close()
    run.eval_env.close()
    return run.model


@dataclass
class TrainingRun:
    """What one run trains with, built before anything is written (:func:`build_run`).

    :param stage: the stage's keys of section ``train``
    :param learner: the learner's
    :param plan: the run folder's plan (fresh, resumed)
    :param env: the training environment, wrapped (labels, monitor)
    :param monitor: its episode monitor (``monitor.csv``)
    :param eval_env: the held-out evaluations' environment
    :param recorder: the evaluations' recorder (None: no recordings)
    :param record: the recordings' settings, sampled every ``train.record_every`` steps
    :param model: the model (a checkpoint's, when resumed)
    :param demos: the demonstrations (None: none)
    :param curriculum: the head-start curriculum (None: none)
    :param curriculum_callbacks: the curricula's callbacks
    :param earlier_evaluations: a resumed run's earlier evaluations
    :param held_out_seed: the evaluations' seed
    :param observation: the observation kind
    :param recordings: the folder of the evaluations' recordings
    """

    stage: TrainStageParams
    learner: Any
    plan: Any
    env: Any
    monitor: Any
    eval_env: Any
    recorder: Any
    record: Any
    model: HerdDQN
    demos: Any
    curriculum: Any
    curriculum_callbacks: list
    earlier_evaluations: Any
    held_out_seed: int
    observation: str
    recordings: Path


def build_run(
    params: dict,
    stage: TrainStageParams,
    learner,
    observation: str,
    plan,
    field: str | Path | None,
    maps: TrainingMaps | None,
    device: str,
    source: str,
    record,
    recordings: Path | None = None,
) -> TrainingRun:
    """The environments, the model, the demonstrations and the curricula of a run (nothing written).

    :raises HerdflowError: for a checkpoint or demonstrations that do not fit the run
    """
    from stable_baselines3.common.vec_env import VecMonitor  # deferred: torch

    from herdflow.env.vec_env import HerdVecEnv
    from herdflow.rl import callbacks as run_callbacks
    from herdflow.rl.dqn import HerdDQN

    options = env_options(params, field, stage.max_steps) if maps is None else maps.options(params, stage.max_steps)
    env = HerdVecEnv.from_options(stage.n_envs, **options)
    env.seed(stage.seed)
    observation_shape = env.observation_space.shape
    kwargs = learner.herd_dqn_kwargs(
        demonstrations=stage.uses_demos or stage.uses_expert, observation=observation, teacher=stage.uses_teacher
    )
    # A checkpoint that does not fit is refused before minutes go into demonstrations.
    model = load_checkpoint(plan.start, env, kwargs, device) if plan.start is not None else None
    earlier_evaluations = (
        run_callbacks.earlier_evaluations(plan.out / "eval" / "evaluations.npz", stage.eval_episodes)
        if plan.resumed
        else None
    )
    demos = demonstrations_for(stage, params, options, observation_shape, source)
    curriculum, curriculum_callbacks = curricula(stage, env, model)
    if stage.uses_expert:
        from herdflow.rl.demos import RuleLabels

        env = RuleLabels(env, rule_shepherd(stage.expert, params, source, stage.expert_roadmap_nodes))
    if stage.uses_teacher:
        env = with_teacher(env, stage, device)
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
    return TrainingRun(
        stage, learner, plan, env, monitor, eval_env, recorder, record, model, demos, curriculum,
        curriculum_callbacks, earlier_evaluations, held_out_seed, observation,
        Path(recordings) if recordings is not None else plan.out / RUN_RECORDINGS,
    )  # fmt: skip


def with_teacher(env, stage: TrainStageParams, device: str):
    """``env`` wrapped in :class:`~herdflow.rl.distill.TeacherQValues` with the run's teacher.

    :raises ModelError: when the teacher cannot be loaded or does not fit the env
    """
    from herdflow.rl.distill import TeacherQValues
    from herdflow.rl.shepherd import load_model

    teacher = load_model(stage.teacher, "cpu" if device == "auto" else device)
    return TeacherQValues(
        env,
        teacher,
        env.unwrapped.params.observation,
        drive_fraction=stage.teacher_drive_fraction,
        drive_steps=stage.teacher_drive_steps,
        seed=stage.seed,
    )


def curricula(stage: TrainStageParams, env, model) -> tuple[Any, list]:
    """The run's curriculum (head start or reverse; None: none) attached to the training
    episodes only (the held-out evaluations stay the full task), and its callbacks."""
    if stage.curriculum_advance_m > 0:
        from herdflow.rl.curriculum import CurriculumCallback, FlockAdvanceCurriculum  # deferred: torch

        curriculum = FlockAdvanceCurriculum(stage.curriculum_advance_m, stage.curriculum_steps, seed=stage.seed)
        curriculum.attach(env)
        return curriculum, [CurriculumCallback(curriculum)]
    if stage.goal_curriculum_m > 0:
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
        goal_curriculum.attach(env)
        return None, [GoalEdgeCallback(goal_curriculum)]
    return None, []


def open_logs(run: TrainingRun, started: float, timings: Path | None):
    """The run's logs in its folder (monitor, SB3's log, the learning curve) and its best-model keeper.

    :return: the learning-curve callback and the best-model callback
    """
    from herdflow.rl import callbacks as run_callbacks  # deferred: stable-baselines3

    out, resumed = run.plan.out, run.plan.resumed
    run_callbacks.monitor_to(run.monitor, out / "monitor.csv", append=resumed)
    tensorboard = Path(timings) / "tensorboard" if timings is not None else None
    run.model.set_logger(run_callbacks.run_logger(out / "logs", append=resumed, tensorboard=tensorboard))
    wall_curve = Path(timings) / "learning_curve.csv" if timings is not None else None
    if wall_curve is not None and not resumed:
        # The timings folder outlives the run folder: a fresh run's wall times are its own only.
        wall_curve.unlink(missing_ok=True)
    curve = run_callbacks.LearningCurveCallback(out / "learning_curve.csv", started, wall_curve)
    resumed_best = None
    if resumed and (out / "learning_curve.csv").exists():
        earlier = list(csv.DictReader((out / "learning_curve.csv").open(encoding="utf-8")))
        resumed_best = run_callbacks.best_row(earlier) if (out / BEST_MODEL).exists() else None
    return curve, run_callbacks.BestModelCallback(curve, out / BEST_MODEL, resumed_best)


def evaluate_now(run: TrainingRun, curve, best) -> None:
    """Evaluate the model on the held-out episodes now (a point of the learning curve, a
    candidate of ``keep: best``, and its recording)."""
    from herdflow.rl import callbacks as run_callbacks  # deferred: stable-baselines3

    curve.evaluate_now(run.model, run.eval_env, run.stage.eval_episodes, run.held_out_seed)
    best.consider(run.model)
    if run.recorder is not None:
        run_callbacks.RecordEvaluationCallback(run.recorder, run.recordings, run.record).write(run.model.num_timesteps)


def pretrain(run: TrainingRun, curve, best, stop: StopSignals, deadline: float | None) -> int:
    """Gradient steps on the demonstrations alone, in chunks that heed the stop request and
    the wall-clock deadline, then an evaluation of the pre-trained policy.

    :return: the gradient steps made
    """
    stage, pretrained = run.stage, 0
    if run.demos is None or run.plan.resumed or stage.pretrain_steps <= 0:
        return 0
    from herdflow.rl.bc import clone_behaviour  # deferred: torch

    while (
        pretrained < stage.pretrain_steps
        and not stop.requested
        and (deadline is None or time.perf_counter() < deadline)
    ):
        chunk = min(PRETRAIN_CHUNK, stage.pretrain_steps - pretrained)
        if stage.pretrain_loss == "bc":
            clone_behaviour(run.model, run.demos, chunk, rng=np.random.default_rng(stage.seed + pretrained))
        else:
            run.model.pretrain(chunk)
        pretrained += chunk
    if not stop.requested:
        evaluate_now(run, curve, best)  # the pre-trained policy's episodes, as every evaluation's
    return pretrained


def run_callbacks_for(run: TrainingRun, curve, best, stop: StopSignals, deadline: float | None):
    """SB3's callbacks of the run: stop requests, curricula, budgets, checkpoints and the
    periodic held-out evaluations (with the learning curve, the best model and recordings)."""
    from stable_baselines3.common.callbacks import CallbackList  # deferred: torch

    from herdflow.rl import callbacks as run_callbacks

    stage, out = run.stage, run.plan.out
    # SB3 counts callback calls in vector steps: n_envs agent steps each.
    per_call = stage.n_envs
    after_eval: list = [curve, best]
    if run.recorder is not None:
        after_eval.append(run_callbacks.RecordEvaluationCallback(run.recorder, run.recordings, run.record))
    if run.curriculum is not None:
        # SB3 resets the env before any callback runs: a resumed run's first episodes continue the schedule.
        run.curriculum.agent_steps = run.model.num_timesteps
    return CallbackList(
        [
            run_callbacks.StopOnRequest(stop),
            *run.curriculum_callbacks,
            run_callbacks.WallClockBudget(deadline),
            run_callbacks.StepBudget(stage.stop_steps),
            run_callbacks.RunCheckpoints(
                max(stage.checkpoint_every // per_call, 1), out / CHECKPOINTS, run.plan.record.run_id
            ),
            run_callbacks.HeldOutEvalCallback(
                run.eval_env,
                run.held_out_seed,
                earlier=run.earlier_evaluations,
                n_eval_episodes=stage.eval_episodes,
                eval_freq=max(stage.eval_every // per_call, 1),
                log_path=str(out / "eval"),
                deterministic=True,
                callback_after_eval=CallbackList(after_eval),
            ),
        ]
    )


def save_models(run: TrainingRun, curve, best, last_evaluated: bool) -> tuple[Path | None, dict | None]:
    """The run's last checkpoint and ``model.zip``: the best evaluation's model (``keep: best``)
    or the last one (which an interrupted run may not have evaluated: ``train.json`` then says so).

    :return: the last checkpoint (None: no agent step) and the kept model's learning-curve row
    """
    from herdflow.rl import callbacks as run_callbacks  # deferred: stable-baselines3

    out, last = run.plan.out, None
    # --resume continues from the very end (a periodic checkpoint may predate its gradient steps).
    if run.model.num_timesteps > 0:
        last = run_callbacks.save_checkpoint(run.model, out / CHECKPOINTS, run.plan.record.run_id)
    if run.stage.keep == "best" and best.best is not None:
        with atomic_path(out / "model.zip") as tmp:  # an interrupted save keeps the previous model whole
            shutil.copyfile(out / BEST_MODEL, tmp)
        return last, best.best
    with atomic_path(out / "model.zip") as tmp:
        run.model.save(tmp)  # SB3 appends .zip to a name without it: the temporary ends in .zip
    return last, curve.last_row if last_evaluated else None


def run_summary(
    run: TrainingRun, stop: StopSignals, total: int, last: Path | None, kept: dict | None, pretrained: int, maps
) -> dict[str, Any]:
    """The run's ``train.json`` (no wall-clock figure: those are the timings')."""
    model, stage, out = run.model, run.stage, run.plan.out
    curve_file = out / "learning_curve.csv"
    rows = list(csv.DictReader(curve_file.open(encoding="utf-8"))) if curve_file.exists() else []
    return {
        "run_id": run.plan.record.run_id,
        "timesteps": int(model.num_timesteps),
        # What ended the run: a run that budget_s stopped depends on the machine's speed.
        "stopped_by": "interrupt" if stop.requested else stopped_by(model.num_timesteps, total, stage.stop_steps),
        "signal": stop.name or None,
        "device": str(model.device),
        "resumed_from": run.plan.start.name if run.plan.start is not None else None,
        "last_checkpoint": last.name if last is not None else None,
        "observation": run.observation,
        "demonstrations": demonstrations_summary(run.demos, stage),
        "pretrain_steps": pretrained,
        "final_eval_success_rate": float(rows[-1]["success_rate"]) if rows else None,
        "final_eval_mean_reward": float(rows[-1]["mean_reward"]) if rows else None,
        "seed": stage.seed,
        "model": kept_summary(kept, stage.keep, int(model.num_timesteps), maps.name if maps is not None else None),
        "learner": asdict(run.learner),
        "stage": asdict(stage),
    }


def run_recipe(params: dict, timesteps: int, field: str | Path | None, maps: TrainingMaps | None) -> dict[str, Any]:
    """What a fresh run computes, for its run id (:func:`herdflow.rl.runs.run_id_for`): the
    params (the seed in them; not where the run goes, :data:`herdflow.engine.ENGINE_KEYS`),
    its agent steps, and its maps and fields by name and content."""

    def digest(path: str | Path | None) -> str | None:
        if path is None or not Path(path).is_file():
            return None if path is None else str(path)
        return f"{Path(path).name}:{hashlib.sha256(Path(path).read_bytes()).hexdigest()}"

    files = [*maps.scenarios, *maps.fields] if maps is not None else [field]
    ranges = maps.ranges if maps is not None else None
    teacher = (params.get("train") or {}).get("teacher")
    if teacher not in (None, "", "none"):  # a distilled run: its teacher by content too
        files.append(teacher)
    return {
        "params": {key: value for key, value in params.items() if key not in ENGINE_KEYS},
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
