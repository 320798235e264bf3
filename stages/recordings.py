"""Where the stages' Rerun recordings go when they are kept apart from the outputs.

A recording's bytes differ from run to run even where its episodes are the same (rerun-sdk
0.41 writes ids of its own from the clock and from random numbers: docs/recordings.md).
So that a re-run leaves ``dvc.lock`` as it was, the pipeline writes them under
``--recordings DIR`` (``data/recordings`` in ``dvc.yaml``), a folder no stage declares, as
the timings are (:mod:`stages.timings`). Without the option each command writes them beside
its outputs, as it always did::

    DIR/<experiment>-<method>/<cell>.rrd               herdflow evaluate (without the option:
                                                       OUT/<experiment>-<method>/recordings/<cell>.rrd)
    DIR/train/<model>/seed-<seed>/eval-<steps>.rrd     herdflow train (without the option:
                                                       OUT/<model>/seed-<seed>/eval/recordings/eval-<steps>.rrd)

``herdflow report --recordings DIR`` looks for a cell's recording there first, then beside
the cell (a folder written without the option).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from herdflow.atomic import check_output_dir
from herdflow.errors import OutputError

# Where evaluate's recordings go without --recordings: inside its own outputs (train's:
# herdflow.training.settings.RUN_RECORDINGS).
EVALUATE_FOLDER = "recordings"

WRITE_HELP = (
    "Folder for the Rerun recordings, apart from the outputs (their bytes differ from run to run, so the "
    "pipeline keeps them out of what DVC hashes); default: beside the outputs."
)
READ_HELP = (
    "The folder the evaluate stage wrote its recordings in (its --recordings); a cell without one there is "
    "looked for beside its metrics."
)


def recordings_option(help_text: str = WRITE_HELP) -> Any:
    """The ``--recordings DIR`` option of the commands that write or read recordings."""
    return typer.Option(None, "--recordings", metavar="DIR", help=help_text)


def evaluate_recordings(out: Path, recordings: Path | None, folder: str) -> Path:
    """The folder of one evaluate folder's recordings (``folder``: ``<experiment>-<method>``).

    :param out: the evaluate command's ``--out``
    :param recordings: its ``--recordings`` (None: beside the cells, in ``OUT/<folder>/recordings``)
    """
    return Path(recordings) / folder if recordings is not None else Path(out) / folder / EVALUATE_FOLDER


def cell_recording(eval_dir: Path, recordings: Path | None, document: dict) -> Path:
    """Where a cell's recording is: under ``recordings`` when it is there, else beside the
    cell in ``eval_dir`` (an evaluate run without ``--recordings``).

    :param eval_dir: the evaluate stage's ``--out``
    :param recordings: its ``--recordings`` (None: beside the cells only)
    :param document: the cell's document (``experiment``, ``method``, ``cell``)
    """
    folder = f"{document['experiment']}-{document['method']}"
    name = f"{document['cell']}.rrd"
    if recordings is not None and (Path(recordings) / folder / name).is_file():
        return Path(recordings) / folder / name
    return Path(eval_dir) / folder / EVALUATE_FOLDER / name


def check_recordings_dir(folder: Path, output: Path, inputs: list, writer: str) -> None:
    """Refuse, before any episode, a ``--recordings`` folder that cannot be replaced, or one
    that is, holds or lies in the output folder ``output`` (replacing one would delete the other).

    :param writer: the command that writes the folder (its marker)
    :raises OutputError: one line naming ``folder``
    """
    check_output_dir(folder, "--recordings", writer, inputs=inputs)
    where, cells = folder.resolve(), output.resolve()
    if where.is_relative_to(cells) or cells.is_relative_to(where):
        raise OutputError(str(folder), "--recordings", f"give a folder apart from the output folder {output}")
