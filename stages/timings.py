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

from typing import Any

import typer

# The files' helpers, importable from here beside the option.
from herdflow.timings import check_timings, read_timings, write_timings  # noqa: F401

TIMINGS_HELP = (
    "Folder for the wall-clock figures (the outputs hold none, so a re-run writes the same bytes); "
    "default: none written."
)


def timings_option() -> Any:
    """The ``--timings DIR`` option every stage command takes."""
    return typer.Option(None, "--timings", metavar="DIR", help=TIMINGS_HELP)
