"""Model files: a zip of JSON settings and torch tensors, read without running code from the file.

A model ``.zip`` (SB3's format, which :class:`~herdflow.rl.dqn.HerdDQN` keeps) holds:

- ``data``: SB3's JSON of the learner's settings. SB3 stores a value that JSON cannot
  represent (the policy and replay classes, the spaces, ``train_freq``, the schedules, the
  last observations) as ``{":type:": ..., ":serialized:": base64 pickle, ...}``, next to
  some readable attributes of it; SB3's own ``load`` unpickles those values, which runs
  whatever code the file carries.
- :data:`SETTINGS_ENTRY` (``herdflow.json``): the same pickled values as plain JSON,
  written by ``HerdDQN.save`` (classes by name, spaces by type, dtype, shape and bounds).
- ``policy.pth``, ``policy.optimizer.pth``, ``pytorch_variables.pth``: torch tensors.

Loading (:func:`safe_replacements`, used by ``HerdDQN.load``) never decodes a
``:serialized:`` value: each is replaced by a value rebuilt from plain JSON, and SB3's
loader, given those replacements as its ``custom_objects``, takes them instead of
unpickling; it reads a copy of the file with the pickles removed (:func:`without_pickles`).
The tensors are read with ``torch.load(weights_only=True)``, which refuses anything but
tensors and plain containers. Classes are only ever looked up by name in fixed
tables (the policies of ``HerdDQN.policy_aliases``, :data:`REPLAY_BUFFERS`).

A file without ``herdflow.json`` (SB3's own ``save``, or herdflow before it wrote one) is
rebuilt from the readable attributes SB3 writes beside each pickled value: a class from its
``__module__`` and the names of its methods; a ``Box`` from ``dtype``, ``_shape`` and the
printed ``low``/``high`` (numpy elides large arrays with ``...``: such a bound is taken as
constant only when every printed number is the same, as the env's 0..255 frames are); a
``Discrete`` from ``n`` and ``start``. SB3 keeps nothing readable of ``train_freq``: such a
file loads for acting with the constructor's value, and is refused for training on (an
``env`` given) unless ``train_freq`` is passed. Anything else that cannot be rebuilt is
refused with one :class:`~herdflow.errors.FieldError` line.
"""

from __future__ import annotations

import inspect
import io
import json
import math
import os
import pathlib
import re
import zipfile
from collections import deque
from collections.abc import Collection, Mapping
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3 import DQN
from stable_baselines3.common.buffers import DictReplayBuffer, ReplayBuffer
from stable_baselines3.common.save_util import open_path
from stable_baselines3.common.type_aliases import TrainFreq, TrainFrequencyUnit

from herdflow.errors import FieldError, HerdflowError
from herdflow.rl.buffers import DemoPrioritizedReplayBuffer, PrioritizedReplayBuffer, TeacherReplayBuffer

#: The zip entry with herdflow's plain-JSON copy of the settings SB3 pickles.
SETTINGS_ENTRY = "herdflow.json"
#: Its layout; a reader refuses a newer one rather than guess at it.
SETTINGS_FORMAT = 1
#: SB3's marker of a pickled value in ``data`` (its ``json_to_data`` decodes these).
SERIALIZED = ":serialized:"
#: The replay classes a model file may name (by these names only).
REPLAY_BUFFERS: dict[str, type[ReplayBuffer]] = {
    cls.__name__: cls
    for cls in (
        ReplayBuffer,
        DictReplayBuffer,
        PrioritizedReplayBuffer,
        DemoPrioritizedReplayBuffer,
        TeacherReplayBuffer,
    )
}
# Pickled by SB3, rebuilt by the learner's own _setup_model from plain settings: a placeholder will do.
REBUILT_ON_SETUP = ("lr_schedule", "exploration_schedule", "beta_schedule")
# The run's last observations: a loaded model resets its env before it steps again (SB3
# itself drops them when an env is given), so they are not restored.
RUN_STATE = ("_last_obs", "_last_episode_starts", "_last_original_obs")
# The windows of the logged episode statistics: restored from herdflow.json, else empty.
EPISODE_BUFFERS = ("ep_info_buffer", "ep_success_buffer")
# Read before SB3 applies the caller's keyword arguments: these cannot be replaced by one.
READ_BEFORE_KWARGS = ("policy_class", "observation_space", "action_space")
# numpy dtype kinds a space may have: unsigned, signed, float, bool.
SPACE_DTYPE_KINDS = "uifb"
# SB3's str() of a method in a class's readable attributes: "<function Class.method at 0x...>"
# (the address is left out of the files herdflow writes: :func:`reproducible_zip`).
METHOD_REPR = re.compile(r"<function ([\w.<>]+)\.\w+(?: at 0x[0-9a-fA-F]+)?>")
# An object's address in SB3's readable attributes (" at 0x7f...>"): another one every process.
OBJECT_ADDRESS = re.compile(rb" at 0x[0-9a-fA-F]+>")
# The date and time of every entry of a zip herdflow writes (zip's earliest: no clock in the file).
ZIP_DATE_TIME = (1980, 1, 1, 0, 0, 0)
# The space types SB3 writes in ":type:".
BOX_TYPES = ("<class 'gymnasium.spaces.box.Box'>",)
DISCRETE_TYPES = ("<class 'gymnasium.spaces.discrete.Discrete'>",)


def source_name(path: str | os.PathLike | io.BufferedIOBase) -> str:
    """How error messages name a model file: the path as given, or ``<model>`` for a stream."""
    return str(path) if isinstance(path, (str, os.PathLike)) else "<model>"


def read_model_bytes(path: str | os.PathLike | io.BufferedIOBase) -> bytes:
    """The bytes of a model file, read once (every later step reads this copy, never the file again).

    :param path: the ``.zip`` (SB3 also tries ``PATH.zip`` when ``PATH`` does not exist) or an open binary stream
    """
    stream = open_path(pathlib.Path(path) if isinstance(path, os.PathLike) else path, "r", verbose=0, suffix="zip")
    try:
        return stream.read()
    finally:
        if isinstance(path, (str, os.PathLike)):
            stream.close()


def read_entries(contents: bytes, source: str) -> tuple[dict[str, Any], dict[str, Any]]:
    """SB3's ``data`` JSON and herdflow's settings (``{}`` when the file has none), both as plain JSON.

    :param contents: the model file's bytes
    :param source: the file's name in error messages
    :raises HerdflowError: when the file is not a zip
    :raises FieldError: when ``data`` is missing or an entry is not a JSON object
    """
    try:
        with zipfile.ZipFile(io.BytesIO(contents)) as archive:
            names = set(archive.namelist())
            if "data" not in names:
                raise FieldError(source, "data", "missing: not a model file (a zip of JSON settings and torch tensors)")
            data = _json_object(archive.read("data"), source, "data")
            settings = {}
            if SETTINGS_ENTRY in names:
                settings = _json_object(archive.read(SETTINGS_ENTRY), source, SETTINGS_ENTRY)
    except zipfile.BadZipFile:
        raise HerdflowError(f"{source}: not a zip file (a model is a zip of JSON settings and torch tensors)") from None
    version = settings.get("format", SETTINGS_FORMAT)
    if version != SETTINGS_FORMAT:
        raise FieldError(source, f"{SETTINGS_ENTRY}.format", f"{version!r}: herdflow reads format {SETTINGS_FORMAT}")
    return data, settings


def _json_object(raw: bytes, source: str, entry: str) -> dict[str, Any]:
    try:
        value = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FieldError(source, entry, f"not valid JSON ({exc})") from None
    if not isinstance(value, dict):
        raise FieldError(source, entry, "expected a JSON object")
    return value


def is_serialized(value: Any) -> bool:
    """Whether SB3's ``json_to_data`` would unpickle this top-level ``data`` value (the same test it makes)."""
    return isinstance(value, dict) and SERIALIZED in value.keys()


def safe_replacements(
    data: Mapping[str, Any],
    settings: Mapping[str, Any],
    source: str,
    policies: Mapping[str, type],
    given: Collection[str] = (),
    replaced: Collection[str] = (),
    for_training: bool = False,
) -> dict[str, Any]:
    """A plain value for every pickled value of ``data``: SB3's ``custom_objects``, so that it decodes none.

    :param data: the file's ``data`` JSON (:func:`read_entries`)
    :param settings: the file's ``herdflow.json`` (``{}``: rebuild from the readable attributes)
    :param source: the file's name in error messages
    :param policies: the policy classes a file may name (alias -> class)
    :param given: the settings the caller passes as keyword arguments (SB3 sets them after it
        has read the file, so they stand in for all but :data:`READ_BEFORE_KWARGS`)
    :param replaced: the values the caller's ``custom_objects`` replace (none is rebuilt here)
    :param for_training: an env is given, so the learner's training settings must be known
    :raises FieldError: for a pickled value that cannot be rebuilt from plain JSON
    """
    replacements: dict[str, Any] = {}
    for key, value in data.items():
        if not is_serialized(value) or key in replaced:
            continue
        if key in given and key not in READ_BEFORE_KWARGS:
            replacements[key] = None  # the caller's value replaces it before anything reads it
        elif key in REBUILT_ON_SETUP or key in RUN_STATE:
            replacements[key] = None
        elif key in EPISODE_BUFFERS:
            replacements[key] = _episode_buffer(settings.get(key), data.get("_stats_window_size"))
        elif key == "policy_class":
            replacements[key] = _class(key, settings, value, policies, source)
        elif key == "replay_buffer_class":
            replacements[key] = _class(key, settings, value, REPLAY_BUFFERS, source)
        elif key in ("observation_space", "action_space"):
            replacements[key] = _space(key, settings, value, source)
        elif key == "train_freq":
            replacements[key] = _train_freq(settings.get(key), source, for_training)
        else:
            raise FieldError(
                source,
                f"data.{key}",
                f"kept only in pickled form ({value.get(':type:', 'unknown type')}), which herdflow never loads: "
                "a model file must be JSON settings and torch tensors",
            )
    return replacements


def _class(key: str, settings: Mapping[str, Any], value: Mapping[str, Any], table: Mapping[str, type], source: str):
    name = settings.get(key)
    if isinstance(name, str) and name in table:
        return table[name]
    if name is not None:
        raise FieldError(source, f"{SETTINGS_ENTRY}.{key}", f"{name!r} is not one of {', '.join(sorted(table))}")
    # No herdflow.json: the class's module and the class name in its methods' printed names.
    module = value.get("__module__")
    printed = (METHOD_REPR.fullmatch(text) for text in value.values() if isinstance(text, str))
    owners = {match.group(1) for match in printed if match}
    found = {cls for cls in table.values() if cls.__module__ == module and cls.__qualname__ in owners}
    if len(found) != 1:
        raise FieldError(
            source,
            f"data.{key}",
            f"kept only in pickled form, and its readable attributes name none of {', '.join(sorted(table))}",
        )
    return found.pop()


def _space(key: str, settings: Mapping[str, Any], value: Mapping[str, Any], source: str) -> spaces.Space:
    entry = settings.get(key)
    try:
        if entry is not None:
            return space_from_json(entry)
        return space_from_readable(value)
    except (KeyError, TypeError, ValueError) as exc:
        where = f"{SETTINGS_ENTRY}.{key}" if entry is not None else f"data.{key}"
        detail = str(exc) if not isinstance(exc, KeyError) else f"no {exc}"
        raise FieldError(source, where, f"cannot be rebuilt from plain JSON ({detail})") from None


def _train_freq(entry: Any, source: str, for_training: bool) -> TrainFreq:
    if entry is None:
        if for_training:
            raise FieldError(
                source,
                "data.train_freq",
                "kept only in pickled form (a file without herdflow.json), which herdflow never loads: "
                "pass train_freq to train on it",
            )
        # Acting does not use it; the constructor's value keeps _setup_model content.
        return TrainFreq(inspect.signature(DQN.__init__).parameters["train_freq"].default, TrainFrequencyUnit.STEP)
    if not (isinstance(entry, list) and len(entry) == 2 and _is_count(entry[0]) and isinstance(entry[1], str)):
        raise FieldError(source, f"{SETTINGS_ENTRY}.train_freq", f"expected [frequency, unit], got {entry!r}")
    try:
        return TrainFreq(entry[0], TrainFrequencyUnit(entry[1]))
    except ValueError:
        raise FieldError(source, f"{SETTINGS_ENTRY}.train_freq", f"unknown unit {entry[1]!r}") from None


def _episode_buffer(entry: Any, window: Any) -> deque | None:
    if not isinstance(entry, list) or not _is_count(window):
        return None  # SB3 starts an empty window when learning starts
    return deque(entry, maxlen=window)


def _is_count(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool) and value >= 0


# --------------------------------------------------------------------------- spaces as JSON


def space_to_json(space: spaces.Space) -> dict[str, Any] | None:
    """A ``Box`` or ``Discrete`` as plain JSON (None for other spaces: they are not written)."""
    if isinstance(space, spaces.Box):
        return {
            "type": "Box",
            "dtype": space.dtype.name,
            "shape": list(space.shape),
            "low": _bound_to_json(space.low),
            "high": _bound_to_json(space.high),
        }
    if isinstance(space, spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n), "start": int(space.start), "dtype": space.dtype.name}
    return None


def space_from_json(entry: Mapping[str, Any]) -> spaces.Space:
    """The space :func:`space_to_json` wrote.

    :raises KeyError, TypeError, ValueError: on anything else
    """
    kind = entry["type"]
    dtype = _space_dtype(entry["dtype"])
    if kind == "Box":
        shape = _shape(entry["shape"])
        low, high = (_bound_from_json(entry[side], shape, dtype) for side in ("low", "high"))
        return spaces.Box(low=low, high=high, shape=shape, dtype=dtype)
    if kind == "Discrete":
        return _discrete(entry["n"], entry.get("start", 0), dtype)
    raise ValueError(f"unknown space type {kind!r}")


def space_from_readable(value: Mapping[str, Any]) -> spaces.Space:
    """A ``Box`` or ``Discrete`` from the readable attributes SB3 writes beside its pickle of it.

    :raises KeyError, TypeError, ValueError: when they do not give the space
    """
    kind = value.get(":type:")
    dtype = _space_dtype(value["dtype"])
    if kind in BOX_TYPES:
        shape = _shape(value["_shape"])
        low, high = (_printed_bound(value[side], shape, dtype) for side in ("low", "high"))
        # numpy prints floats to 8 digits, each array in its own format: a bound equal to the
        # other side can come back a rounding below it.
        return spaces.Box(low=low, high=np.maximum(low, high), shape=shape, dtype=dtype)
    if kind in DISCRETE_TYPES:
        return _discrete(value["n"], value.get("start", 0), dtype)
    raise ValueError(f"a {kind} is not rebuilt (a Box or a Discrete is)")


def _space_dtype(name: Any) -> np.dtype:
    if not isinstance(name, str):
        raise TypeError(f"dtype {name!r} is not a name")
    dtype = np.dtype(name)
    if dtype.kind not in SPACE_DTYPE_KINDS:
        raise ValueError(f"dtype {name!r} is not a number type")
    return dtype


def _shape(value: Any) -> tuple[int, ...]:
    if not (isinstance(value, list) and all(_is_count(n) for n in value)):
        raise ValueError(f"shape {value!r} is not a list of sizes")
    return tuple(value)


def _discrete(n: Any, start: Any, dtype: np.dtype) -> spaces.Discrete:
    # SB3 writes numpy integers with str(): "8".
    count, first = (int(x) if isinstance(x, (int, str)) and not isinstance(x, bool) else None for x in (n, start))
    if count is None or first is None or count < 1:
        raise ValueError(f"n {n!r}, start {start!r}: expected integers, n >= 1")
    return spaces.Discrete(count, start=first, dtype=dtype)


# Non-finite numbers are written as these strings: herdflow.json stays standard JSON.
NON_FINITE = {"inf": math.inf, "-inf": -math.inf, "nan": math.nan}


def _number_to_json(x: Any) -> int | float | str:
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    x = float(x)
    if math.isnan(x):
        return "nan"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return x


def _bound_to_json(bound: np.ndarray) -> Any:
    flat = bound.ravel()
    if flat.size and np.array_equal(flat, np.full_like(flat, flat[0]), equal_nan=flat.dtype.kind == "f"):
        return _number_to_json(flat[0])  # one number for a constant bound (84x84 frames: not 28 224)
    return [_number_to_json(x) for x in flat]


def _number_from_json(x: Any) -> float:
    if isinstance(x, str):
        if x not in NON_FINITE:
            raise ValueError(f"bound {x!r} is not a number")
        return NON_FINITE[x]
    if isinstance(x, (bool, int, float)):
        return float(x)
    raise TypeError(f"bound {x!r} is not a number")


def _bound_from_json(value: Any, shape: tuple[int, ...], dtype: np.dtype) -> np.ndarray:
    if not isinstance(value, list):
        return np.full(shape, _number_from_json(value)).astype(dtype)
    numbers = np.array([_number_from_json(x) for x in value])
    if numbers.size != math.prod(shape):
        raise ValueError(f"{numbers.size} bounds for shape {shape}")
    return numbers.reshape(shape).astype(dtype)


def _printed_bound(text: Any, shape: tuple[int, ...], dtype: np.dtype) -> np.ndarray:
    """A bound from numpy's ``str`` of it, e.g. ``"[[0 0 ... 0]\\n ...]"`` or ``"[-inf -inf]"``."""
    if not isinstance(text, str):
        raise TypeError(f"bound {text!r} is not printed numbers")
    tokens = text.replace("[", " ").replace("]", " ").split()
    elided = "..." in tokens
    numbers = np.array([_printed_number(t) for t in tokens if t != "..."])
    if elided:
        if not numbers.size or not np.array_equal(numbers, np.full_like(numbers, numbers[0]), equal_nan=True):
            raise ValueError("a bound numpy printed in part is rebuilt only when it is constant")
        return np.full(shape, numbers[0]).astype(dtype)
    if numbers.size != math.prod(shape):
        raise ValueError(f"{numbers.size} printed bounds for shape {shape}")
    return numbers.reshape(shape).astype(dtype)


def _printed_number(token: str) -> float:
    if token in ("True", "False"):
        return float(token == "True")
    return float(token)  # "0", "255", "-inf", "1.5e-05", "0."


# --------------------------------------------------------------------------- writing


def settings_json(model: Any, data: Mapping[str, Any], policies: Mapping[str, type]) -> dict[str, Any]:
    """herdflow.json for a model: plain JSON of each value SB3 pickled into ``data`` that herdflow can write.

    :param model: the learner being saved
    :param data: the ``data`` JSON SB3 just wrote for it
    :param policies: alias -> policy class (the names a file may use)
    """
    settings: dict[str, Any] = {"format": SETTINGS_FORMAT}
    for key, value in data.items():
        if not is_serialized(value):
            continue
        attribute = getattr(model, key, None)
        entry: Any = None
        if key == "policy_class":
            entry = next((alias for alias, cls in policies.items() if cls is attribute), None)
        elif key == "replay_buffer_class":
            entry = next((name for name, cls in REPLAY_BUFFERS.items() if cls is attribute), None)
        elif key in ("observation_space", "action_space"):
            entry = space_to_json(attribute)
        elif key == "train_freq" and isinstance(attribute, TrainFreq):
            entry = [int(attribute.frequency), attribute.unit.value]
        elif key in EPISODE_BUFFERS and attribute is not None:
            entry = _plain(list(attribute))
        if entry is not None:
            settings[key] = entry
    return settings


class _NotPlain(Exception):
    """A value with no plain-JSON form (it is then not written)."""


def _plain(value: Any) -> Any:
    """``value`` with numpy scalars as Python numbers, or None when part of it is not plain JSON."""
    try:
        return _plain_or_raise(value)
    except _NotPlain:
        return None


def _plain_or_raise(value: Any) -> Any:
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, (list, tuple)):
        return [_plain_or_raise(v) for v in value]
    if isinstance(value, dict) and all(isinstance(k, str) for k in value):
        return {k: _plain_or_raise(v) for k, v in value.items()}
    if isinstance(value, float) and not math.isfinite(value):
        raise _NotPlain
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    raise _NotPlain


def without_pickles(contents: bytes) -> bytes:
    """The zip ``contents`` with every pickled value of ``data`` emptied of its pickle.

    What ``HerdDQN.load`` hands SB3's loader: with :func:`safe_replacements` as its
    ``custom_objects`` it decodes none of them anyway; without the payloads, no change in how
    SB3 reads ``data`` could unpickle one either. The other entries are copied as they are.

    :param contents: a model file's bytes (:func:`read_entries` has read them)
    """
    source = io.BytesIO(contents)
    target = io.BytesIO()
    with zipfile.ZipFile(source) as archive, zipfile.ZipFile(target, "w") as out:
        for info in archive.infolist():
            raw = archive.read(info)
            if info.filename == "data":
                data = json.loads(raw.decode("utf-8"))
                for value in data.values():
                    if is_serialized(value):
                        del value[SERIALIZED]
                raw = json.dumps(data).encode("utf-8")
            out.writestr(info, raw)
    return target.getvalue()


def with_settings(contents: bytes, settings: Mapping[str, Any]) -> bytes:
    """The zip ``contents`` with :data:`SETTINGS_ENTRY` added.

    :param contents: a zip SB3 wrote
    :param settings: :func:`settings_json`
    """
    buffer = io.BytesIO(contents)
    with zipfile.ZipFile(buffer, mode="a") as archive:
        archive.writestr(SETTINGS_ENTRY, json.dumps(settings, indent=2, allow_nan=False) + "\n")
    return buffer.getvalue()


def reproducible_zip(contents: bytes) -> bytes:
    """The zip ``contents`` with nothing of the moment or the process that wrote it: every
    entry dated :data:`ZIP_DATE_TIME` (SB3's ``writestr`` dates its entries now), and the
    objects' addresses dropped from the readable attributes of ``data`` (``<function
    Class.method at 0x7f...>`` becomes ``<function Class.method>``). The same model then
    gives the same bytes; entries, their order and their compression are kept.

    :param contents: a model file's bytes
    """
    source = io.BytesIO(contents)
    target = io.BytesIO()
    with zipfile.ZipFile(source) as archive, zipfile.ZipFile(target, "w") as out:
        for info in archive.infolist():
            raw = archive.read(info)
            if info.filename == "data":
                raw = OBJECT_ADDRESS.sub(b">", raw)
            entry = zipfile.ZipInfo(info.filename, date_time=ZIP_DATE_TIME)
            entry.compress_type = info.compress_type
            entry.external_attr = info.external_attr
            out.writestr(entry, raw)
    return target.getvalue()
