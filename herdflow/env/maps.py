"""Where an episode's map comes from, and what the environment precomputes per map.

A :class:`ScenarioSource` draws one map per episode from the episode's generator:
:class:`FixedScenarios` (one map, or several drawn uniformly, e.g. every lattice goal) or
:class:`PerturbedThreeLayer` (a new perturbed three-layer map every episode, the paper's Fig. 4).
Each map gets a :class:`MapData`: its potential field, the field line's target for every
cell (the lowest-potential point within the search radius, looked up per step instead of
searched), and the observation's static layer. Fixed maps are built once and cached.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Mapping, Protocol, Sequence

import numpy as np

from herdflow.env.observation import MapLayer, ObservationParams, build_map_layer
from herdflow.errors import HerdflowError
from herdflow.field.potential import FieldParams, PotentialField, goal_path_distance_m
from herdflow.loader import check_keys, dataclass_from_section
from herdflow.scenario.grid import cell_centres
from herdflow.scenario.layouts import (
    LATTICE_GOALS,
    PACHINKO_GOALS,
    SHORT_FENCES_FOR_GAPS,
    LayoutGeometry,
    MaxSteps,
    PerturbationBounds,
    lattice,
    pachinko,
    perturbed_three_layer,
    three_layer,
)
from herdflow.scenario.schema import Disc, Scenario, load_scenario

FAMILIES = ("lattice", "pachinko", "three-layer")

ScenarioSpec = Scenario | str | os.PathLike
FieldSpec = FieldParams | Mapping[str, Any] | str | os.PathLike | None


@dataclass
class MapData:
    """One map and what the environment derives from it.

    :param scenario: the map
    :param field: its potential field
    :param field_target: (rows, cols, 2) per field cell, the lowest-potential visible point
        within the field line's search radius of the cell centre (world metres)
    :param layer: the observation's static layer
    :param goal_distance_m: (rows, cols) per field cell, metres to the goal along free cells
        (:func:`~herdflow.field.potential.goal_path_distance_m`; the reward's progress term)
    """

    scenario: Scenario
    field: PotentialField
    field_target: np.ndarray
    layer: MapLayer
    goal_distance_m: np.ndarray


def build_map_data(scenario: Scenario, field_params: FieldParams, observation: ObservationParams) -> MapData:
    """Field, field-line table and static layer of ``scenario``."""
    field = PotentialField.build(scenario, field_params)
    centres = cell_centres(scenario.world, field.cell)
    target = field.min_point_near(centres, observation.field_search_m)
    return MapData(
        scenario=scenario,
        field=field,
        field_target=target,
        layer=build_map_layer(scenario, observation),
        goal_distance_m=goal_path_distance_m(field.geometry),
    )


# ---------------------------------------------------------------------------------------
# field parameters


def advance_start(
    scenario: Scenario, field: PotentialField, metres: float, *, from_goal: bool = False
) -> tuple[Scenario, float]:
    """The map with its flock start carried up to ``metres`` along the field's path to the goal.

    A curriculum's head start. The path is the field's own descent from the start centre
    (:meth:`~herdflow.field.potential.PotentialField.descend`: cell to lowest visible cell,
    around the obstacles, to the goal). The start disc's centre moves along it, but stays
    on the part of the path where the disc is clear of the goal's, so an episode never
    starts won. The shepherd starts on the same path behind the flock, as far back as the map's own
    shepherd start is from the start centre; when the flock moved less than that, the
    map's own rule places it. The spawn itself (draws, clearance) is the simulator's.

    :param scenario: the map
    :param field: its potential field
    :param metres: the wanted advance, >= 0
    :param from_goal: count ``metres`` back from the farthest the disc may go (the goal's
        edge) instead of forward from the start: the flock starts about that far from
        winning, on any map (a reverse curriculum's distance)
    :return: the map with the moved start (the same object when nothing moved), and the
        metres it moved
    """
    from dataclasses import replace

    from herdflow.sim.simulator import default_shepherd_start

    if not metres >= 0:
        raise HerdflowError(f"flock advance: metres must be >= 0, got {metres!r}")
    start = np.asarray(scenario.start.center, dtype=float)
    cells = field.descend(tuple(field.cells_of(start)))
    hops = np.asarray(cells[1:], dtype=float).reshape(-1, 2)  # (row, col) of each cell after the first
    points = np.concatenate([start[None], (hops[:, ::-1] + 0.5) * field.cell])
    along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    # The disc may go as far as the path point before the first whose disc meets the goal's.
    clear = np.linalg.norm(points - np.asarray(scenario.goal.center, dtype=float), axis=1) >= (
        scenario.goal.radius + scenario.start.radius
    )
    first_blocked = int(np.argmin(clear)) if not clear.all() else len(points)
    if from_goal:
        reach = float(along[first_blocked - 1]) if first_blocked > 0 else 0.0
        metres = max(reach - float(metres), 0.0)
    # The new centre is a point of the path (hops are a cell or two), at most `metres` along.
    last = int(np.searchsorted(along[:first_blocked], metres, side="right")) - 1
    advanced = float(along[last]) if last >= 0 else 0.0
    if advanced <= 0.0:
        return scenario, 0.0

    def point_at(distance: float) -> tuple[float, float]:
        x = float(np.interp(distance, along, points[:, 0]))
        y = float(np.interp(distance, along, points[:, 1]))
        return (x, y)

    own_shepherd = scenario.shepherd if scenario.shepherd is not None else default_shepherd_start(scenario)
    behind = float(np.linalg.norm(np.asarray(own_shepherd, dtype=float) - start))
    shepherd = point_at(advanced - behind) if advanced >= behind else scenario.shepherd
    center = (float(points[last, 0]), float(points[last, 1]))
    moved = replace(scenario, start=Disc(center, scenario.start.radius), shepherd=shepherd)
    return moved, advanced


def read_field_json(path: str | os.PathLike, base: FieldParams) -> FieldParams:
    """The field parameters of a ``field`` stage output (``field.json``).

    Uses its ``field`` block (every :class:`FieldParams` key the optimiser used) when
    present, else the top-level ``alpha``, ``beta``, ``gamma``, ``delta`` over ``base``.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise HerdflowError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise HerdflowError(f"{path}: is a folder; give a field.json") from None
    except OSError as exc:
        raise HerdflowError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise HerdflowError(f"{path}: not valid JSON") from None
    if not isinstance(data, dict):
        raise HerdflowError(f"{path}: expected a JSON object with alpha, beta, gamma, delta")
    names = {f.name for f in fields(FieldParams)}
    block = data.get("field") if isinstance(data.get("field"), dict) else {}
    values = {k: v for k, v in block.items() if k in names}
    for key in ("alpha", "beta", "gamma", "delta"):
        if key not in values:
            if key not in data:
                raise HerdflowError(f"{path}: {key}: missing")
            values[key] = data[key]
    return field_params_from(values, base, source=str(path))


def field_params_from(spec: FieldSpec, base: FieldParams, source: str = "field") -> FieldParams:
    """Field parameters from a spec: None (``base``), a :class:`FieldParams`, a mapping
    of some of its keys (over ``base``), or the path of a ``field.json``."""
    if spec is None:
        return base
    if isinstance(spec, FieldParams):
        return spec
    if isinstance(spec, (str, os.PathLike)):
        return read_field_json(spec, base)
    if isinstance(spec, Mapping):
        check_keys(spec, (f.name for f in fields(FieldParams)), source, "")
        merged = {f.name: getattr(base, f.name) for f in fields(FieldParams)}
        merged.update(spec)
        return dataclass_from_section(FieldParams, merged, source, "field")
    raise HerdflowError(
        f"field parameters: expected FieldParams, a mapping or a field.json path, got {type(spec).__name__}"
    )


# ---------------------------------------------------------------------------------------
# scenario sources


class ScenarioSource(Protocol):
    """Draws the map of each episode."""

    def draw(self, rng: np.random.Generator) -> tuple[Any, Scenario]:
        """``(key, scenario)``; equal keys mean the same map (its MapData may be cached),
        ``None`` a map never seen again."""

    def field_params(self, key: Any) -> FieldParams:
        """The field parameters of the map drawn with ``key``."""

    def describe(self) -> str:
        """One line for logs and pictures."""


def load_scenario_spec(spec: ScenarioSpec) -> Scenario:
    """A :class:`Scenario` as given, or loaded (and validated) from its file."""
    if isinstance(spec, Scenario):
        return spec
    if isinstance(spec, (str, os.PathLike)):
        return load_scenario(spec)
    raise HerdflowError(f"scenario: expected a Scenario or a file path, got {type(spec).__name__}")


class FixedScenarios:
    """A fixed list of maps; each episode draws one uniformly (no draw for a single map).

    :param scenarios: the maps
    :param field_params: their field parameters (one for all, or one per map)
    """

    def __init__(self, scenarios: Sequence[Scenario], field_params: FieldParams | Sequence[FieldParams]) -> None:
        if not scenarios:
            raise HerdflowError("scenario: at least one map is needed")
        self.scenarios = list(scenarios)
        if isinstance(field_params, FieldParams):
            field_params = [field_params] * len(self.scenarios)
        if len(field_params) != len(self.scenarios):
            raise HerdflowError(f"field: got {len(field_params)} field parameter sets for {len(self.scenarios)} maps")
        self._field_params = list(field_params)

    def draw(self, rng: np.random.Generator) -> tuple[int, Scenario]:
        k = int(rng.integers(len(self.scenarios))) if len(self.scenarios) > 1 else 0
        return k, self.scenarios[k]

    def field_params(self, key: int) -> FieldParams:
        return self._field_params[key]

    def describe(self) -> str:
        names = [s.name for s in self.scenarios]
        if len(names) == 1:
            return names[0]
        return f"{len(names)} maps ({', '.join(names[:3])}{', ...' if len(names) > 3 else ''})"


class PerturbedThreeLayer:
    """A new perturbed three-layer map every episode (the paper's training maps).

    The gap variant is drawn uniformly from ``gaps``; the map from a child generator
    seeded by one draw of the episode's generator (so the episode stream does not depend
    on how many numbers the layout consumes).

    :param gaps: gap variants to draw from (0..3)
    :param field_params: the field parameters of every map (paper: optimised once on the
        unperturbed map, then kept)
    :param bounds: the perturbation bounds
    :param geometry: layout sizes
    :param max_steps: episode limit written into each map
    :param keep_gap_count: keep the variant's number of gaps (test maps) instead of letting
        short fences appear and vanish freely (training maps)
    """

    def __init__(
        self,
        gaps: Sequence[int],
        field_params: FieldParams,
        bounds: PerturbationBounds = PerturbationBounds(),
        geometry: LayoutGeometry = LayoutGeometry(),
        max_steps: int | None = MaxSteps().three_layer,
        keep_gap_count: bool = False,
    ) -> None:
        gaps = tuple(int(g) for g in gaps)
        if not gaps or any(g not in SHORT_FENCES_FOR_GAPS for g in gaps):
            raise HerdflowError(f"three-layer gaps must be among {sorted(SHORT_FENCES_FOR_GAPS)}, got {list(gaps)}")
        self.gaps = gaps
        self._field_params = field_params
        self.bounds = bounds
        self.geometry = geometry
        self.max_steps = max_steps
        self.keep_gap_count = keep_gap_count

    def draw(self, rng: np.random.Generator) -> tuple[None, Scenario]:
        gaps = self.gaps[int(rng.integers(len(self.gaps)))] if len(self.gaps) > 1 else self.gaps[0]
        child = np.random.default_rng(int(rng.integers(2**63 - 1)))
        scenario = perturbed_three_layer(
            gaps, child, self.bounds, self.max_steps, self.geometry, keep_gap_count=self.keep_gap_count
        )
        return None, scenario

    def field_params(self, key: None) -> FieldParams:
        return self._field_params

    def describe(self) -> str:
        return f"perturbed three-layer, gaps {list(self.gaps)}"


def family_scenarios(
    family: str,
    variants: Sequence[int] | None,
    geometry: LayoutGeometry = LayoutGeometry(),
    max_steps: MaxSteps = MaxSteps(),
) -> list[Scenario]:
    """The unperturbed maps of a family: lattice/pachinko goals or three-layer gap variants."""
    makers = {
        "lattice": (lambda g: lattice(g, max_steps.lattice, geometry), LATTICE_GOALS),
        "pachinko": (lambda g: pachinko(g, max_steps.pachinko, geometry), PACHINKO_GOALS),
        "three-layer": (lambda g: three_layer(g, max_steps.three_layer, geometry), SHORT_FENCES_FOR_GAPS),
    }
    if family not in makers:
        raise HerdflowError(f"family: unknown scenario family {family!r} (known: {', '.join(FAMILIES)})")
    make, allowed = makers[family]
    try:
        return [make(g) for g in (variants or sorted(allowed))]
    except ValueError as exc:  # the layouts reject unknown goal / gap numbers
        raise HerdflowError(f"family_variants: {exc}") from None
