"""Writing a recording to a file: the checks before a run and the write after it."""

from __future__ import annotations

from pathlib import Path

from herdflow.atomic import check_writable
from herdflow.errors import OutputError


def check_recording_path(path: Path, label: str) -> None:
    """Refuse, before any episode runs, a ``.rrd`` path that cannot be written.

    :param path: the recording's path
    :param label: what names the path in the message (an option name, a params key)
    :raises OutputError: for a name not ending in ``.rrd``, or a path
        :func:`herdflow.atomic.check_writable` refuses
    """
    path = Path(path)
    if path.suffix != ".rrd":
        raise OutputError(str(path), label, "a recording's name must end in .rrd")
    check_writable(path, label)


def write_recording_file(path: Path, scenario, traces, field, params, label: str, episode_scenarios=None) -> None:
    """Write a recording; an OS failure (disk full, permissions) becomes a one-line error.

    :param label: what names the path in the message
    :param episode_scenarios: one map per trace when the episodes ran on maps of their own
    """
    from herdflow.record.rrd import write_recording

    try:
        write_recording(path, scenario, traces, field=field, params=params, episode_scenarios=episode_scenarios)
    except OSError as exc:
        raise OutputError(str(path), label, f"cannot write it: {exc.strerror or exc}") from exc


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
