"""Reading ``params.yaml``: one typed model, parsed once per process, one validator.

:class:`Params` is the typed model of the file: one attribute per section (``params.sim``,
``params.env``, ``params.eval`` ...), each built and validated the first time it is read,
by the dataclass that owns the section's defaults (for example :class:`herdflow.sim.SimParams`).
:func:`read_params` parses a file once per process and hands out the same model.

Every section goes through the same two checks, :func:`check_keys` (unknown and missing
keys) and :func:`dataclass_from_section` (types), so every bad value reads the same way::

    error: params.yaml: env.reward.radius_penalty_m: must not exceed radius_terminate_m
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
from collections.abc import Iterable, Mapping
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar, get_type_hints

import yaml

from herdflow.errors import HerdflowError, InvalidValue, ParamsError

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


def load_params(path: str | os.PathLike) -> dict:
    """The whole params file as a mapping (a copy: the caller may change it).

    :raises ParamsError: when it is missing, a folder, unreadable, unparsable or not a mapping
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
    return copy.deepcopy(data)


def section(params: Mapping, name: str, source: str = "params.yaml") -> dict:
    """One stage's section (a mapping)."""
    value = params.get(name)
    if not isinstance(value, dict):
        raise ParamsError(source, name, "missing section (a mapping)")
    return value


def dataclass_from_section(cls: type[T], data: Any, source: str, where: str) -> T:
    """Instantiate a (frozen) dataclass from a params mapping, checking keys and types.

    The dataclass holds the defaults; a key the mapping leaves out takes its default.
    """
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ParamsError(source, where, "expected a mapping")
    hints = get_type_hints(cls)
    fields = dataclasses.fields(cls)
    required = [f.name for f in fields if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING]
    check_keys(data, (f.name for f in fields), source, where, required=required)
    kwargs = {}
    for key, value in data.items():
        hint = hints[key]
        if hint in (float, int):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ParamsError(source, f"{where}.{key}", f"expected a number, got {value!r}")
            if not math.isfinite(value):
                raise ParamsError(source, f"{where}.{key}", "must be finite")
            if hint is int and float(value) != int(value):
                raise ParamsError(source, f"{where}.{key}", f"expected an integer, got {value!r}")
            value = hint(value)
        kwargs[key] = value
    try:
        return cls(**kwargs)
    except InvalidValue as exc:
        raise ParamsError(source, f"{where}.{exc.key}", exc.message) from None


class Params:
    """``params.yaml`` as typed sections, each validated the first time it is read.

    Build it with :func:`read_params` (a file) or directly from a mapping (tests, notebooks).
    A section the mapping leaves out takes its dataclass's defaults, except ``scenarios``
    and ``eval``, which spell out every key (their defaults are the shipped params.yaml).

    :param raw: the parsed file (top-level section name to mapping)
    :param source: the file name used in error messages
    """

    def __init__(self, raw: Mapping | None = None, source: str = DEFAULT_PARAMS_FILE) -> None:
        self.raw: dict = dict(raw or {})
        self.source = source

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
