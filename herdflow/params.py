"""Reading ``params.yaml``: one typed model of the whole file, parsed once per process.

:class:`Params` is the typed model of the file: one attribute per section (``params.sim``,
``params.env``, ``params.eval`` ...), each built and validated the first time it is read,
by the dataclass that owns the section's defaults (for example :class:`herdflow.sim.SimParams`).
:func:`read_params` parses a file once per process and hands out the same model.

This is the aggregate: it knows every section, so it sits above the packages that own them
(they import the generic checks from :mod:`herdflow.loader`, never from here). Every section
goes through the same checks, so every bad value reads the same way::

    error: params.yaml: sim.dt: must be > 0, got -0.05
    error: params.yaml: env.reward.radius_penalty_m: must not exceed radius_terminate_m

A top-level section outside :data:`SECTIONS` is an error too (a misspelt ``simm:`` would
otherwise leave ``sim`` at its defaults without a word).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING

from herdflow.engine import EngineParams, engine_params_from
from herdflow.errors import ParamsError
from herdflow.evaluate.report import ReportParams
from herdflow.evaluate.suites import EvalConfig, load_eval_config
from herdflow.loader import DEFAULT_PARAMS_FILE, check_sections, dataclass_from_section, load_params
from herdflow.scenario.config import ScenariosConfig, scenarios_config_from_params
from herdflow.sim.params import Coefficients, SimParams

if TYPE_CHECKING:
    from herdflow.env.config import EnvParams
    from herdflow.field.optimize import FieldSection, OptimizerParams
    from herdflow.field.potential import FieldParams
    from herdflow.record.rrd import RecordParams
    from herdflow.shepherds.params import ShepherdsParams


class Params:
    """``params.yaml`` as typed sections, each validated the first time it is read.

    The sections whose modules import numba import them on first use (so that a command
    that reads a few sections starts without it).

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

    @cached_property
    def sim(self) -> "SimParams":
        """Section ``sim``: the flock's physics."""
        return dataclass_from_section(SimParams, self.section("sim"), self.source, "sim")

    @cached_property
    def behaviour(self) -> "Coefficients":
        """Section ``behaviour``: the sheep's behaviour coefficients."""
        return dataclass_from_section(Coefficients, self.section("behaviour"), self.source, "behaviour")

    @cached_property
    def shepherds(self) -> "ShepherdsParams":
        """Section ``shepherds``: the rule-based shepherds."""
        from herdflow.shepherds.params import ShepherdsParams  # numba: on first use

        return dataclass_from_section(ShepherdsParams, self.section("shepherds"), self.source, "shepherds")

    @cached_property
    def field(self) -> "FieldSection":
        """Section ``field``: the potential field (``potential``) and its search (``optimize``)."""
        from herdflow.field.optimize import FieldSection  # numba: on first use

        return dataclass_from_section(FieldSection, self.section("field"), self.source, "field")

    @property
    def field_potential(self) -> "FieldParams":
        """Section ``field.potential``: the potential field's parameters (before optimisation)."""
        return self.field.potential

    @property
    def field_optimize(self) -> "OptimizerParams":
        """Section ``field.optimize``: the field optimiser's settings."""
        return self.field.optimize

    @cached_property
    def scenarios(self) -> "ScenariosConfig":
        """Section ``scenarios`` (with ``world``): the generated maps."""
        return scenarios_config_from_params(self.raw, self.source)

    @cached_property
    def env(self) -> "EnvParams":
        """Section ``env``: the learning environment."""
        from herdflow.env.config import env_params_from_params  # numba: on first use

        return env_params_from_params(self.raw, self.source)

    @cached_property
    def record(self) -> "RecordParams":
        """Section ``record``: the Rerun recordings."""
        from herdflow.record.rrd import RecordParams  # numba: on first use

        return dataclass_from_section(RecordParams, self.section("record"), self.source, "record")

    @cached_property
    def eval(self) -> "EvalConfig":
        """Section ``eval``: the paper's experiments, with ``eval.scale`` applied."""
        return load_eval_config(self.raw, self.source)

    @cached_property
    def report(self) -> "ReportParams":
        """Section ``report``: the report stage."""
        return dataclass_from_section(ReportParams, self.section("report"), self.source, "report")

    @cached_property
    def engine(self) -> EngineParams:
        """The top-level ``engine`` and section ``ray``: where a stage's pieces of work run."""
        return engine_params_from(self.raw, self.source)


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
