"""Reading ``params.yaml``: one typed model, parsed once per process, one validator.

:class:`Params` is the typed model of the file: one attribute per section (``params.sim``,
``params.env``, ``params.eval`` ...), each built and validated the first time it is read,
by the dataclass that owns the section's defaults (for example :class:`herdflow.sim.SimParams`).
:func:`read_params` parses a file once per process and hands out the same model.

Every section goes through the same checks, :func:`check_keys` (unknown and missing
keys) and :func:`dataclass_from_section` (types, and the range each numeric field declares
next to its default, :mod:`herdflow.ranges`), so every bad value reads the same way::

    error: params.yaml: sim.dt: must be > 0, got -0.05
    error: params.yaml: env.reward.radius_penalty_m: must not exceed radius_terminate_m

A top-level section outside :data:`SECTIONS` is an error too (a misspelt ``simm:`` would
otherwise leave ``sim`` at its defaults without a word).
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import math
import os
import types
from collections.abc import Iterable, Mapping
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar, Union, get_args, get_origin, get_type_hints

import yaml

from herdflow.errors import HerdflowError, InvalidValue, ParamsError
from herdflow.ranges import RANGE, range_problem

if TYPE_CHECKING:
    from herdflow.env.config import EnvParams
    from herdflow.evaluate.report import ReportParams
    from herdflow.evaluate.suites import EvalConfig
    from herdflow.field.optimize import OptimizerParams
    from herdflow.field.potential import FieldParams
    from herdflow.record import RecordParams
    from herdflow.scenario.layouts import ScenariosConfig
    from herdflow.shepherds.params import ShepherdsParams
    from herdflow.sim import Coefficients, SimParams

T = TypeVar("T")

# The file a command reads when it is given none (and the defaults when that is absent too).
DEFAULT_PARAMS_FILE = "params.yaml"

# The top-level sections of a params file (one per stage, docs/method.md); any other is an error.
SECTIONS = ("world", "sim", "behaviour", "scenarios", "field", "shepherds", "env", "train", "record", "eval", "report")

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


def load_params(path: str | os.PathLike) -> dict:
    """The whole params file as a mapping (a copy: the caller may change it).

    :raises ParamsError: when it is missing, a folder, unreadable, unparsable, not a mapping or has an
        unknown section
    """
    path = Path(path)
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
    check_sections(data, str(path))
    return copy.deepcopy(data)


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


def _typed(hint: Any, value: Any, source: str, where: str) -> Any:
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
    return value


def construct(cls: type[T], kwargs: Mapping[str, Any], source: str, where: str) -> T:
    """``cls(**kwargs)``, its :class:`InvalidValue` turned into a :class:`ParamsError` naming
    the key's whole path (``where`` + the field); for parsers that build a dataclass by hand.

    :param cls: the dataclass
    :param kwargs: its fields
    :param source: the file name, for the message
    :param where: the dotted path of the section in the file
    """
    try:
        return cls(**kwargs)
    except InvalidValue as exc:
        raise ParamsError(source, f"{where}.{exc.key}" if where else exc.key, exc.message) from None


def check_range(cls: type, name: str, value: Any, source: str, where: str) -> None:
    """The range field ``name`` of ``cls`` declares, checked on a value read by hand.

    :param cls: the dataclass that declares the range
    :param name: its field
    :param value: the value read
    :param source: the file name, for the message
    :param where: the dotted path of the value in the file
    :raises ParamsError: naming ``where`` (and the item, for a list)
    """
    declared = next(f.metadata.get(RANGE) for f in dataclasses.fields(cls) if f.name == name)
    if declared is not None and value is not None:
        problem = range_problem(value, declared, where)
        if problem is not None:
            raise ParamsError(source, *problem)


def dataclass_from_section(cls: type[T], data: Any, source: str, where: str) -> T:
    """Instantiate a (frozen) dataclass from a params mapping, checking keys, types and ranges.

    The dataclass holds the defaults and the ranges (:mod:`herdflow.ranges`); a key the
    mapping leaves out takes its default.
    """
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ParamsError(source, where, "expected a mapping")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    required = [
        f.name for f in fields.values() if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    ]
    check_keys(data, fields, source, where, required=required)
    kwargs = {}
    for key, value in data.items():
        typed = _typed(hints[key], value, source, f"{where}.{key}")
        declared = fields[key].metadata.get(RANGE)
        if declared is not None and value is not None:
            # The value as written, so the message quotes the file (0, not 0.0).
            problem = range_problem(value, declared, f"{where}.{key}")
            if problem is not None:
                raise ParamsError(source, *problem)
        kwargs[key] = typed
    return construct(cls, kwargs, source, where)


class Params:
    """``params.yaml`` as typed sections, each validated the first time it is read.

    Build it with :func:`read_params` (a file) or directly from a mapping (tests, notebooks).
    A section the mapping leaves out takes its dataclass's defaults, except ``scenarios``
    and ``eval``, which spell out every key (their defaults are the shipped params.yaml).

    :param raw: the parsed file (top-level section name to mapping)
    :param source: the file name used in error messages
    :raises ParamsError: for a section outside :data:`SECTIONS`
    """

    def __init__(self, raw: Mapping | None = None, source: str = DEFAULT_PARAMS_FILE) -> None:
        self.raw: dict = dict(raw or {})
        self.source = source
        check_sections(self.raw, source)

    def __repr__(self) -> str:
        return f"Params({self.source!r}, sections={sorted(self.raw)})"

    def section(self, name: str) -> dict:
        """A section's raw mapping (empty when absent)."""
        value = self.raw.get(name)
        if value is None:
            return {}
        if not isinstance(value, dict):
            raise ParamsError(self.source, name, "expected a mapping")
        return value

    def with_preset(self) -> "Params":
        """These parameters with ``train.preset`` applied (see :func:`herdflow.rl.config.apply_preset`)."""
        from herdflow.rl.config import apply_preset

        applied = apply_preset(self.raw, self.source)
        return self if applied is self.raw else Params(applied, self.source)

    @cached_property
    def sim(self) -> "SimParams":
        """Section ``sim``: the flock's physics."""
        from herdflow.sim import SimParams

        return SimParams.from_dict(self.section("sim"), self.source, "sim")

    @cached_property
    def behaviour(self) -> "Coefficients":
        """Section ``behaviour``: the sheep's behaviour coefficients."""
        from herdflow.sim import Coefficients

        return dataclass_from_section(Coefficients, self.section("behaviour"), self.source, "behaviour")

    @cached_property
    def shepherds(self) -> "ShepherdsParams":
        """Section ``shepherds``: the rule-based shepherds."""
        from herdflow.shepherds.params import ShepherdsParams

        return ShepherdsParams.from_dict(self.section("shepherds"), self.source, "shepherds")

    @cached_property
    def _field(self) -> dict:
        data = self.section("field")
        check_keys(data, ("potential", "optimize"), self.source, "field")
        return data

    @cached_property
    def field_potential(self) -> "FieldParams":
        """Section ``field.potential``: the potential field's parameters (before optimisation)."""
        from herdflow.field.potential import FieldParams

        return FieldParams.from_dict(self._field.get("potential") or {}, self.source, "field.potential")

    @cached_property
    def field_optimize(self) -> "OptimizerParams":
        """Section ``field.optimize``: the field optimiser's settings."""
        from herdflow.field.optimize import OptimizerParams

        return OptimizerParams.from_dict(self._field.get("optimize") or {}, self.source, "field.optimize")

    @cached_property
    def scenarios(self) -> "ScenariosConfig":
        """Section ``scenarios`` (with ``world``): the generated maps."""
        from herdflow.scenario.config import scenarios_config_from_params

        return scenarios_config_from_params(self.raw, self.source)

    @cached_property
    def env(self) -> "EnvParams":
        """Section ``env``: the learning environment (``train.preset`` not applied)."""
        from herdflow.env.config import env_params_from_params

        return env_params_from_params(self.raw, self.source)

    @cached_property
    def record(self) -> "RecordParams":
        """Section ``record``: the Rerun recordings."""
        from herdflow.record import RecordParams

        return RecordParams.from_dict(self.section("record"), self.source)

    @cached_property
    def eval(self) -> "EvalConfig":
        """Section ``eval``: the paper's experiments, with ``eval.scale`` applied."""
        from herdflow.evaluate.suites import load_eval_config

        return load_eval_config(self.raw, self.source)

    @cached_property
    def report(self) -> "ReportParams":
        """Section ``report``: the report stage."""
        from herdflow.evaluate.report import ReportParams

        return ReportParams.from_dict(self.section("report"), self.source)


def read_params(path: str | os.PathLike | None = None) -> Params:
    """The params file as a :class:`Params` (parsed once per process).

    :param path: the file; None: ``./params.yaml`` when present, else every default
    :raises ParamsError: when the file is missing, unparsable or not a mapping
    """
    if path is None:
        if not Path(DEFAULT_PARAMS_FILE).exists():
            return Params({}, DEFAULT_PARAMS_FILE)
        path = DEFAULT_PARAMS_FILE
    return Params(load_params(path), str(path))
