"""Writing a recording to a file: the checks before a run and the write after it."""

from __future__ import annotations

import os
from pathlib import Path

from herdflow.errors import HerdflowError


def check_recording_path(path: Path, label: str) -> None:
    """Refuse, before any episode runs, a ``.rrd`` path that cannot be written.

    :param path: the recording's path
    :param label: what names the path in the message (an option name, a params key)
    """
    path = Path(path)
    if path.suffix != ".rrd":
        raise HerdflowError(f"{label}: {path}: a recording's name must end in .rrd")
    if path.is_dir():
        raise HerdflowError(f"{label}: {path} is a directory")
    # The nearest existing ancestor must be a writable directory (the rest is created).
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise HerdflowError(f"{label}: {path}: {parent} is not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise HerdflowError(f"{label}: {path}: {parent} is not writable")


def write_recording_file(path: Path, scenario, traces, field, params, label: str, episode_scenarios=None) -> None:
    """Write a recording; an OS failure (disk full, permissions) becomes a one-line error.

    :param label: what names the path in the message
    :param episode_scenarios: one map per trace when the episodes ran on maps of their own
    """
    from herdflow.record.rrd import write_recording

    try:
        write_recording(path, scenario, traces, field=field, params=params, episode_scenarios=episode_scenarios)
    except OSError as exc:
        raise HerdflowError(f"{label}: {path}: {exc.strerror or exc}") from exc


def recording_field(shepherd, scenario):
    """The potential field drawn under a recording: the one field-flow steered by, else None.

    The rule shepherds use no field, so their recordings show the map alone.
    """
    if getattr(shepherd, "name", None) != "field-flow":
        return None
    from herdflow.field.potential import PotentialField

    # FieldFlow keeps the field it built at reset per map; reuse it rather than rebuild.
    built = getattr(shepherd, "_fields", {}).get(scenario)
    return built if built is not None else PotentialField.build(scenario, shepherd.field_params)
