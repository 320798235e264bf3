"""The SB3 pieces of a training run (``herdflow train``): its callbacks and the logs a
resumed run continues.

* :class:`StepBudget`, :class:`WallClockBudget` and :class:`StopOnRequest` end ``learn``
  at ``stop_steps``, at the wall-clock deadline, or on SIGINT/SIGTERM
  (:class:`herdflow.rl.runs.StopSignals`);
* :class:`RunCheckpoints` saves the run's periodic checkpoints, whole or not at all;
* :class:`HeldOutEvalCallback` evaluates on the same held-out episodes every time, and
  after each evaluation :class:`LearningCurveCallback`, :class:`BestModelCallback` and
  :class:`RecordEvaluationCallback` append the curve's row, keep the best model and write
  the evaluation's recording;
* :func:`episode_monitor` and :func:`run_logger` write ``monitor.csv`` and
  ``logs/progress.csv``, appending to a resumed run's rows instead of replacing them.
"""

from __future__ import annotations

import csv
import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, EvalCallback
from stable_baselines3.common.logger import CSVOutputFormat, KVWriter, Logger, make_output_format
from stable_baselines3.common.monitor import ResultsWriter
from stable_baselines3.common.vec_env import VecEnv, VecMonitor

from herdflow.atomic import atomic_path
from herdflow.errors import FieldError, HerdflowError
from herdflow.rl.runs import StopSignals, checkpoint_name

CURVE_FIELDS = ("timesteps", "mean_reward", "std_reward", "success_rate", "mean_length", "wall_s")
# SB3's EvalCallback writes eval/evaluations.npz under these keys.
EVALUATION_KEYS = ("timesteps", "results", "ep_lengths", "successes")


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


class StopOnRequest(BaseCallback):
    """Stops ``learn`` after the agent step during which a stop was requested (a signal).

    :param stop: the run's :class:`~herdflow.rl.runs.StopSignals`
    """

    def __init__(self, stop: StopSignals) -> None:
        super().__init__()
        self.stop = stop

    def _on_step(self) -> bool:
        return not self.stop.requested


class RunCheckpoints(BaseCallback):
    """Saves the model every ``every`` calls as ``folder/herd_dqn_<run id>_<steps>_steps.zip``.

    Unlike SB3's ``CheckpointCallback`` the file appears whole or not at all, so a run killed
    while saving leaves its previous checkpoint the last one ``--resume`` finds.

    :param every: callback calls (vector steps) between two checkpoints
    :param folder: the run's ``checkpoints`` folder (it exists)
    :param run_id: the run's id, in every checkpoint's name
    """

    def __init__(self, every: int, folder: Path, run_id: str) -> None:
        super().__init__()
        self.every = max(int(every), 1)
        self.folder = Path(folder)
        self.run_id = run_id

    def _on_step(self) -> bool:
        if self.n_calls % self.every == 0:
            save_checkpoint(self.model, self.folder, self.run_id)
        return True


def save_checkpoint(model, folder: Path, run_id: str) -> Path:
    """Save ``model`` as run ``run_id``'s checkpoint at its agent-step count, atomically; return the path."""
    path = Path(folder) / checkpoint_name(run_id, model.num_timesteps)
    with atomic_path(path) as tmp:  # SB3 appends .zip to a name without it: the temporary ends in .zip
        model.save(tmp)
    return path


class LearningCurveCallback(BaseCallback):
    """After each evaluation of its parent ``EvalCallback``, appends one row to a CSV.

    :param path: the CSV file (created with a header if missing)
    :param start: the ``time.perf_counter()`` the rows' ``wall_s`` counts from (None: now)
    """

    def __init__(self, path: Path, start: float | None = None) -> None:
        super().__init__()
        self.path = Path(path)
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

        :param model: the model to evaluate
        :param eval_env: the evaluation environment (a VecEnv)
        :param episodes: episodes to play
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
        """Append the row of one evaluation: its episodes' returns, lengths and successes."""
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


def earlier_evaluations(path: Path, episodes: int) -> dict[str, list] | None:
    """A resumed run's earlier evaluations (``eval/evaluations.npz``), for
    :class:`HeldOutEvalCallback` to go on from (None when there are none).

    :param path: the ``evaluations.npz`` file
    :param episodes: this run's episodes per evaluation
    :raises HerdflowError: for a file that cannot be read, or whose evaluations played
        another number of episodes (one file cannot hold both)
    """
    path = Path(path)
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            found = {key: data[key].tolist() for key in EVALUATION_KEYS if key in data}
    except (OSError, ValueError, KeyError) as exc:
        raise HerdflowError(f"{path}: --resume: cannot read the run's earlier evaluations: {exc}") from exc
    results = found.get("results", [])
    if results and len(results[0]) != episodes:
        raise FieldError(
            str(path),
            "train.eval_episodes",
            f"the run's earlier evaluations played {len(results[0])} episodes each, this run {episodes}: "
            "resume with the same eval_episodes (its curve's points compare only then)",
        )
    return found


class HeldOutEvalCallback(EvalCallback):
    """SB3's ``EvalCallback`` that plays the same held-out episodes at every evaluation.

    The evaluation env is re-seeded before each evaluation, so two points of the learning
    curve differ by the model only, and the best of them (:class:`BestModelCallback`) is
    picked on equal terms.

    :param eval_env: the evaluation environment (a VecEnv)
    :param seed: the held-out episodes' seed
    :param earlier: a resumed run's earlier evaluations (:func:`earlier_evaluations`), kept
        in ``evaluations.npz`` before this run's
    :param kwargs: ``EvalCallback``'s other parameters
    """

    def __init__(self, eval_env, seed: int, earlier: dict[str, list] | None = None, **kwargs: Any) -> None:
        super().__init__(eval_env, **kwargs)
        self.seed = seed
        if earlier:
            self.evaluations_timesteps = list(earlier.get("timesteps", []))
            self.evaluations_results = list(earlier.get("results", []))
            self.evaluations_length = list(earlier.get("ep_lengths", []))
            self.evaluations_successes = list(earlier.get("successes", []))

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
    (traced by a :class:`~herdflow.record.vec_env.RecordingVecEnv`) as ``eval-<steps>.rrd``.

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


def episode_monitor(env: VecEnv, info_keywords: tuple[str, ...] = ()) -> VecMonitor:
    """SB3's ``VecMonitor`` around ``env`` that writes no file yet (:func:`monitor_to` opens it,
    once the run folder exists)."""
    return VecMonitor(env, None, info_keywords=info_keywords)


def monitor_to(monitor: VecMonitor, path: Path, append: bool) -> None:
    """Make ``monitor`` write its episodes to ``path``: a new file, or after a resumed run's rows.

    An appended file keeps its header, whose ``t_start`` the rows' ``t`` counts from: the
    monitor counts from it too, so ``t`` stays the seconds since the run first started.

    :param monitor: a monitor from :func:`episode_monitor`
    :param path: ``monitor.csv``
    :param append: continue the file's rows (a resumed run) instead of starting it anew
    """
    path = Path(path)
    if append and path.is_file() and path.stat().st_size > 0:
        with path.open(encoding="utf-8") as stream:
            first = stream.readline()
        try:
            monitor.t_start = float(json.loads(first[1:])["t_start"])
        except (ValueError, KeyError, TypeError):  # a header SB3 did not write: keep this run's own clock
            pass
        monitor.results_writer = ResultsWriter(str(path), extra_keys=monitor.info_keywords, override_existing=False)
        return
    env_id = getattr(getattr(monitor.venv, "spec", None), "id", None)
    monitor.results_writer = ResultsWriter(
        str(path), header={"t_start": monitor.t_start, "env_id": str(env_id)}, extra_keys=monitor.info_keywords
    )


class AppendingCSVOutputFormat(CSVOutputFormat):
    """SB3's CSV log that continues an existing file (its header's columns, then new rows)
    instead of truncating it; a missing or empty file starts as SB3's own.

    :param filename: the CSV file
    """

    def __init__(self, filename: str) -> None:
        if not os.path.isfile(filename) or os.path.getsize(filename) == 0:
            super().__init__(filename)
            return
        # "r+", not "a": SB3 rewrites the header in place when a new column appears, and a
        # file opened for appending writes at its end whatever the position.
        self.file = open(filename, "r+")
        header = self.file.readline().rstrip("\n")
        self.keys = header.split(",") if header else []
        self.separator = ","
        self.quotechar = '"'
        self.file.seek(0, os.SEEK_END)


def run_logger(folder: Path, append: bool) -> Logger:
    """SB3's logger of a run: ``progress.csv`` (continued when ``append``), and TensorBoard
    event files when TensorBoard is installed (each run segment writes its own).

    :param folder: the run's ``logs`` folder (created here)
    :param append: continue a resumed run's ``progress.csv``
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    csv_path = str(folder / "progress.csv")
    formats: list[KVWriter] = [AppendingCSVOutputFormat(csv_path) if append else CSVOutputFormat(csv_path)]
    try:
        import tensorboard  # noqa: F401

        formats.append(make_output_format("tensorboard", str(folder)))
    except ImportError:  # optional: SB3 writes TensorBoard only when it is installed
        pass
    return Logger(folder=str(folder), output_formats=formats)
