"""Where the stages' wall-clock figures go: their own JSON files, apart from the outputs.

A stage's outputs are the same bytes on every run of the same inputs, so that a re-run
leaves ``dvc.lock`` as it was and the stages downstream are not re-run for nothing. How
long the work took changes from run to run: it goes into a file under ``--timings DIR``
(``data/timings`` in ``dvc.yaml``), which no stage declares or depends on, and into the
command's own output line. Without ``--timings`` a command writes no such file.

::

    DIR/field/<out folder name>.json        the field search's seconds
    DIR/evaluate/<experiment>-<method>.json each cell's worker and CPU seconds
    DIR/train/<model>/seed-<seed>.json      one training run's wall time and speed
    DIR/train/runs.json                     every run of the last ``herdflow train``
    DIR/train/learning_curves.csv           its learning curves' wall times (model, seed, timesteps, wall_s)
    DIR/report.json                         the rollout time of the cells the report read
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import typer

from herdflow.atomic import atomic_file, check_writable, output_errors

TIMINGS_HELP = (
    "Folder for the wall-clock figures (the outputs hold none, so a re-run writes the same bytes); "
    "default: none written."
)


def timings_option() -> Any:
    """The ``--timings DIR`` option every stage command takes."""
    return typer.Option(None, "--timings", metavar="DIR", help=TIMINGS_HELP)


def check_timings(path: Path | None) -> None:
    """Refuse, before the work, a timings file that could not be written (None: none asked for).

    :raises OutputError: one line naming ``path``
    """
    if path is not None:
        check_writable(path, "--timings")


def write_timings(path: Path, document: dict[str, Any]) -> None:
    """Write ``document`` to the timings file ``path`` whole (its folders are created).

    :raises OutputError: one line naming ``path`` when it cannot be written
    """
    path = Path(path)
    with output_errors(path, "--timings"):
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_file(path, "w") as stream:
            stream.write(json.dumps(document, indent=2) + "\n")


def read_timings(path: Path) -> dict[str, Any]:
    """The timings file ``path`` (an empty mapping when it is missing or unreadable: timings
    are a courtesy, never an input a result depends on)."""
    try:
        document = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return {}
    return document if isinstance(document, dict) else {}
