"""Where the stages' wall-clock figures go: their own JSON files, apart from the outputs.

A stage's outputs are the same bytes on every run of the same inputs, so that a re-run
leaves ``dvc.lock`` as it was and the stages downstream are not re-run for nothing. How
long the work took changes from run to run: it goes into a file under ``--timings DIR``
(``data/timings`` in ``dvc.yaml``), which no stage declares or depends on, and into the
command's own output line. Without ``--timings`` a command writes no such file.

::

    DIR/field/<out folder name>.json                  the field search's seconds
    DIR/evaluate/<experiment>-<method>.json           each cell's worker and CPU seconds
    DIR/train/<model>/seed-<seed>/timings.json        one training run's wall time and speed
    DIR/train/<model>/seed-<seed>/learning_curve.csv  its learning curve's wall times
    DIR/train/runs.json                               every run of the last ``herdflow train``
    DIR/train/learning_curves.csv                     its learning curves' wall times (model, seed, timesteps, wall_s)
    DIR/report.json                                   the rollout time of the cells the report read
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from herdflow.timings import read_timings, write_timings

TIMINGS_HELP = (
    "Folder for the wall-clock figures (the outputs hold none, so a re-run writes the same bytes); "
    "default: none written."
)


def timings_option() -> Any:
    """The ``--timings DIR`` option every stage command takes."""
    return typer.Option(None, "--timings", metavar="DIR", help=TIMINGS_HELP)


def evaluate_timings(timings: Path | None, folder: str) -> Path | None:
    """The timings file of the evaluate folder ``folder`` under ``--timings`` (None: none)."""
    return timings / "evaluate" / f"{folder}.json" if timings is not None else None


def write_cell_timings(path: Path, ids: list[str], seconds: dict[str, dict]) -> None:
    """Each played cell's worker and CPU seconds; the cells of the folder a command did not
    play (``--cell``) keep theirs."""
    cells = dict(read_timings(path).get("cells") or {})
    cells.update({cell_id: seconds[cell_id] for cell_id in ids if cell_id in seconds})
    write_timings(path, {"cells": cells})
