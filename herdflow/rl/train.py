"""Training HerdDQN on the perturbed three-layer family (issue 6, item 2; DESIGN §5–§6).

:func:`train` is the whole run behind ``herdflow train``: the environment with the domain
randomisation of DESIGN §5 (a new perturbed three-layer map every episode, 5–6 sheep,
behaviour coefficients drawn per episode), HerdDQN with the ``train`` section's
hyper-parameters, and the outputs of one run directory::

    DIR/model.zip                 the final model
    DIR/checkpoints/*.zip         periodic checkpoints (``--resume`` continues from the last)
    DIR/logs/progress.csv         SB3's training log (and TensorBoard files when installed)
    DIR/monitor.csv               one row per training episode (SB3's VecMonitor)
    DIR/learning_curve.csv        periodic evaluation on held-out seeds (``dvc plots``)
    DIR/eval/evaluations.npz      the same evaluations, per episode (SB3's EvalCallback)
    DIR/eval/recordings/eval-<steps>.rrd  each evaluation's episodes as one Rerun recording
                                  (``record`` section; none with ``record.train: false``)
    DIR/train.json                the run's summary (``dvc metrics``)

The replay buffer is not checkpointed (0.7 GB); a resumed run refills it for
``learning_starts`` steps before updating again.
"""

from __future__ import annotations

import csv
import json
import re
import shutil
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, CheckpointCallback, EvalCallback
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import VecMonitor

from herdflow.errors import HerdflowError
from herdflow.params import dataclass_from_section
from herdflow.rl.config import SECTION, STAGE_KEYS, learner_params_from
from herdflow.rl.dqn import HerdDQN

CHECKPOINT_PREFIX = "herd_dqn"
# Evaluation episodes use seeds this far from the training seed: never seen in training.
HELD_OUT_SEED_OFFSET = 1_000_000
CURVE_FIELDS = ("timesteps", "mean_reward", "std_reward", "success_rate", "mean_length", "wall_s")


@dataclass(frozen=True)
class TrainStageParams:
    """The run's budget and bookkeeping (section ``train``; the learner's keys are in
    :class:`herdflow.rl.config.LearnerParams`).

    :param timesteps: agent steps of training, all environments together
    :param seed: seed of the networks, the replay sampling and the training episodes
    :param n_envs: training episodes stepped together (one batched simulator)
    :param checkpoint_every: agent steps between checkpoints
    :param eval_every: agent steps between evaluations on held-out seeds
    :param eval_episodes: episodes per evaluation (stepped together)
    :param max_steps: episode limit in simulation steps (None: each map's own, 11 000 on
        the three-layer maps)
    """

    timesteps: int = 20_000
    seed: int = 0
    n_envs: int = 4
    checkpoint_every: int = 5_000
    eval_every: int = 5_000
    eval_episodes: int = 4
    max_steps: int | None = None


def stage_params_from(params: dict, source: str = "params.yaml") -> TrainStageParams:
    """The stage part of section ``train``."""
    data = {k: v for k, v in (params.get(SECTION) or {}).items() if k in STAGE_KEYS}
    return dataclass_from_section(TrainStageParams, data, source, SECTION)


def env_options(params: dict, field: str | Path | None, max_steps: int | None = None) -> dict[str, Any]:
    """HerdVecEnv options of the training distribution (DESIGN §5, domain randomisation)."""
    options: dict[str, Any] = dict(family="three-layer", perturb=True, randomize_coefficients=True, params=params,
                                   max_steps=max_steps)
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

    def __init__(self, path: Path) -> None:
        super().__init__()
        self.path = path
        self.start = time.perf_counter()

    def _on_step(self) -> bool:
        parent = self.parent
        assert isinstance(parent, EvalCallback)
        lengths = parent.evaluations_length[-1] if parent.evaluations_length else [np.nan]
        successes = parent.evaluations_successes[-1] if parent.evaluations_successes else [np.nan]
        results = parent.evaluations_results[-1]
        row = {"timesteps": self.num_timesteps, "mean_reward": round(float(np.mean(results)), 4),
               "std_reward": round(float(np.std(results)), 4), "success_rate": round(float(np.mean(successes)), 4),
               "mean_length": round(float(np.mean(lengths)), 1), "wall_s": round(time.perf_counter() - self.start, 1)}
        new = not self.path.exists()
        with self.path.open("a", newline="", encoding="utf-8") as stream:
            writer = csv.DictWriter(stream, fieldnames=CURVE_FIELDS)
            if new:
                writer.writeheader()
            writer.writerow(row)
        return True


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
        path = self.folder / f"eval-{self.num_timesteps:09d}.rrd"
        try:
            self.recorder.write(path, self.record_params)
        except OSError as exc:  # disk full, permissions: one line from the CLI, not a traceback
            raise HerdflowError(f"{path}: cannot write the evaluation's recording: {exc.strerror or exc}") from exc
        return True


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
        episodes under ``out/eval/recordings`` (None: none)
    :return: the trained model
    """
    from herdflow.env.vec_env import HerdVecEnv

    learner = learner_params_from(params, source)
    stage = stage_params_from(params, source)
    total = stage.timesteps if timesteps is None else int(timesteps)
    if total <= 0:
        raise HerdflowError(f"timesteps: expected a positive count, got {total}")
    out = Path(out)
    checkpoints = out / "checkpoints"
    out.mkdir(parents=True, exist_ok=True)
    options = env_options(params, field, stage.max_steps)

    env = HerdVecEnv(stage.n_envs, **options)
    env.seed(stage.seed)
    env = VecMonitor(env, str(out / "monitor.csv"), info_keywords=("is_success",))
    eval_env = HerdVecEnv(stage.eval_episodes, **options)
    eval_env.seed(stage.seed + HELD_OUT_SEED_OFFSET)
    recorder = None
    if record is not None:
        from herdflow.env.recording import RecordingVecEnv

        eval_env = recorder = RecordingVecEnv(eval_env, every=record.every)
    eval_env = VecMonitor(eval_env)

    start = last_checkpoint(checkpoints) if resume else None
    if resume and start is None:
        raise HerdflowError(f"--resume: no checkpoint in {checkpoints}")
    if start is not None:
        model = HerdDQN.load(start, env=env, device=device)
    else:
        for stale in ("learning_curve.csv",):  # a fresh run starts a fresh curve
            (out / stale).unlink(missing_ok=True)
        shutil.rmtree(out / "eval" / "recordings", ignore_errors=True)  # and fresh recordings
        model = HerdDQN("NoisyCnnPolicy", env, seed=stage.seed, device=device, **learner.herd_dqn_kwargs())
    formats = ["csv"]
    try:
        import tensorboard  # noqa: F401

        formats.append("tensorboard")
    except ImportError:  # optional: SB3 writes TensorBoard only when it is installed
        pass
    model.set_logger(configure(str(out / "logs"), formats))

    # SB3 counts callback calls in vector steps: n_envs agent steps each.
    per_call = stage.n_envs
    after_eval: list[BaseCallback] = [LearningCurveCallback(out / "learning_curve.csv")]
    if recorder is not None:
        after_eval.append(RecordEvaluationCallback(recorder, out / "eval" / "recordings", record))
    callbacks = CallbackList([
        CheckpointCallback(max(stage.checkpoint_every // per_call, 1), str(checkpoints), name_prefix=CHECKPOINT_PREFIX),
        EvalCallback(eval_env, n_eval_episodes=stage.eval_episodes, eval_freq=max(stage.eval_every // per_call, 1),
                     log_path=str(out / "eval"), deterministic=True, callback_after_eval=CallbackList(after_eval)),
    ])
    remaining = max(total - model.num_timesteps, 0)
    started = time.perf_counter()
    model.learn(remaining, callback=callbacks, reset_num_timesteps=start is None, progress_bar=progress)
    wall = time.perf_counter() - started
    model.save(out / "model.zip")

    curve = list(csv.DictReader((out / "learning_curve.csv").open(encoding="utf-8"))) \
        if (out / "learning_curve.csv").exists() else []
    summary = {
        "timesteps": int(model.num_timesteps),
        "wall_s": round(wall, 1),
        "agent_steps_per_s": round(remaining / wall, 1) if wall > 0 else None,
        "device": str(model.device),
        "resumed_from": start.name if start is not None else None,
        "final_eval_success_rate": float(curve[-1]["success_rate"]) if curve else None,
        "final_eval_mean_reward": float(curve[-1]["mean_reward"]) if curve else None,
        "learner": asdict(learner),
        "stage": asdict(stage),
    }
    (out / "train.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    env.close()
    eval_env.close()
    return model
