"""Timings files: the wall-clock figures of a command, written apart from its outputs.

A command's outputs are the same bytes on every run of the same inputs; how long the work
took is not. It goes into a JSON file of its own (the stages put them under ``--timings
DIR``, :mod:`stages.timings` lists them), read back only for reports and command lines:
no result depends on one.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from herdflow.atomic import atomic_file, check_writable, output_errors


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
