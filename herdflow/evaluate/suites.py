"""The paper's experiments (the paper's Sec. VI) as data: every evaluation cell, built from params.

Three groups, six experiments:

1. ``lattice`` and ``pachinko`` — every goal area, fixed coefficients, alignment drawn
   per episode from a range (paper Fig. 5);
2. ``perturbed`` — seeded perturbed three-layer maps with 0–3 gaps, 7 and 8 sheep,
   alignment 13–17 (paper Fig. 6); every episode gets its own map;
3. robustness on the fixed six-fence three-layer map (``three-layer-3gap``): ``fear`` with
   3 sheep, ``alignment`` with 8, ``separation-cohesion`` pairs with 8 (paper Figs. 7–10).

A :class:`Cell` is one (condition, method) pair: a map or perturbed-map family, a sheep
count, a coefficient distribution, a run count and an episode limit. Every method of a
condition sees the same episode seeds, coefficient draws and maps (common random
numbers), so methods are compared on identical episodes.

Nothing here reads or writes files: :func:`load_eval_config` takes the parsed params
mapping, and :func:`perturbed_maps` generates maps in memory.
"""

from __future__ import annotations

import re
import zlib
from dataclasses import dataclass, field, replace
from typing import ClassVar, Literal, Sequence

import numpy as np

from herdflow.errors import HerdflowError, InvalidValue
from herdflow.loader import dataclass_from_section, section
from herdflow.ranges import RANGE, REQUIRED, Range, RangeChecked, at_least, non_negative
from herdflow.scenario.layouts import (
    LATTICE_GOALS,
    PACHINKO_GOALS,
    SHORT_FENCES_FOR_GAPS,
    LayoutGeometry,
    PerturbationBounds,
    perturbed_three_layer,
)
from herdflow.scenario.schema import Scenario
from herdflow.sim.params import CoefficientDistribution, Coefficients

SECTION = "eval"
SCALES = ("laptop", "paper")
EXPERIMENTS = ("lattice", "pachinko", "perturbed", "fear", "alignment", "separation-cohesion")
# The three experiment groups (docs/method.md, evaluation), by experiment.
GROUP_OF = {"lattice": 1, "pachinko": 1, "perturbed": 2, "fear": 3, "alignment": 3, "separation-cohesion": 3}
# The params key of each experiment's subsection is its name (DVC's `eval.${item.experiment}`).
KEY_OF = {name: name for name in EXPERIMENTS}
EVAL_METHODS = ("strombom", "simple-rule", "complex-rule", "field-flow", "dqn", "dqn-frames")
# The robustness sweeps run on the unperturbed six-fence map; its field serves every
# three-layer map (the paper optimises the field once for the family).
ROBUSTNESS_MAP = "three-layer-3gap"
THREE_LAYER_FIELD = "three-layer-3gap"


@dataclass(frozen=True)
class Cell:
    """One evaluation cell: a condition run with one method.

    :param id: unique name, ``<condition>-<method>``, e.g. ``lattice-goal3-complex-rule``
    :param experiment: one of :data:`EXPERIMENTS`
    :param method: the controller (a ``herdflow rollout --method`` name)
    :param condition: what the methods of one row share, e.g. ``perturbed-2gap-8sheep``
    :param scenario: the fixed map's name (a scenarios-stage file stem), or None for perturbed maps
    :param gaps: the gap variant of a perturbed cell (None otherwise)
    :param field_environment: whose optimised field the field-flow method uses
    :param sheep: sheep per episode
    :param coefficients: the per-episode coefficient distribution
    :param episodes: runs of the cell
    :param max_steps: episode limit, simulation steps
    :param seed: episode k uses seed ``seed + k``
    :param draw_seed: seeds the coefficient draws (shared by the methods of a condition)
    :param map_seed: seeds the perturbed maps (episode k: ``default_rng([map_seed, gaps, k])``)
    :param x_name: the variable this cell is a point of (``goal``, ``gaps``, ``fear``, ...)
    :param x_value: its value (a number, or a label such as ``1.0/5.0`` for pairs)
    """

    id: str
    experiment: str
    method: str
    condition: str
    scenario: str | None
    gaps: int | None
    field_environment: str
    sheep: int
    coefficients: CoefficientDistribution
    episodes: int
    max_steps: int
    seed: int
    draw_seed: int
    map_seed: int | None
    x_name: str
    x_value: float | str

    @property
    def group(self) -> int:
        """The experiment group (1, 2 or 3)."""
        return GROUP_OF[self.experiment]

    def draw_coefficients(self) -> list[Coefficients]:
        """The cell's per-episode coefficients (the same for every method of the condition)."""
        return self.coefficients.draw(self.episodes, np.random.default_rng([self.draw_seed]))

    def info(self) -> dict:
        """The cell's description, as stored next to its metrics."""
        return {
            "cell": self.id,
            "experiment": self.experiment,
            "group": self.group,
            "method": self.method,
            "condition": self.condition,
            "scenario": self.scenario,
            "gaps": self.gaps,
            "field_environment": self.field_environment,
            "sheep": self.sheep,
            "coefficients": self.coefficients.describe(),
            "max_steps": self.max_steps,
            "seed": self.seed,
            "map_seed": self.map_seed,
            "x_name": self.x_name,
            "x_value": self.x_value,
        }


@dataclass(frozen=True)
class ExperimentSettings(RangeChecked):
    """One experiment's subsection of ``eval``.

    :param values: the swept values (goal numbers, gap counts, coefficient values, or pairs)
    :param sheep: sheep counts (one cell per count)
    :param ranges: coefficients drawn per episode, ``name -> (low, high)``
    :param episodes: runs per cell at the chosen scale
    :param max_steps: episode limit at the chosen scale: one for every value, or one per
        value (in the order of ``values``)
    :param map_seed: perturbed maps only: their seed
    """

    # Every swept value is a goal number, a gap count or a coefficient (pairs: two coefficients).
    values: tuple = non_negative(REQUIRED)
    sheep: tuple[int, ...] = at_least(1, REQUIRED)
    ranges: dict[str, tuple[float, float]] = field(default_factory=dict, metadata={RANGE: Range(0)})
    episodes: int = at_least(1, 1)
    max_steps: int | tuple[int, ...] = at_least(1, 1)
    map_seed: int | None = non_negative(None)

    def max_steps_for(self, value) -> int:
        """The episode limit of the cells of one swept value."""
        if isinstance(self.max_steps, tuple):
            return self.max_steps[self.values.index(value)]
        return self.max_steps


@dataclass(frozen=True)
class EvalConfig(RangeChecked):
    """The ``eval`` section, with the scale applied.

    :param scale: ``laptop`` or ``paper``
    :param methods: methods run in every experiment
    :param experiments: which experiments run
    :param seed: first episode seed of every cell
    :param workers: processes a command spreads its episodes over
    :param settings: per experiment
    :param dqn_models: the learned shepherd's model of each experiment (a training run
        folder's name; DVC's ``evaluate-dqn`` stages: ``--models data/models/<model>``)
    """

    scale: str
    methods: tuple[str, ...]
    experiments: tuple[str, ...]
    seed: int = non_negative(REQUIRED)
    workers: int = at_least(1, REQUIRED)
    settings: dict[str, ExperimentSettings]
    dqn_models: dict[str, str] = field(default_factory=dict)


# --------------------------------------------------------------------------------------
# the section as the file writes it: every key required (the defaults live in params.yaml),
# nothing unknown; read through the generic loader, then resolved at its scale.

Experiment = Literal["lattice", "pachinko", "perturbed", "fear", "alignment", "separation-cohesion"]
Method = Literal["strombom", "simple-rule", "complex-rule", "field-flow", "dqn", "dqn-frames"]
Scale = Literal["laptop", "paper"]
CoefficientName = Literal["separation", "alignment", "cohesion", "obstacle", "fear"]
# A model's name is a folder name (data/models/<model>): lower-case words joined by - or _.
MODEL_NAME = re.compile(r"^[a-z0-9][a-z0-9_-]*$")


def _listed_once(name: str, items: Sequence) -> None:
    """Refuse an empty list, or an item listed twice (naming the item)."""
    if not items:
        raise InvalidValue(name, "expected a non-empty list")
    for k, item in enumerate(items):
        if item in items[:k]:
            raise InvalidValue(f"{name}[{k}]", f"{item} is listed twice")


def coefficient_ranges(ranges: dict[str, tuple[float, float]]) -> None:
    """Refuse a coefficient range whose low end exceeds its high end.

    :raises InvalidValue: naming ``ranges.<coefficient>``
    """
    for name, (low, high) in ranges.items():
        if low > high:
            raise InvalidValue(f"ranges.{name}", f"needs 0 <= low <= high, got {[low, high]}")


@dataclass(frozen=True, kw_only=True)
class ScaleCounts(RangeChecked):
    """One scale's counts of an experiment (``eval.<experiment>`` and its ``paper`` block).

    :param episodes: runs per cell
    :param max_steps: the episode limit: one for every value, or one per value
    """

    episodes: int = at_least(1, REQUIRED)
    max_steps: int | tuple[int, ...] = at_least(1, REQUIRED)


@dataclass(frozen=True, kw_only=True)
class ExperimentSection(ScaleCounts):
    """One experiment's subsection of ``eval`` as the file writes it: the laptop scale's counts,
    the paper's in ``paper``, the swept coefficient values, the flocks and the drawn ranges.

    :param values: the swept values (coefficient values here; goals, gaps or pairs in the subclasses)
    :param sheep: sheep counts (one cell per count)
    :param ranges: coefficients drawn per episode, ``name -> (low, high)``
    :param paper: the paper scale's counts
    """

    values: tuple[float, ...] = non_negative(REQUIRED)
    sheep: tuple[int, ...] = at_least(1, REQUIRED)
    ranges: dict[CoefficientName, tuple[float, float]] = field(default_factory=dict, metadata={RANGE: Range(0)})
    paper: ScaleCounts

    def __post_init__(self) -> None:
        super().__post_init__()
        _listed_once("values", self.values)
        if not self.sheep:
            raise InvalidValue("sheep", "expected a non-empty list")
        coefficient_ranges(self.ranges)

    def counts(self, scale: str) -> ScaleCounts:
        """The counts of ``scale``."""
        return self.paper if scale == "paper" else self

    def settings(self, scale: str) -> ExperimentSettings:
        """The experiment at ``scale``."""
        counts = self.counts(scale)
        return ExperimentSettings(
            values=self.values,
            sheep=self.sheep,
            ranges=self.ranges,
            episodes=counts.episodes,
            max_steps=counts.max_steps,
            map_seed=getattr(self, "map_seed", None),
        )


@dataclass(frozen=True, kw_only=True)
class LatticeSection(ExperimentSection):
    """``eval.lattice``: the goal areas swept."""

    values: tuple[Literal[tuple(LATTICE_GOALS)], ...] = non_negative(REQUIRED)


@dataclass(frozen=True, kw_only=True)
class PachinkoSection(ExperimentSection):
    """``eval.pachinko``: the goal areas swept."""

    values: tuple[Literal[tuple(PACHINKO_GOALS)], ...] = non_negative(REQUIRED)


@dataclass(frozen=True, kw_only=True)
class PerturbedSection(ExperimentSection):
    """``eval.perturbed``: the gap variants swept, every episode on its own seeded map.

    :param map_seed: the maps' seed
    """

    values: tuple[Literal[tuple(SHORT_FENCES_FOR_GAPS)], ...] = non_negative(REQUIRED)
    map_seed: int = non_negative(REQUIRED)


@dataclass(frozen=True, kw_only=True)
class PairsSection(ExperimentSection):
    """``eval.separation-cohesion``: [separation, cohesion] pairs swept."""

    values: tuple[tuple[float, float], ...] = non_negative(REQUIRED)


@dataclass(frozen=True, kw_only=True)
class EvalSection(RangeChecked):
    """The ``eval`` section as the file writes it (:meth:`resolved`: at its scale).

    :param scale: ``laptop`` or ``paper``: which counts run
    :param methods: methods run in every experiment
    :param experiments: which experiments run
    :param seed: first episode seed of every cell
    :param dqn_models: the learned shepherd's model of each experiment (a folder name)
    :param workers: processes a command spreads its episodes over
    """

    FILE_KEYS: ClassVar[dict[str, str]] = {"separation_cohesion": "separation-cohesion"}

    scale: Scale
    methods: tuple[Method, ...]
    experiments: tuple[Experiment, ...]
    seed: int = non_negative(REQUIRED)
    dqn_models: dict[Experiment, str]
    workers: int = at_least(1, REQUIRED)
    lattice: LatticeSection
    pachinko: PachinkoSection
    perturbed: PerturbedSection
    fear: ExperimentSection
    alignment: ExperimentSection
    separation_cohesion: PairsSection

    def __post_init__(self) -> None:
        super().__post_init__()
        _listed_once("methods", self.methods)
        _listed_once("experiments", self.experiments)
        for experiment, name in self.dqn_models.items():
            if not MODEL_NAME.match(name):
                raise InvalidValue(
                    f"dqn_models.{experiment}",
                    f"expected a model name (lower-case letters, digits, - and _; a folder name), got {name!r}",
                )
        # Only the active scale needs a limit per value, so narrowing values needs no edit of the other.
        for experiment in EXPERIMENTS:
            section = self.experiment(experiment)
            limits = section.counts(self.scale).max_steps
            if isinstance(limits, tuple) and len(limits) != len(section.values):
                at = f"{experiment}.paper.max_steps" if self.scale == "paper" else f"{experiment}.max_steps"
                raise InvalidValue(at, f"needs one limit per value ({len(section.values)}), got {len(limits)}")

    def experiment(self, name: str) -> ExperimentSection:
        """The subsection of experiment ``name``."""
        return getattr(self, name.replace("-", "_"))

    def resolved(self) -> EvalConfig:
        """The section at its scale."""
        return EvalConfig(
            scale=self.scale,
            methods=self.methods,
            experiments=self.experiments,
            seed=self.seed,
            workers=self.workers,
            settings={e: self.experiment(e).settings(self.scale) for e in EXPERIMENTS},
            dqn_models={e: self.dqn_models[e] for e in EXPERIMENTS if e in self.dqn_models},
        )


def load_eval_config(params: dict, source: str = "params.yaml") -> EvalConfig:
    """The ``eval`` section of a parsed params file, validated, with ``scale`` applied.

    :param params: the whole params mapping
    :param source: the file name, for error messages
    :raises ParamsError: on a missing, unknown or invalid key
    """
    return dataclass_from_section(
        EvalSection, section(params, SECTION, source), source, SECTION, every_key=True
    ).resolved()


# --------------------------------------------------------------------------------------
# cells


def _draw_seed(seed: int, condition: str) -> int:
    """A stable per-condition seed (crc32, not Python's salted ``hash``)."""
    return int(np.random.SeedSequence([seed, zlib.crc32(condition.encode("utf-8"))]).generate_state(1)[0])


def _conditions(experiment: str, s: ExperimentSettings, behaviour: Coefficients):
    """(condition, scenario, gaps, field environment, sheep, distribution, x_name, x_value,
    max_steps) rows."""
    ranges = tuple((name, low, high) for name, (low, high) in s.ranges.items())
    fixed = CoefficientDistribution(behaviour, ranges)
    rows = []
    for sheep in s.sheep:
        # The sheep count enters the name only where an experiment has several.
        suffix = f"-{sheep}sheep" if len(s.sheep) > 1 else ""
        for value in s.values:
            limit = s.max_steps_for(value)
            if experiment in ("lattice", "pachinko"):
                name = f"{experiment}-goal{value}"
                rows.append((name + suffix, name, None, name, sheep, fixed, "goal", value, limit))
            elif experiment == "perturbed":
                rows.append(
                    (
                        f"perturbed-{value}gap{suffix}",
                        None,
                        value,
                        THREE_LAYER_FIELD,
                        sheep,
                        fixed,
                        "gaps",
                        value,
                        limit,
                    )
                )
            elif experiment == "separation-cohesion":
                separation, cohesion = value
                dist = CoefficientDistribution(replace(behaviour, separation=separation, cohesion=cohesion), ranges)
                label = f"{separation:g}/{cohesion:g}"
                rows.append(
                    (
                        f"{experiment}-{separation:g}-{cohesion:g}{suffix}",
                        ROBUSTNESS_MAP,
                        None,
                        THREE_LAYER_FIELD,
                        sheep,
                        dist,
                        "separation/cohesion",
                        label,
                        limit,
                    )
                )
            else:  # fear, alignment: one coefficient swept
                dist = CoefficientDistribution(
                    replace(behaviour, **{experiment: value}), tuple(r for r in ranges if r[0] != experiment)
                )
                rows.append(
                    (
                        f"{experiment}-{value:g}{suffix}",
                        ROBUSTNESS_MAP,
                        None,
                        THREE_LAYER_FIELD,
                        sheep,
                        dist,
                        experiment,
                        value,
                        limit,
                    )
                )
    return rows


def build_cells(
    config: EvalConfig,
    behaviour: Coefficients | None = None,
    experiments: Sequence[str] | None = None,
    methods: Sequence[str] | None = None,
) -> list[Cell]:
    """Every cell of the chosen experiments and methods, in a stable order.

    :param config: the parsed ``eval`` section
    :param behaviour: the base coefficients (params.yaml ``behaviour``; default the paper's)
    :param experiments: a subset of ``config.experiments`` (default: all of them)
    :param methods: a subset of ``config.methods`` (default: all of them)
    """
    behaviour = behaviour or Coefficients()
    cells = []
    for experiment in experiments or config.experiments:
        s = config.settings[experiment]
        for condition, scenario, gaps, env, sheep, dist, x_name, x_value, limit in _conditions(
            experiment, s, behaviour
        ):
            for method in methods or config.methods:
                cells.append(
                    Cell(
                        id=f"{condition}-{method}",
                        experiment=experiment,
                        method=method,
                        condition=condition,
                        scenario=scenario,
                        gaps=gaps,
                        field_environment=env,
                        sheep=sheep,
                        coefficients=dist,
                        episodes=s.episodes,
                        max_steps=limit,
                        seed=config.seed,
                        draw_seed=_draw_seed(config.seed, condition),
                        map_seed=s.map_seed,
                        x_name=x_name,
                        x_value=x_value,
                    )
                )
    return cells


def perturbed_maps(
    gaps: int,
    episodes: int,
    map_seed: int,
    bounds: PerturbationBounds = PerturbationBounds(),
    max_steps: int | None = None,
    geometry: LayoutGeometry = LayoutGeometry(),
    first: int = 0,
) -> list[Scenario]:
    """The perturbed test maps of a gap variant: map k from ``default_rng([map_seed, gaps, k])``.

    The same recipe as the scenarios stage's ``three-layer-<g>gap-p<NNN>`` files, so with
    ``map_seed`` equal to ``scenarios.seed`` the first maps are exactly those files. Every
    map keeps the variant's gap count (``keep_gap_count=True``).

    :param first: index of the first map (episode chunks of one cell)
    """
    return [
        perturbed_three_layer(
            gaps,
            np.random.default_rng([map_seed, int(gaps), k]),
            bounds,
            max_steps,
            geometry,
            name=f"three-layer-{gaps}gap-p{k:03d}",
            keep_gap_count=True,
        )
        for k in range(first, first + episodes)
    ]


def select_cells(
    config: EvalConfig, behaviour: Coefficients, group: str | None, method: str | None, cell: str | None
) -> tuple[list[Cell], list[Cell]]:
    """The cells of ``eval`` that the options ``--group``, ``--method`` and ``--cell`` choose.

    :param config: the ``eval`` section
    :param behaviour: the ``behaviour`` section
    :param group: an experiment or a group number (None: every experiment of ``eval.experiments``)
    :param method: one method (None: every method of ``eval.methods``)
    :param cell: one cell id (None: every cell of the chosen experiments and methods)
    :return: the cells to run, and every cell of the chosen experiments and methods (the
        cells of their output folders)
    :raises HerdflowError: an unknown group, method or cell
    """
    experiments = list(config.experiments)
    if group is not None:
        if group in EXPERIMENTS:
            experiments = [group]
        elif group in {str(g) for g in GROUP_OF.values()}:
            experiments = [e for e in EXPERIMENTS if str(GROUP_OF[e]) == group]
        else:
            raise HerdflowError(f"--group: unknown group {group!r} (choose from 1, 2, 3, {', '.join(EXPERIMENTS)})")
    methods = list(config.methods)
    if method is not None:
        if method not in EVAL_METHODS:
            raise HerdflowError(f"--method: unknown method {method!r} (choose from {', '.join(EVAL_METHODS)})")
        methods = [method]
    cells = build_cells(config, behaviour, experiments, methods)
    if cell is not None:
        chosen = [c for c in cells if c.id == cell]
        if not chosen:
            known = ", ".join(c.id for c in cells[:6])
            raise HerdflowError(
                f"--cell: no cell {cell!r} in the chosen experiments and methods "
                f"(e.g. {known}{', ...' if len(cells) > 6 else ''})"
            )
        cells = chosen
    return cells, build_cells(config, behaviour, experiments, methods)
