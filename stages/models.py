"""The trained models the learned shepherd's cells play: the train stage's run folders.

``herdflow evaluate --method dqn`` plays every training run of one model (``--models DIR``:
``DIR/seed-<n>/model.zip``, n in numeric order), one model file (``--model PATH``), or by
default each experiment's ``data/models/<model>`` of ``eval.dqn_models``; the report reads
the same run folders' summaries and learning curves.
"""

from __future__ import annotations

import re
from pathlib import Path

from herdflow.errors import HerdflowError
from herdflow.evaluate.seeds import ModelRun

# A training run's folder under --models: seed-<training seed>.
SEED_FOLDER = re.compile(r"^seed-(\d+)$")
MODEL_FILE = "model.zip"


def model_runs(models: Path | None, model: Path | None, option: str = "--models") -> list[ModelRun]:
    """The models of ``--models DIR`` (every ``DIR/seed-<n>/model.zip``, n in numeric order) or
    the one of ``--model PATH``.

    :param option: how errors about DIR name where it came from

    :raises HerdflowError: both or neither given, DIR not a folder or without ``seed-*``
        folders, a ``seed-*`` folder not named ``seed-<number>`` or without ``model.zip``,
        PATH not a file
    """
    if models is not None and model is not None:
        raise HerdflowError("--models and --model exclude each other: give the run folders or one model file")
    if model is not None:
        if not model.is_file():
            raise HerdflowError(
                f"--model: method dqn needs a trained model: {model} does not exist or is not a file "
                "(run `dvc repro train`, or pass --models DIR)"
            )
        return [ModelRun("model", None, model)]
    if models is None:
        raise HerdflowError(
            "method dqn needs trained models: pass --models DIR (DIR/seed-<n>/model.zip, e.g. "
            "data/models/predefined) or --model PATH, or leave dqn out of eval.methods"
        )
    if not models.is_dir():
        what = "is a file, not a folder of seed-<n> run folders" if models.exists() else "does not exist"
        raise HerdflowError(f"{option}: {models} {what} (run `dvc repro train`)")
    try:
        entries = sorted(models.iterdir())
    except OSError as exc:
        raise HerdflowError(f"{option}: {models}: cannot be read ({exc.strerror})") from None
    runs = []
    for folder in (p for p in entries if p.name.startswith("seed-")):
        match = SEED_FOLDER.match(folder.name)
        if match is None or not folder.is_dir():
            raise HerdflowError(f"{option}: {folder}: expected a run folder named seed-<number>")
        if not (folder / MODEL_FILE).is_file():
            raise HerdflowError(f"{option}: {folder}: no {MODEL_FILE} (an unfinished or failed training run?)")
        runs.append(ModelRun(folder.name, int(match.group(1)), folder / MODEL_FILE))
    if not runs:
        inner = sorted(p.name for p in entries if p.is_dir() and any(p.glob("seed-*")))
        hint = f"; give one model's folder, e.g. {models / inner[0]}" if inner else " (run `dvc repro train`)"
        raise HerdflowError(f"{option}: {models}: no seed-<n> run folders{hint}")
    return sorted(runs, key=lambda r: r.seed)


# Where the train stage writes each model's runs (data/models/<model>/seed-<n>/): the
# default of --models, with the model eval.dqn_models names for the experiment; the distill
# stage's frames students of the same models go to data/models-frames/<model>/seed-<n>/.
MODELS_DIR = Path("data/models")
MODELS_DIR_OF = {"dqn": MODELS_DIR, "dqn-frames": Path("data/models-frames")}


def runs_of_experiments(
    experiments: list[str],
    dqn_models: dict[str, str],
    models: Path | None,
    model: Path | None,
    method: str = "dqn",
) -> dict[str, list[ModelRun]]:
    """The models each experiment's dqn cells play: those of ``--models``/``--model`` for
    all, else each experiment's ``data/models/<eval.dqn_models[experiment]>/seed-<n>``.

    :raises HerdflowError: a bad folder or file (:func:`model_runs`), or an experiment that
        ``eval.dqn_models`` names no model for while neither option is given
    """
    if models is not None or model is not None:
        runs = model_runs(models, model)
        return {e: runs for e in experiments}
    plays = {}
    for experiment in experiments:
        name = dqn_models.get(experiment)
        if name is None:
            raise HerdflowError(
                f"method {method} on {experiment}: eval.dqn_models names no model for it; "
                "pass --models DIR or --model PATH"
            )
        plays[experiment] = model_runs(MODELS_DIR_OF[method] / name, None, f"eval.dqn_models.{experiment}")
    return plays
