"""The ``scenarios`` (and ``world``) sections of params.yaml as a :class:`ScenariosConfig`.

Every key is required (the defaults live in params.yaml, not here); unknown keys, wrong
types and out-of-range values raise :class:`ParamsError` naming the file and the key.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from herdflow.errors import ParamsError
from herdflow.params import check_keys, dataclass_from_section, section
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


def _integer(value: Any, source: str, where: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ParamsError(source, where, f"expected an integer, got {value!r}")
    if value < minimum:
        raise ParamsError(source, where, f"must be >= {minimum}, got {value}")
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


def _check_ranges(cfg: ScenariosConfig, source: str) -> None:
    """Values that parse but make no map."""

    def fail(key: str, message: str) -> None:
        raise ParamsError(source, f"{SECTION}.{key}", message)

    p = cfg.perturbation
    for key in ("location_m", "orientation_deg", "location_std_m", "orientation_std_deg"):
        if getattr(p, key) < 0:
            fail(f"perturbation.{key}", "must be >= 0")
    if p.orientation_deg >= 90:
        fail("perturbation.orientation_deg", "must be below 90 degrees")
    if not 0.0 <= p.short_fence_flip < 1.0:
        # 1 would flip every fence, and the test maps could not keep their gap count.
        fail("perturbation.short_fence_flip", "must be a probability in [0, 1)")
    for key in ("lattice", "pachinko", "three_layer"):
        if getattr(cfg.max_steps, key) <= 0:
            fail(f"max_steps.{key}", "must be positive")
    g = cfg.geometry
    for key in ("start_radius_m", "goal_radius_m", "fence_thickness_m"):
        if getattr(g, key) <= 0:
            fail(f"geometry.{key}", "must be positive")
    for key in ("wall_overlap_m", "disc_clearance_m"):
        if getattr(g, key) < 0:
            fail(f"geometry.{key}", "must be >= 0")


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
        "seed": _integer(data["seed"], source, f"{SECTION}.seed", 0),
        "perturbed_per_variant": _integer(data["perturbed_per_variant"], source, f"{SECTION}.perturbed_per_variant", 0),
    }
    for key, allowed in _CHOICE_LISTS.items():
        kwargs[key] = _choices(data[key], allowed, source, f"{SECTION}.{key}")
    for key, cls in _NESTED.items():
        where = f"{SECTION}.{key}"
        kwargs[key] = dataclass_from_section(cls, _require_all_keys(cls, data[key], source, where), source, where)
    cfg = ScenariosConfig(**kwargs)
    _check_ranges(cfg, source)
    return cfg
