"""Stage ``train`` (``herdflow train``): HerdDQN on the perturbed three-layer family (docs/method.md).

:func:`train` is the whole run: the environment with the domain
randomisation of docs/env.md (a new perturbed three-layer map every episode, ``env.n_sheep``
sheep, behaviour coefficients drawn per episode), HerdDQN with the ``train`` section's
hyper-parameters, and the outputs of one run directory::

    DIR/model.zip                 the run's model: the last (``keep: last``) or the best evaluated (``keep: best``)
    DIR/best_model.zip            the model of the best evaluation so far (success rate, then mean return)
    DIR/checkpoints/*.zip         periodic checkpoints and the run's last model (``--resume`` continues from the last)
    DIR/logs/progress.csv         SB3's training log (and TensorBoard files when installed)
    DIR/monitor.csv               one row per training episode (SB3's VecMonitor)
    DIR/learning_curve.csv        periodic evaluation on held-out seeds (``dvc plots``): every
                                  evaluation plays the same episodes, so its points compare
    DIR/eval/evaluations.npz      the same evaluations, per episode (SB3's EvalCallback)
    DIR/eval/recordings/eval-<steps>.rrd  each evaluation's episodes as one Rerun recording
                                  (``record`` section, sampled every ``train.record_every``
                                  steps; none with ``record.train: false``)
    DIR/train.json                the run's summary (``dvc metrics``)

Before the first env step a run may learn from **demonstrations** (``train.demos``): a
rule shepherd plays ``demo_episodes`` episodes of the same training environment
(:mod:`herdflow.rl.demos`), they stay in the prioritized replay for the whole run
(:class:`~herdflow.rl.buffers.DemoPrioritizedReplayBuffer`, DQfD), and ``pretrain_steps``
gradient steps learn from them alone: with ``pretrain_loss: dqfd`` the TD loss plus the
large-margin loss, with ``pretrain_loss: bc`` cross-entropy only (behaviour cloning, the
baseline; ``timesteps: 0`` then stops there). ``budget_s`` caps the run's wall time
(demonstrations, pre-training and env steps together), so runs can be compared at equal
wall-clock budget. ``train.preset`` picks a named set of overrides (``train.presets``).
``curriculum_advance_m`` > 0 starts the training episodes with the flock part of the way
to the goal, less and less over ``curriculum_steps`` agent steps (:mod:`herdflow.rl.curriculum`);
``goal_curriculum_m`` > 0 instead starts them near the goal's edge and farther back as the
learner wins there (a reverse curriculum).

The replay buffer is not checkpointed (0.7 GB); a resumed run refills it for
``learning_starts`` steps before updating again.
"""

from __future__ import annotations

import csv
import json
import re
import shutil
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np
import typer
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback, EvalCallback
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import VecMonitor

from herdflow.atomic import atomic_file, atomic_path
from herdflow.errors import HerdflowError, ParamsError
from herdflow.params import dataclass_from_section, read_params
from herdflow.ranges import RangeChecked, at_least, between, non_negative, positive
from herdflow.rl.config import (
    POLICY_FOR_OBSERVATION,
    SECTION,
    STAGE_KEYS,
    apply_preset,
    learner_params_from,
    preset_shadows,
)
from herdflow.rl.dqn import HerdDQN

CHECKPOINT_PREFIX = "herd_dqn"
# Evaluation episodes use seeds this far from the training seed: never seen in training.
HELD_OUT_SEED_OFFSET = 1_000_000
# Rule episodes played together while collecting demonstrations (one batched simulator).
DEMO_ENVS = 16
CURVE_FIELDS = ("timesteps", "mean_reward", "std_reward", "success_rate", "mean_length", "wall_s")
PRETRAIN_LOSSES = ("dqfd", "bc")
KEEP_CHOICES = ("last", "best")
BEST_MODEL = "best_model.zip"
# Gradient steps between wall-clock budget checks during pre-training.
PRETRAIN_CHUNK = 250


@dataclass(frozen=True)
class TrainStageParams(RangeChecked):
    """The run's budget and bookkeeping (section ``train``; the learner's keys are in
    :class:`herdflow.rl.config.LearnerParams`).

    :param timesteps: agent steps of training, all environments together
    :param seed: seed of the networks, the replay sampling and the training episodes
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


def _rule(method: str, params: dict, source: str, roadmap_nodes: int | None = None):
    """The rule ``method`` with the ``shepherds`` section's constants (``roadmap_nodes``: its roadmap's instead)."""
    from herdflow.shepherds import ShepherdsParams, make_shepherd

    constants = ShepherdsParams.from_dict(params.get("shepherds"), source)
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
        return demo_io.collect(env, _rule(stage.demos, params, source), stage.demo_episodes)
    return demo_io.load(Path(stage.demos), observation_shape).take_episodes(stage.demo_episodes)


class StepBudget(BaseCallback):
    """Stops ``learn`` once the model has made ``stop_steps`` agent steps.

    SB3 runs every callback of the step before it stops, so an evaluation due at that step
    is made, and no gradient step follows it: the run's last model is the evaluated one.

    :param stop_steps: agent steps to stop at (None: never)
    """

    def __init__(self, stop_steps: int | None) -> None:
        super().__init__()
        self.stop_steps = stop_steps

    def _on_step(self) -> bool:
        return self.stop_steps is None or self.num_timesteps < self.stop_steps


class WallClockBudget(BaseCallback):
    """Stops ``learn`` once ``time.perf_counter()`` passes ``deadline``.

    :param deadline: the ``time.perf_counter()`` value to stop at (None: never)
    """

    def __init__(self, deadline: float | None) -> None:
        super().__init__()
        self.deadline = deadline

    def _on_step(self) -> bool:
        return self.deadline is None or time.perf_counter() < self.deadline


def env_options(params: dict, field: str | Path | None, max_steps: int | None = None) -> dict[str, Any]:
    """The options (``HerdVecEnv.from_options``) of the training distribution: the paper's domain randomisation."""
    options: dict[str, Any] = dict(
        family="three-layer", perturb=True, randomize_coefficients=True, params=params, max_steps=max_steps
    )
    if field is not None:
        options["field"] = str(field)
    return options


def last_checkpoint(directory: Path) -> Path | None:
    """The checkpoint with the most steps in ``directory`` (None when there is none)."""
    pattern = re.compile(rf"{CHECKPOINT_PREFIX}_(\d+)_steps\.zip$")
    found = [(int(m.group(1)), p) for p in directory.glob("*.zip") if (m := pattern.search(p.name))]
    return max(found)[1] if found else None


class LearningCurveCallback(BaseCallback):
    """After each evaluation of its parent ``EvalCallback``, appends one row to a CSV.

    :param path: the CSV file (created with a header if missing)
    """

    def __init__(self, path: Path, start: float | None = None) -> None:
        super().__init__()
        self.path = path
        self.start = time.perf_counter() if start is None else start
        self.last_row: dict[str, Any] | None = None
        # The model's gradient-step count at the last evaluation: SB3 runs a vector step's
        # gradient steps after its callbacks, so a run that ends on an evaluation step has
        # changed the model since.
        self.evaluated_updates: int | None = None

    def _on_step(self) -> bool:
        parent = self.parent
        assert isinstance(parent, EvalCallback)
        lengths = parent.evaluations_length[-1] if parent.evaluations_length else [np.nan]
        successes = parent.evaluations_successes[-1] if parent.evaluations_successes else [np.nan]
        self.append(self.num_timesteps, parent.evaluations_results[-1], lengths, successes)
        self.evaluated_updates = self.model._n_updates
        return True

    def evaluate_now(self, model, eval_env, episodes: int, seed: int | None = None) -> None:
        """Evaluate ``model`` μ-only on ``eval_env`` outside ``learn`` (after pre-training, at the
        end) and add the row.

        :param seed: the held-out episodes' seed (None: the env's stream goes on)
        """
        from stable_baselines3.common.evaluation import evaluate_policy

        if seed is not None:
            eval_env.seed(seed)
        successes: list[bool] = []

        def note_success(local: dict, _globals: dict) -> None:
            if local["done"] and "is_success" in local["info"]:
                successes.append(bool(local["info"]["is_success"]))

        results, lengths = evaluate_policy(
            model,
            eval_env,
            n_eval_episodes=episodes,
            deterministic=True,
            return_episode_rewards=True,
            callback=note_success,
        )
        self.append(model.num_timesteps, results, lengths, successes or [np.nan])
        self.evaluated_updates = model._n_updates

    def append(self, timesteps: int, results, lengths, successes) -> None:
        row = {
            "timesteps": timesteps,
            "mean_reward": round(float(np.mean(results)), 4),
            "std_reward": round(float(np.std(results)), 4),
            "success_rate": round(float(np.mean(successes)), 4),
            "mean_length": round(float(np.mean(lengths)), 1),
            "wall_s": round(time.perf_counter() - self.start, 1),
        }
        new = not self.path.exists()
        with self.path.open("a", newline="", encoding="utf-8") as stream:
            writer = csv.DictWriter(stream, fieldnames=CURVE_FIELDS)
            if new:
                writer.writeheader()
            writer.writerow(row)
        self.last_row = row


class HeldOutEvalCallback(EvalCallback):
    """SB3's ``EvalCallback`` that plays the same held-out episodes at every evaluation.

    The evaluation env is re-seeded before each evaluation, so two points of the learning
    curve differ by the model only, and the best of them (:class:`BestModelCallback`) is
    picked on equal terms.

    :param eval_env: the evaluation environment (a VecEnv)
    :param seed: the held-out episodes' seed
    :param kwargs: ``EvalCallback``'s other parameters
    """

    def __init__(self, eval_env, seed: int, **kwargs: Any) -> None:
        super().__init__(eval_env, **kwargs)
        self.seed = seed

    def _on_step(self) -> bool:
        if self.eval_freq > 0 and self.n_calls % self.eval_freq == 0:  # the parent's own test
            self.eval_env.seed(self.seed)
        return super()._on_step()


def _score(row: dict[str, Any]) -> tuple[float, float]:
    """An evaluation row's rank: success rate first (an unknown one last), then mean return."""
    success = float(row["success_rate"])
    return (success if success == success else -np.inf, float(row["mean_reward"]))


def best_row(rows: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The learning-curve row of the best evaluation (the earliest of equals; None for no rows)."""
    best = None
    for row in rows:
        if best is None or _score(row) > _score(best):
            best = row
    return best


class BestModelCallback(BaseCallback):
    """After each evaluation, saves the model when its evaluation is the best so far
    (higher success rate, then higher mean return; the earlier of equals stays).

    :param curve: the run's :class:`LearningCurveCallback`, whose last row is the evaluation to judge
    :param path: where the best model goes (replaced atomically)
    :param best: the best row so far (a resumed run's), or None
    """

    def __init__(self, curve: LearningCurveCallback, path: Path, best: dict[str, Any] | None = None) -> None:
        super().__init__()
        self.curve = curve
        self.path = Path(path)
        self.best = best

    def _on_step(self) -> bool:
        self.consider(self.model)
        return True

    def consider(self, model) -> None:
        """Judge the curve's last row, the evaluation of ``model``, and save ``model`` if it is the best."""
        row = self.curve.last_row
        if row is None or (self.best is not None and not _score(row) > _score(self.best)):
            return
        with atomic_path(self.path) as tmp:
            model.save(tmp)
        self.best = row


class RecordEvaluationCallback(BaseCallback):
    """After each evaluation of its parent ``EvalCallback``, writes the evaluation's episodes
    (traced by a :class:`~herdflow.env.recording.RecordingVecEnv`) as ``eval-<steps>.rrd``.

    :param recorder: the evaluation environment's recorder
    :param folder: where the recordings go
    :param params: a :class:`~herdflow.record.RecordParams`
    """

    def __init__(self, recorder, folder: Path, params) -> None:
        super().__init__()
        self.recorder = recorder
        self.folder = Path(folder)
        self.record_params = params

    def _on_step(self) -> bool:
        self.write(self.num_timesteps)
        return True

    def write(self, timesteps: int) -> None:
        """Write the recorder's latest episodes as ``eval-<timesteps>.rrd``."""
        path = self.folder / f"eval-{timesteps:09d}.rrd"
        try:
            self.recorder.write(path, self.record_params)
        except OSError as exc:  # disk full, permissions: one line from the CLI, not a traceback
            raise HerdflowError(f"{path}: cannot write the evaluation's recording: {exc.strerror or exc}") from exc


def train(
    params: dict,
    out: Path,
    *,
    timesteps: int | None = None,
    field: str | Path | None = None,
    resume: bool = False,
    device: str = "auto",
    progress: bool = True,
    source: str = "params.yaml",
    record=None,
) -> HerdDQN:
    """Train HerdDQN and write the run directory ``out`` (see the module docstring).

    :param params: the parsed params file (sections ``train``, ``env`` and the map sections)
    :param out: run directory
    :param timesteps: total agent steps (default: ``train.timesteps``)
    :param field: ``field.json`` of the three-layer map (default: params ``field.potential``)
    :param resume: continue from the last checkpoint in ``out/checkpoints``
    :param device: torch device; ``"auto"`` uses CUDA when present
    :param progress: show a progress bar
    :param source: params file name for error messages
    :param record: a :class:`~herdflow.record.RecordParams`: record every evaluation's
        episodes under ``out/eval/recordings``, sampled every ``train.record_every`` steps
        (None: none)
    :return: the trained model
    """
    from herdflow.env.vec_env import HerdVecEnv

    started = time.perf_counter()
    params = apply_preset(params, source)
    learner = learner_params_from(params, source)
    stage = stage_params_from(params, source)
    total = stage.timesteps if timesteps is None else int(timesteps)
    if total < 0 or (total == 0 and stage.pretrain_steps <= 0):
        raise HerdflowError(f"timesteps: expected a positive count (0 only with pretrain_steps), got {total}")
    if stage.torch_threads is not None:
        import torch

        torch.set_num_threads(int(stage.torch_threads))
    deadline = started + stage.budget_s if stage.budget_s is not None else None
    check_demos_source(stage, source)
    from herdflow.env.config import env_params_from_params

    observation = env_params_from_params(params, source).observation.kind
    if observation != "frames" and stage.uses_demos:
        raise HerdflowError(
            f"{source}: {SECTION}.demos: demonstrations keep frames, but env.observation.kind is not "
            f"frames: set demos: none (the rule labels of {SECTION}.expert still apply)"
        )
    out = Path(out)
    checkpoints = out / "checkpoints"
    out.mkdir(parents=True, exist_ok=True)
    options = env_options(params, field, stage.max_steps)

    env = HerdVecEnv.from_options(stage.n_envs, **options)
    env.seed(stage.seed)
    observation_shape = env.observation_space.shape
    start = last_checkpoint(checkpoints) if resume else None
    if resume and start is None:
        raise HerdflowError(f"--resume: no checkpoint in {checkpoints}")
    # Every output folder exists even when the budget runs out before the first env step
    # (a slow machine spends it on demonstrations and pre-training): DVC expects them all.
    checkpoints.mkdir(exist_ok=True)
    (out / "eval").mkdir(exist_ok=True)
    kwargs = learner.herd_dqn_kwargs(demonstrations=stage.uses_demos or stage.uses_expert, observation=observation)
    # A checkpoint that does not fit is refused before minutes go into demonstrations.
    model = load_checkpoint(start, env, kwargs, device) if start is not None else None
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

        env = RuleLabels(env, _rule(stage.expert, params, source, stage.expert_roadmap_nodes))
    env = VecMonitor(env, str(out / "monitor.csv"), info_keywords=("is_success",))
    eval_env = HerdVecEnv.from_options(stage.eval_episodes, **options)
    held_out_seed = stage.seed + HELD_OUT_SEED_OFFSET
    eval_env.seed(held_out_seed)
    recorder = None
    if record is not None:
        from herdflow.env.recording import RecordingVecEnv

        record = replace(record, every=stage.record_every)  # the stage's own sampling, not record.every
        eval_env = recorder = RecordingVecEnv(eval_env, every=record.every)
    eval_env = VecMonitor(eval_env)

    if model is not None:
        model.set_env(env)  # the wrapped env (labels, monitor)
    else:
        for stale in ("learning_curve.csv", BEST_MODEL):  # a fresh run starts a fresh curve
            (out / stale).unlink(missing_ok=True)
        shutil.rmtree(out / "eval" / "recordings", ignore_errors=True)  # and fresh recordings
        model = HerdDQN(POLICY_FOR_OBSERVATION[observation], env, seed=stage.seed, device=device, **kwargs)
    if demos is not None:
        model.replay_buffer.add_demonstrations(demos)  # type: ignore[union-attr]
    formats = ["csv"]
    try:
        import tensorboard  # noqa: F401

        formats.append("tensorboard")
    except ImportError:  # optional: SB3 writes TensorBoard only when it is installed
        pass
    model.set_logger(configure(str(out / "logs"), formats))
    curve = LearningCurveCallback(out / "learning_curve.csv", started)
    resumed_best = None
    if start is not None and (out / "learning_curve.csv").exists():
        earlier = list(csv.DictReader((out / "learning_curve.csv").open(encoding="utf-8")))
        resumed_best = best_row(earlier) if (out / BEST_MODEL).exists() else None
    best = BestModelCallback(curve, out / BEST_MODEL, resumed_best)

    pretrained = 0
    if demos is not None and start is None and stage.pretrain_steps > 0:
        from herdflow.rl.bc import clone_behaviour

        while pretrained < stage.pretrain_steps and (deadline is None or time.perf_counter() < deadline):
            chunk = min(PRETRAIN_CHUNK, stage.pretrain_steps - pretrained)
            if stage.pretrain_loss == "bc":
                clone_behaviour(model, demos, chunk, rng=np.random.default_rng(stage.seed + pretrained))
            else:
                model.pretrain(chunk)
            pretrained += chunk
        curve.evaluate_now(model, eval_env, stage.eval_episodes, held_out_seed)
        best.consider(model)
        if recorder is not None:  # the pre-trained policy's episodes, as every evaluation's
            RecordEvaluationCallback(recorder, out / "eval" / "recordings", record).write(model.num_timesteps)

    # SB3 counts callback calls in vector steps: n_envs agent steps each.
    per_call = stage.n_envs
    after_eval: list[BaseCallback] = [curve, best]
    if recorder is not None:
        after_eval.append(RecordEvaluationCallback(recorder, out / "eval" / "recordings", record))
    if curriculum is not None:
        # SB3 resets the env before any callback runs: a resumed run's first episodes continue the schedule.
        curriculum.agent_steps = model.num_timesteps
    callbacks = CallbackList(
        [
            *curriculum_callbacks,
            WallClockBudget(deadline),
            StepBudget(stage.stop_steps),
            CheckpointCallback(
                max(stage.checkpoint_every // per_call, 1), str(checkpoints), name_prefix=CHECKPOINT_PREFIX
            ),
            HeldOutEvalCallback(
                eval_env,
                held_out_seed,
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
    if remaining > 0 and not stopped and (deadline is None or time.perf_counter() < deadline):
        model.learn(remaining, callback=callbacks, reset_num_timesteps=start is None, progress_bar=progress)
    learn_wall = time.perf_counter() - learn_started
    if curve.last_row is None or curve.evaluated_updates != model._n_updates:
        # The curve ends at the run's last model, so that keep: best can choose it too.
        curve.evaluate_now(model, eval_env, stage.eval_episodes, held_out_seed)
        best.consider(model)
        if recorder is not None:
            RecordEvaluationCallback(recorder, out / "eval" / "recordings", record).write(model.num_timesteps)
    stepped = model.num_timesteps - before
    last = checkpoints / f"{CHECKPOINT_PREFIX}_{model.num_timesteps}_steps.zip"
    if model.num_timesteps > 0:  # --resume continues from the very end (a periodic one may predate its gradient steps)
        with atomic_path(last) as tmp:
            model.save(tmp)
    kept = best.best if stage.keep == "best" and best.best is not None else curve.last_row
    with atomic_path(out / "model.zip") as tmp:  # an interrupted save keeps the previous model whole
        if kept is curve.last_row:
            model.save(tmp)  # SB3 appends .zip to a name without it: the temporary ends in .zip
        else:
            shutil.copyfile(out / BEST_MODEL, tmp)
    wall = time.perf_counter() - started

    rows = (
        list(csv.DictReader((out / "learning_curve.csv").open(encoding="utf-8")))
        if (out / "learning_curve.csv").exists()
        else []
    )
    summary = {
        "timesteps": int(model.num_timesteps),
        "wall_s": round(wall, 1),
        "agent_steps_per_s": round(stepped / learn_wall, 1) if stepped > 0 and learn_wall > 0 else None,
        # What ended the run: a run that budget_s stopped depends on the machine's speed.
        "stopped_by": stopped_by(model.num_timesteps, total, stage.stop_steps),
        "device": str(model.device),
        "resumed_from": start.name if start is not None else None,
        "preset": (params.get(SECTION) or {}).get("preset", "default"),
        "demonstrations": None
        if demos is None
        else {
            "source": stage.demos,
            "episodes": demos.n_episodes,
            "transitions": len(demos),
            "mean_return": round(float(demos.returns().mean()), 2) if demos.n_episodes else None,
        },
        "pretrain_steps": pretrained,
        "final_eval_success_rate": float(rows[-1]["success_rate"]) if rows else None,
        "final_eval_mean_reward": float(rows[-1]["mean_reward"]) if rows else None,
        "model": {
            "keep": stage.keep,
            "timesteps": int(kept["timesteps"]),  # the run always ends with an evaluated model
            "eval_success_rate": float(kept["success_rate"]),
            "eval_mean_reward": float(kept["mean_reward"]),
        },
        "learner": asdict(learner),
        "stage": asdict(stage),
    }
    with atomic_file(out / "train.json", "w", encoding="utf-8") as stream:
        stream.write(json.dumps(summary, indent=2) + "\n")
    env.close()
    eval_env.close()
    return model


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
    try:
        model = HerdDQN.load(
            path,
            env=env,
            device=device,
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
    for key in ("margin_loss_weight", "margin", "precision"):  # the arithmetic is this run's choice too
        setattr(model, key, kwargs[key])
    return model


def train_command(
    params: Path = typer.Option(Path("params.yaml"), "--params", help="The params file (section train, env, ...)."),
    timesteps: int = typer.Option(None, "--timesteps", help="Agent steps of training (default: train.timesteps)."),
    out: Path = typer.Option(Path("data/models/dqn"), "--out", help="Run directory."),
    field: Path = typer.Option(None, "--field", help="field.json of the three-layer map (stage field)."),
    resume: bool = typer.Option(False, "--resume", help="Continue from the last checkpoint in OUT/checkpoints."),
    device: str = typer.Option("auto", "--device", help="Torch device; auto uses CUDA when present."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
) -> None:
    """Train the DQN shepherd and write OUT/model.zip, checkpoints, logs and the learning curve."""
    settings = read_params(params)
    shadowed = preset_shadows(settings.raw)
    if shadowed:  # a user editing one of these in its section should see why it has no effect
        preset = settings.raw[SECTION]["preset"]
        # On stdout, with the progress: stderr keeps bad input to its one line.
        typer.echo(
            f"{settings.source}: {SECTION}.preset {preset} sets {', '.join(shadowed)} "
            f"(edit them in {SECTION}.presets.{preset}: the section's values are not used)"
        )
    model = train(
        settings.raw,
        out,
        timesteps=timesteps,
        field=field,
        resume=resume,
        device=device,
        progress=progress,
        source=settings.source,
        record=settings.record if settings.record.train else None,
    )
    typer.echo(f"trained {model.num_timesteps} agent steps on {model.device}: {out / 'model.zip'}")
