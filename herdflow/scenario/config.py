"""The ``scenarios`` (and ``world``) sections of params.yaml as a :class:`ScenariosConfig`.

Every key of ``scenarios`` is required (its values are the file's, not the dataclass's);
unknown keys, wrong types and values outside the ranges and choices the dataclasses declare
raise :class:`ParamsError` naming the file and the key, through the generic loader.
"""

from __future__ import annotations

from collections.abc import Mapping

from herdflow.loader import dataclass_from_section, section
from herdflow.scenario.layouts import ScenariosConfig, WorldParams

SECTION = "scenarios"


def world_params(params: Mapping, source: str = "params.yaml") -> WorldParams:
    """The ``world`` section (its defaults where it is absent).

    :raises ParamsError: naming the key at fault
    """
    return dataclass_from_section(WorldParams, params.get("world"), source, "world")


def scenarios_config_from_params(params: Mapping, source: str = "params.yaml") -> ScenariosConfig:
    """The ``scenarios`` section, every key given, in the world its layouts are drawn for.

    :param params: the parsed params file
    :param source: the file name used in error messages
    :raises ParamsError: naming the key at fault
    """
    world_params(params, source)
    return dataclass_from_section(ScenariosConfig, section(params, SECTION, source), source, SECTION, every_key=True)
