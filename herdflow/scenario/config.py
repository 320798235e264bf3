"""The ``scenarios`` (and ``world``) sections of params.yaml as a :class:`ScenariosConfig`.

Every key is required (the defaults live in params.yaml, not here); unknown keys, wrong
types and values outside the ranges the dataclasses declare raise :class:`ParamsError`
naming the file and the key.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from herdflow.errors import ParamsError
from herdflow.loader import check_keys, construct, dataclass_from_section, section
from herdflow.scenario.layouts import (
    LATTICE_GOALS,
    PACHINKO_GOALS,
    SHORT_FENCES_FOR_GAPS,
    WORLD_SIZE,
    LayoutGeometry,
    MaxSteps,
    PerturbationBounds,
    ScenariosConfig,
)

SECTION = "scenarios"
# Keys of ScenariosConfig read as a list of choices, with the allowed values.
_CHOICE_LISTS = {
    "lattice_goals": LATTICE_GOALS,
    "pachinko_goals": PACHINKO_GOALS,
    "three_layer_gaps": SHORT_FENCES_FOR_GAPS,
}
_NESTED = {"perturbation": PerturbationBounds, "max_steps": MaxSteps, "geometry": LayoutGeometry}


def _require_all_keys(cls: type, data: Any, source: str, where: str) -> dict:
    """The mapping ``data`` with every field of ``cls`` present and no other key."""
    if not isinstance(data, dict):
        raise ParamsError(source, where, "expected a mapping")
    names = [f.name for f in dataclasses.fields(cls)]
    check_keys(data, names, source, where, required=names)
    return data


def _integer(value: Any, source: str, where: str) -> int:
    """An integer (its range is :class:`ScenariosConfig`'s)."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ParamsError(source, where, f"expected an integer, got {value!r}")
    return int(value)


def _choices(value: Any, allowed, source: str, where: str) -> tuple[int, ...]:
    if not isinstance(value, list):
        raise ParamsError(source, where, f"expected a list, got {value!r}")
    out = []
    for k, item in enumerate(value):
        if isinstance(item, bool) or not isinstance(item, int) or item not in allowed:
            raise ParamsError(source, f"{where}[{k}]", f"must be one of {sorted(allowed)}, got {item!r}")
        if item in out:
            raise ParamsError(source, f"{where}[{k}]", f"{item} is listed twice")
        out.append(item)
    return tuple(out)


def _check_world(params: dict, source: str) -> None:
    """The layouts are measured in the paper's 50 m x 50 m world; another size is an error."""
    world = section(params, "world", source)
    size = world.get("size")
    if (
        not isinstance(size, list)
        or len(size) != 2
        or any(isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) for v in size)
    ):
        raise ParamsError(source, "world.size", f"expected [width, height], got {size!r}")
    if tuple(float(v) for v in size) != WORLD_SIZE:
        raise ParamsError(
            source,
            "world.size",
            f"the layouts are drawn for a {WORLD_SIZE[0]:g} x {WORLD_SIZE[1]:g} m world, got {size!r}",
        )


def scenarios_config_from_params(params: dict, source: str = "params.yaml") -> ScenariosConfig:
    """Build the stage's configuration from the whole params mapping.

    :param params: the parsed params file
    :param source: the file name used in error messages
    :raises ParamsError: naming the key at fault
    """
    _check_world(params, source)
    data = _require_all_keys(ScenariosConfig, section(params, SECTION, source), source, SECTION)
    kwargs: dict[str, Any] = {
        "seed": _integer(data["seed"], source, f"{SECTION}.seed"),
        "perturbed_per_variant": _integer(data["perturbed_per_variant"], source, f"{SECTION}.perturbed_per_variant"),
    }
    for key, allowed in _CHOICE_LISTS.items():
        kwargs[key] = _choices(data[key], allowed, source, f"{SECTION}.{key}")
    for key, cls in _NESTED.items():
        where = f"{SECTION}.{key}"
        kwargs[key] = dataclass_from_section(cls, _require_all_keys(cls, data[key], source, where), source, where)
    return construct(ScenariosConfig, kwargs, source, SECTION)
