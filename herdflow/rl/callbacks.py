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
from stable_baselines3.common.logger import (
    CSVOutputFormat,
    KVWriter,
    Logger,
    filter_excluded_keys,
    make_output_format,
)
from stable_baselines3.common.vec_env import VecEnv, VecMonitor

from herdflow.atomic import atomic_path
from herdflow.errors import FieldError, HerdflowError
from herdflow.rl.runs import StopSignals, checkpoint_name

CURVE_FIELDS = ("timesteps", "mean_reward", "std_reward", "success_rate", "mean_length")
# The columns of the curve with its wall times (a file of its own, apart from the run's outputs).
CURVE_WALL_FIELDS = (*CURVE_FIELDS, "wall_s")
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

    The curve holds no wall-clock figure, so that the same run writes the same file; the
    seconds since ``start`` of each row go to ``wall_path`` (the rows again, with a
    ``wall_s`` column), when given.

    :param path: the CSV file (created with a header if missing)
    :param start: the ``time.perf_counter()`` the rows' ``wall_s`` counts from (None: now)
    :param wall_path: the CSV of the rows with their ``wall_s`` (None: none)
    """

    def __init__(self, path: Path, start: float | None = None, wall_path: Path | None = None) -> None:
        super().__init__()
        self.path = Path(path)
        self.start = time.perf_counter() if start is None else start
        self.wall_path = Path(wall_path) if wall_path is not None else None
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
        }
        _append_row(self.path, row, CURVE_FIELDS)
        if self.wall_path is not None:
            wall = {**row, "wall_s": round(time.perf_counter() - self.start, 1)}
            _append_row(self.wall_path, wall, CURVE_WALL_FIELDS)
        self.last_row = row


def _append_row(path: Path, row: dict[str, Any], columns: tuple[str, ...]) -> None:
    """Append ``row`` to the CSV ``path``: under the file's own header when it has one (a
    resumed run's older columns stay, those it lacks are left empty), else a new header."""
    header = None
    if path.is_file() and path.stat().st_size > 0:
        with path.open(encoding="utf-8", newline="") as stream:
            header = next(csv.reader(stream), None)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a", newline="", encoding="utf-8") as stream:
        writer = csv.DictWriter(stream, fieldnames=header or list(columns), restval="", extrasaction="ignore")
        if header is None:
            writer.writeheader()
        writer.writerow(row)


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


class EpisodeMonitor(VecMonitor):
    """SB3's ``VecMonitor`` without its wall clock: an episode's info (``info["episode"]``,
    which SB3 keeps in the model's ``ep_info_buffer`` and saves with it) and its row of
    ``monitor.csv`` hold its return ``r`` and length ``l``, not SB3's ``t`` (seconds since
    the monitor started), so the same run writes the same files."""

    def step_wait(self):
        obs, rewards, dones, infos = super().step_wait()
        for info in infos:
            episode = info.get("episode")
            if isinstance(episode, dict):
                episode.pop("t", None)
        return obs, rewards, dones, infos


class EpisodeWriter:
    """The rows of ``monitor.csv`` (SB3's ``ResultsWriter`` without ``t_start`` and ``t``): a
    JSON header line, the columns ``r, l`` and the info keywords, one row per episode.

    :param path: ``monitor.csv``
    :param header: the header line's JSON
    :param extra_keys: the info keywords (columns after ``r`` and ``l``)
    :param append: continue the file under its own columns (a resumed run's) instead of
        starting it anew
    """

    def __init__(self, path: Path, header: dict[str, Any], extra_keys: tuple[str, ...], append: bool) -> None:
        path = Path(path)
        columns: list[str] | None = None
        if append and path.is_file() and path.stat().st_size > 0:
            with path.open(encoding="utf-8", newline="") as stream:
                stream.readline()  # the JSON header
                columns = next(csv.reader(stream), None)
        self.file_handler = path.open("a" if columns else "w", encoding="utf-8", newline="\n")
        fields = columns or ["r", "l", *extra_keys]
        # A column an older file has and this monitor does not fill (its t) stays empty.
        self.logger = csv.DictWriter(self.file_handler, fieldnames=fields, restval="", extrasaction="ignore")
        if not columns:
            self.file_handler.write(f"#{json.dumps(header)}\n")
            self.logger.writeheader()
        self.file_handler.flush()

    def write_row(self, epinfo: dict[str, Any]) -> None:
        """Write one episode's row."""
        self.logger.writerow({k: v for k, v in epinfo.items() if k != "t"})
        self.file_handler.flush()

    def close(self) -> None:
        """Close the file."""
        self.file_handler.close()


def episode_monitor(env: VecEnv, info_keywords: tuple[str, ...] = ()) -> VecMonitor:
    """An :class:`EpisodeMonitor` around ``env`` that writes no file yet (:func:`monitor_to`
    opens it, once the run folder exists)."""
    return EpisodeMonitor(env, None, info_keywords=info_keywords)


def monitor_to(monitor: VecMonitor, path: Path, append: bool) -> None:
    """Make ``monitor`` write its episodes to ``path``: a new file, or after a resumed run's rows.

    :param monitor: a monitor from :func:`episode_monitor`
    :param path: ``monitor.csv``
    :param append: continue the file's rows (a resumed run) instead of starting it anew
    """
    env_id = getattr(getattr(monitor.venv, "spec", None), "id", None)
    monitor.results_writer = EpisodeWriter(  # type: ignore[assignment]
        Path(path), {"env_id": str(env_id)}, tuple(monitor.info_keywords), append
    )


class SortedCSVOutputFormat(CSVOutputFormat):
    """SB3's CSV log with each new column after the others in sorted order: SB3 adds them in
    the order of a set of strings, which Python's string hashing makes differ from process to
    process, so the same run's ``progress.csv`` would not be the same bytes.

    :param filename: the CSV file
    """

    def write(self, key_values: dict[str, Any], key_excluded: dict[str, tuple[str, ...]], step: int = 0) -> None:
        new = sorted(filter_excluded_keys(key_values, key_excluded, "csv").keys() - set(self.keys))
        if new:  # SB3's own rewrite of the header and the earlier rows, in a fixed order
            self.keys.extend(new)
            self.file.seek(0)
            lines = self.file.readlines()
            self.file.seek(0)
            self.file.write(self.separator.join(self.keys) + "\n")
            for line in lines[1:]:
                self.file.write(line[:-1] + self.separator * len(new) + "\n")
        super().write(key_values, key_excluded, step)  # no new column left: it writes the row


class AppendingCSVOutputFormat(SortedCSVOutputFormat):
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


# SB3's log keys that are wall-clock figures: kept out of the run's progress.csv.
WALL_CLOCK_KEYS = ("time/fps", "time/time_elapsed")


class WithoutWallClock(KVWriter):
    """A log writer that passes every value but :data:`WALL_CLOCK_KEYS` on to ``inner``.

    :param inner: the writer (SB3's CSV log)
    """

    def __init__(self, inner: KVWriter) -> None:
        self.inner = inner

    def write(self, key_values: dict[str, Any], key_excluded: dict[str, Any], step: int = 0) -> None:
        kept = {k: v for k, v in key_values.items() if k not in WALL_CLOCK_KEYS}
        self.inner.write(kept, {k: v for k, v in key_excluded.items() if k in kept}, step)

    def close(self) -> None:
        self.inner.close()


def run_logger(folder: Path, append: bool, tensorboard: Path | None = None) -> Logger:
    """SB3's logger of a run: ``progress.csv`` (continued when ``append``) without SB3's
    wall-clock columns (:data:`WALL_CLOCK_KEYS`), and TensorBoard event files (which hold
    the time of every event) in ``tensorboard`` when TensorBoard is installed.

    :param folder: the run's ``logs`` folder (created here)
    :param append: continue a resumed run's ``progress.csv``
    :param tensorboard: the folder of the TensorBoard files, outside the run's outputs
        (None: none; each run segment writes its own)
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    csv_path = str(folder / "progress.csv")
    formats: list[KVWriter] = [
        WithoutWallClock(AppendingCSVOutputFormat(csv_path) if append else SortedCSVOutputFormat(csv_path))
    ]
    if tensorboard is not None:
        try:
            import tensorboard as _tensorboard  # noqa: F401

            Path(tensorboard).mkdir(parents=True, exist_ok=True)
            formats.append(make_output_format("tensorboard", str(tensorboard)))
        except ImportError:  # optional: SB3 writes TensorBoard only when it is installed
            pass
    return Logger(folder=str(folder), output_formats=formats)
