"""The generic params loader: a params file's mapping checked and turned into typed dataclasses.

The one place that reads YAML params files and says "unknown key", "missing key", "expected a
number" and "must be > 0" (the ranges each dataclass field declares next to its default,
:mod:`herdflow.ranges`). Every section's dataclass is built through :func:`dataclass_from_section`,
which recurses into nested dataclass fields, so a section needs no parser of its own::

    error: params.yaml: sim.dt: must be > 0, got -0.05

This module knows no section's class: :mod:`herdflow.params` (the aggregate of every section)
sits above the packages that own them, and they import their helpers from here.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import math
import os
import types
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, Literal, TypeVar, Union, get_args, get_origin, get_type_hints

import yaml

from herdflow.errors import HerdflowError, InvalidValue, ParamsError
from herdflow.ranges import RANGE, range_problem

T = TypeVar("T")

# The file a command reads when it is given none (and the defaults when that is absent too).
DEFAULT_PARAMS_FILE = "params.yaml"

# The top-level sections of a params file (one per stage, docs/method.md); any other is an error.
SECTIONS = (
    "world",
    "sim",
    "behaviour",
    "scenarios",
    "field",
    "shepherds",
    "env",
    "train",
    "distill",
    "record",
    "eval",
    "report",
    "engine",
    "ray",
)

# Parsed files, keyed by (resolved path, modification time, size): a file is parsed once per
# process however many stages and sections read it, and again only when it changes.
_PARSED: dict[tuple[str, int, int], dict] = {}


def check_keys(
    data: Mapping,
    allowed: Iterable[str],
    source: str,
    where: str,
    *,
    required: Iterable[str] = (),
    error: type[HerdflowError] = ParamsError,
) -> None:
    """Refuse a key of ``data`` outside ``allowed`` and a missing key of ``required``.

    The one place that says "unknown key" and "missing key", for params.yaml's sections and
    the scenario file alike.

    :param data: the mapping to check
    :param allowed: the keys it may have
    :param source: the file name, for the message
    :param where: the dotted path of ``data`` in the file ("" at the top)
    :param required: the keys it must have
    :param error: the error class to raise (:class:`ParamsError` or ``ScenarioError``)
    """
    allowed = set(allowed)
    for key in data:
        if key not in allowed:
            raise error(
                source, f"{where}.{key}" if where else str(key), f"unknown key (allowed: {', '.join(sorted(allowed))})"
            )
    for key in required:
        if key not in data:
            raise error(source, f"{where}.{key}" if where else str(key), "missing key")


def check_sections(data: Mapping, source: str) -> None:
    """Refuse a top-level section outside :data:`SECTIONS`.

    :param data: the parsed file
    :param source: the file name, for the message
    :raises ParamsError: ``FILE: simm: unknown section (did you mean sim? known: world, sim, ...)``
    """
    for name in data:
        if name not in SECTIONS:
            close = difflib.get_close_matches(str(name), SECTIONS, n=1)
            hint = f"did you mean {close[0]}? " if close else ""
            raise ParamsError(source, str(name), f"unknown section ({hint}known: {', '.join(SECTIONS)})")


# A dataclass's class attribute naming fields that another section sets, e.g.
# ``ELSEWHERE: ClassVar = {"px_per_m": "world.px_per_m"}``: they are no keys of its own mapping.
ELSEWHERE = "ELSEWHERE"
# A dataclass's class attribute naming a field's key in the file where the two differ, e.g.
# ``FILE_KEYS: ClassVar = {"separation_cohesion": "separation-cohesion"}``.
FILE_KEYS = "FILE_KEYS"
# The top-level key of a params file that names the file it changes (a path from its folder).
EXTENDS = "extends"


def load_params(path: str | os.PathLike) -> dict:
    """The whole params file as a mapping (a copy: the caller may change it).

    A file with a top-level ``extends: OTHER.yaml`` (a path from its own folder) is that
    file with this one's keys written over it, mapping by mapping (a list or a value replaces
    the other file's whole): another setup in a few lines, every value it changes in one place::

        extends: ../../params.yaml
        train:
          n_envs: 1

    :raises ParamsError: when it is missing, a folder, unreadable, unparsable, not a mapping or has an
        unknown section (naming the file at fault, this one or the one it extends)
    """
    return _load(Path(path), ())


def _load(path: Path, chain: tuple[str, ...]) -> dict:
    try:
        stat = path.stat()
        key = (str(path.resolve()), stat.st_mtime_ns, stat.st_size)
        if key not in _PARSED:
            _PARSED[key] = yaml.safe_load(path.read_text(encoding="utf-8"))
        data = _PARSED[key]
    except FileNotFoundError:
        raise ParamsError(str(path), "(file)", "no such file") from None
    except IsADirectoryError:
        raise ParamsError(str(path), "(file)", "is a folder; give the parameters file (a YAML file)") from None
    except OSError as exc:
        raise ParamsError(str(path), "(file)", f"cannot be read ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise ParamsError(str(path), "(file)", "not UTF-8 text") from None
    except yaml.YAMLError:
        raise ParamsError(str(path), "(document)", "not valid YAML") from None
    if not isinstance(data, dict):
        raise ParamsError(str(path), "(document)", "expected a mapping of stage sections")
    data = copy.deepcopy(data)
    base = data.pop(EXTENDS, None)
    check_sections(data, str(path))
    if base is None:
        return data
    if not isinstance(base, str) or not base:
        raise ParamsError(str(path), EXTENDS, f"expected the path of another params file, got {base!r}")
    if str(path.resolve()) in chain:
        raise ParamsError(str(path), EXTENDS, "the files extend each other in a loop")
    return merged(_load(path.parent / base, (*chain, str(path.resolve()))), data)


def merged(base: Mapping, changes: Mapping) -> dict:
    """``base`` with ``changes`` written over it: mappings merge key by key, anything else replaces.

    :param base: the mapping changed (not modified)
    :param changes: the keys to write over it
    """
    out = copy.deepcopy(dict(base))
    for key, value in changes.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merged(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def section(params: Mapping, name: str, source: str = "params.yaml") -> dict:
    """One stage's section (a mapping)."""
    value = params.get(name)
    if not isinstance(value, dict):
        raise ParamsError(source, name, "missing section (a mapping)")
    return value


def _optional(hint: Any) -> Any:
    """``X`` for a hint ``X | None`` (else None)."""
    if get_origin(hint) in (Union, types.UnionType):
        rest = [a for a in get_args(hint) if a is not type(None)]
        if len(rest) == 1 and len(rest) < len(get_args(hint)):
            return rest[0]
    return None


def _typed(hint: Any, value: Any, source: str, where: str, every_key: bool = False) -> Any:
    """``value`` checked against a field's type (numbers, optional numbers, booleans)."""
    inner = _optional(hint)
    if inner is not None:
        if value is None:
            return None
        typed = _typed(inner, value, source, where)
        # An optional float keeps the number as written (900, not 900.0, in the records that copy it).
        return value if inner is float else typed
    if hint in (float, int):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParamsError(source, where, f"expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ParamsError(source, where, "must be finite")
        if hint is int and float(value) != int(value):
            raise ParamsError(source, where, f"expected an integer, got {value!r}")
        return hint(value)
    if hint is bool and not isinstance(value, bool):
        raise ParamsError(source, where, f"expected true or false, got {value!r}")
    if hint is str and not isinstance(value, str):
        raise ParamsError(source, where, f"expected a string, got {value!r}")
    if dataclasses.is_dataclass(hint):
        # A nested section: the same checks one level down (``shepherds.roadmap.nodes``).
        return dataclass_from_section(hint, value, source, where, every_key=every_key)
    if get_origin(hint) is Literal:
        choices = get_args(hint)
        if isinstance(value, bool) or value not in choices:
            raise ParamsError(source, where, f"expected one of {', '.join(map(str, choices))}, got {value!r}")
        return value
    if hint is tuple or get_origin(hint) is tuple:
        return _typed_tuple(hint, value, source, where)
    if get_origin(hint) is dict:
        return _typed_dict(hint, value, source, where)
    if get_origin(hint) in (Union, types.UnionType):
        # Several shapes: the value's own shape picks the one (a list, or a single value).
        shapes = [a for a in get_args(hint) if a is not type(None)]
        listed = [a for a in shapes if a is tuple or get_origin(a) is tuple]
        mapped = [a for a in shapes if get_origin(a) is dict or dataclasses.is_dataclass(a)]
        single = [a for a in shapes if a not in listed and a not in mapped]
        chosen = listed if isinstance(value, (list, tuple)) else mapped if isinstance(value, Mapping) else single
        if len(chosen) == 1:
            return _typed(chosen[0], value, source, where, every_key)
    return value


def _typed_dict(hint: Any, value: Any, source: str, where: str) -> dict:
    """A mapping of the file: ``dict[K, V]``, its keys among ``K``'s choices when ``K`` is a
    ``Literal``, each value a ``V``."""
    if not isinstance(value, Mapping):
        raise ParamsError(source, where, f"expected a mapping, got {value!r}")
    keys, values = get_args(hint) or (str, Any)
    if get_origin(keys) is Literal:
        check_keys(value, get_args(keys), source, where)
    return {key: _typed(values, item, source, f"{where}.{key}") for key, item in value.items()}


def _typed_tuple(hint: Any, value: Any, source: str, where: str) -> tuple:
    """A list of the file as a tuple: ``tuple[X, ...]`` any length, ``tuple[X, Y]`` exactly two."""
    if not isinstance(value, (list, tuple)):
        raise ParamsError(source, where, f"expected a list, got {value!r}")
    args = get_args(hint)
    if not args:
        return tuple(value)
    if len(args) == 2 and args[1] is Ellipsis:
        items = [args[0]] * len(value)
    else:
        if len(value) != len(args):
            raise ParamsError(source, where, f"expected a list of {len(args)}, got {list(value)!r}")
        items = list(args)
    return tuple(_typed(item, v, source, f"{where}[{k}]") for k, (item, v) in enumerate(zip(items, value)))


def dataclass_from_section(cls: type[T], data: Any, source: str, where: str, *, every_key: bool = False) -> T:
    """Instantiate a (frozen) dataclass from a params mapping, checking keys, types and ranges.

    The dataclass holds the defaults and the ranges (:mod:`herdflow.ranges`); a key the
    mapping leaves out takes its default. The field's type hint is the schema: numbers,
    booleans, strings, ``Literal`` choices, tuples (lists in the file) and nested dataclasses
    (sub-mappings, checked the same way one level down).

    :param cls: the dataclass
    :param data: the mapping (None: every default)
    :param source: the file name, for the message
    :param where: the dotted path of the mapping in the file
    :param every_key: every field must be given, in nested mappings too (a section whose values
        the file spells out: the defaults are the file's, not the dataclass's)
    :raises ParamsError: naming the key at fault
    """
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ParamsError(source, where, "expected a mapping")
    hints = get_type_hints(cls)
    aliases = getattr(cls, FILE_KEYS, {})
    if aliases:
        fields_of_keys = {key: name for name, key in aliases.items()}
        data = {fields_of_keys.get(key, key): value for key, value in data.items()}
    elsewhere = getattr(cls, ELSEWHERE, {})
    for key in data:
        if key in elsewhere:
            raise ParamsError(source, f"{where}.{key}", f"set in {elsewhere[key]}, not here")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.name not in elsewhere}
    required = [
        f.name
        for f in fields.values()
        if every_key or (f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING)
    ]
    check_keys(
        {aliases.get(k, k): v for k, v in data.items()},
        [aliases.get(k, k) for k in fields],
        source,
        where,
        required=[aliases.get(k, k) for k in required],
    )
    kwargs = {}
    for key, value in data.items():
        at = f"{where}.{aliases.get(key, key)}"
        typed = _typed(hints[key], value, source, at, every_key)
        declared = fields[key].metadata.get(RANGE)
        if declared is not None and value is not None:
            # The value as written, so the message quotes the file (0, not 0.0).
            problem = range_problem(value, declared, at)
            if problem is not None:
                raise ParamsError(source, *problem)
        kwargs[key] = typed
    try:
        return cls(**kwargs)
    except InvalidValue as exc:
        key = exc.key.split(".", 1)
        key[0] = aliases.get(key[0], key[0])
        raise ParamsError(source, f"{where}.{'.'.join(key)}" if where else exc.key, exc.message) from None
