"""The paper's two-step search for the field parameters of one environment (the paper's Sec. IV-A.2).

Step 1: α = 1, γ = δ = 0, β over its grid (paper: 0…1 step 0.05) → β*.
Step 2: α = 1, β = β*, every (γ, δ) of the grid (paper: γ 1…100 step 5, δ 0…1 step 0.2,
δ step at least 1/d_obst_max) → (γ*, δ*).

Each tried value runs all its episodes as one batched field-flow call, with the same
seeds for every value (common random numbers, so values are compared on equal draws).
Objective (lower is better)::

    w_time · mean(T / T_max) + w_radius · mean(R_max / R_norm)

with T the completion step (failures count as the limit T_max) and R_max the episode's
largest flock radius. A value whose field is identical to one already tried (δ = 0 makes
every γ the same field) reuses that value's results instead of re-running them.

Typical use::

    result = optimize_field(scenario, OptimizerParams(runs=20), FieldParams())
    result.best, result.rows
"""

from __future__ import annotations

import hashlib
import math
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from typing import Callable, Iterator, Sequence

import numpy as np

from herdflow.engine import RayCluster
from herdflow.errors import HerdflowError, InvalidValue
from herdflow.field.flow import FlowResult, run_field_flow
from herdflow.field.potential import FieldGeometry, FieldParams, PotentialField
from herdflow.ranges import Range, RangeChecked, at_least, non_negative, per_position, positive
from herdflow.scenario.schema import Scenario
from herdflow.sim import Coefficients, FlockSimulator, SimParams

SWEEP_COLUMNS = (
    "step",
    "alpha",
    "beta",
    "gamma",
    "delta",
    "runs",
    "success_rate",
    "mean_time_steps",
    "mean_completion_steps",
    "mean_max_radius_m",
    "objective",
    "reused",
)


# The ranges of a search grid's entries: beta and delta lie in [0, 1], gamma >= 0, a step > 0.
_UNIT = Range(0.0, 1.0)
_NON_NEGATIVE = Range(0.0)
_STEP = Range(0.0, low_open=True)


@dataclass(frozen=True)
class OptimizerParams(RangeChecked):
    """Settings of the two-step search (``params.yaml: field.optimize``).

    :param runs: episodes per tried value (paper: 100)
    :param n_sheep: sheep per episode (paper: 7)
    :param seed: first episode seed; value k's episodes use seeds seed … seed+runs-1
    :param beta_grid: (start, stop, step) of β in step 1 (paper: 0, 1, 0.05)
    :param gamma_grid: (start, stop, step) of γ in step 2 (paper: 1, 100, 5)
    :param delta_grid: (start, stop, step) of δ in step 2 (paper: 0, 1, 0.2); the step is
        raised to 1/d_obst_max when smaller (finer steps repeat the same cells)
    :param weight_time: weight of the normalised completion time in the objective
    :param weight_radius: weight of the normalised maximum radius in the objective
    :param radius_norm_m: radius that normalises the maximum group radius, metres
    :param max_steps: episode limit; 0 for the scenario's own
    :param workers: processes sharing the values of one step (each value is still one
        batched call); 1 runs in this process
    """

    runs: int = at_least(1, 100)
    n_sheep: int = at_least(1, 7)
    seed: int = non_negative(0)
    # (start, stop) within the parameter's own range, a step > 0.
    beta_grid: tuple = per_position((0.0, 1.0, 0.05), _UNIT, _UNIT, _STEP)
    gamma_grid: tuple = per_position((1.0, 100.0, 5.0), _NON_NEGATIVE, _NON_NEGATIVE, _STEP)
    delta_grid: tuple = per_position((0.0, 1.0, 0.2), _UNIT, _UNIT, _STEP)
    weight_time: float = non_negative(1.0, "0: time does not count")
    weight_radius: float = non_negative(1.0, "0: the radius does not count")
    radius_norm_m: float = positive(8.0)
    max_steps: int = non_negative(0, "0: each scenario's own limit")
    workers: int = at_least(1, 1)

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("beta_grid", "gamma_grid", "delta_grid"):
            grid = getattr(self, name)
            if grid[1] < grid[0]:
                raise InvalidValue(name, f"expected [start, stop, step] with stop >= start, got {list(grid)}")
            object.__setattr__(self, name, tuple(float(v) for v in grid))


@dataclass(frozen=True)
class FieldSection:
    """Section ``field`` of the parameters file: the field before optimisation and its search.

    :param potential: the potential field's parameters (``field.potential``)
    :param optimize: the two-step search's settings (``field.optimize``)
    """

    potential: FieldParams = field(default_factory=FieldParams)
    optimize: OptimizerParams = field(default_factory=OptimizerParams)


def grid_values(start: float, stop: float, step: float) -> np.ndarray:
    """start, start+step, … up to stop (inclusive within round-off), rounded to 1e-9."""
    count = int(math.floor((stop - start) / step + 1e-9)) + 1
    return np.round(start + step * np.arange(count), 9)


@dataclass
class SweepRow:
    """One tried parameter value and its aggregate metrics."""

    step: int
    alpha: float
    beta: float
    gamma: float
    delta: float
    runs: int
    success_rate: float
    mean_time_steps: float
    mean_completion_steps: float
    mean_max_radius_m: float
    objective: float
    reused: bool = False

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass
class OptimizationResult:
    """The outcome: the chosen (1, β*, γ*, δ*), the sweep table and the chosen field.

    :param best: the chosen field parameters
    :param best_row: the step-2 row of the chosen value
    :param beta_row: the step-1 row of β*
    :param rows: every tried value, step 1 then step 2, in sweep order
    :param field: the field built with ``best``
    :param seconds: wall time of the search (not in :meth:`to_json`: the same search writes
        the same ``field.json``)
    """

    best: FieldParams
    best_row: SweepRow
    beta_row: SweepRow
    rows: list[SweepRow]
    field: PotentialField
    seconds: float
    settings: OptimizerParams = field(default_factory=OptimizerParams)

    def to_json(self, scenario_name: str = "") -> dict:
        """``field.json``: α, β, γ, δ, the objective values and the search settings."""
        return {
            "scenario": scenario_name,
            "alpha": self.best.alpha,
            "beta": self.best.beta,
            "gamma": self.best.gamma,
            "delta": self.best.delta,
            "objective": self.best_row.objective,
            "objective_step1": self.beta_row.objective,
            "success_rate": self.best_row.success_rate,
            "mean_completion_steps": self.best_row.mean_completion_steps,
            "mean_max_radius_m": self.best_row.mean_max_radius_m,
            "values_tried": len(self.rows),
            "field": self.field.to_json(),
            "optimizer": asdict(self.settings),
        }


def objective(result: FlowResult, settings: OptimizerParams) -> float:
    """Normalised completion time plus normalised maximum radius, each in [0, 1].

    A failed run counts at its worst on both: the time limit, and the failure radius
    ``radius_norm_m`` (so a flock that never leaves the start, small as it stays, never
    beats one that reaches the goal). A successful flock that strung out beyond the
    failure radius counts as that radius.
    """
    time_term = float(np.mean(result.time_for_objective / result.max_steps))
    radius = np.where(result.success, np.minimum(result.max_radius, settings.radius_norm_m), settings.radius_norm_m)
    radius_term = float(np.mean(radius / settings.radius_norm_m))
    return settings.weight_time * time_term + settings.weight_radius * radius_term


def _row(step: int, params: FieldParams, result: FlowResult, settings: OptimizerParams) -> SweepRow:
    ok = result.success
    return SweepRow(
        step=step,
        alpha=params.alpha,
        beta=params.beta,
        gamma=params.gamma,
        delta=params.delta,
        runs=len(ok),
        success_rate=float(ok.mean()),
        mean_time_steps=float(result.time_for_objective.mean()),
        mean_completion_steps=float(result.steps[ok].mean()) if ok.any() else float("nan"),
        mean_max_radius_m=float(result.max_radius.mean()),
        objective=objective(result, settings),
    )


# Worker state: one simulator and geometry per process, set by _init_worker.
_WORKER: dict = {}


def _init_worker(
    scenario: Scenario,
    geometry: FieldGeometry,
    sim_params: SimParams,
    coefficients: Coefficients,
    settings: OptimizerParams,
    serial: bool,
) -> None:
    # Serial kernels inside worker processes: threads of a parallel kernel would compete
    # with the other workers for the same cores.
    sim = (
        FlockSimulator(sim_params, parallel_threshold=np.iinfo(np.int64).max) if serial else FlockSimulator(sim_params)
    )
    _WORKER.update(scenario=scenario, geometry=geometry, coefficients=coefficients, settings=settings, sim=sim)


def _evaluate_task(setup: tuple, key: str, params: FieldParams) -> FlowResult:
    """A Ray task: one tried value, on this worker process's simulator of the search ``key``."""
    if _WORKER.get("key") != key:
        _init_worker(*setup, True)  # serial kernels: each task holds one CPU
        _WORKER["key"] = key
    return _evaluate(params)


def _evaluate(params: FieldParams) -> FlowResult:
    """All runs of one parameter value: one batched field-flow call."""
    w = _WORKER
    settings: OptimizerParams = w["settings"]
    field_ = PotentialField(w["geometry"], params)
    seeds = range(settings.seed, settings.seed + settings.runs)
    return run_field_flow(
        w["sim"],
        w["scenario"],
        seeds,
        settings.n_sheep,
        field_,
        coefficients=w["coefficients"],
        max_steps=settings.max_steps or None,
    )


def _field_key(geometry: FieldGeometry, params: FieldParams) -> str:
    """Identity of the field a value produces (equal keys give equal simulations)."""
    potential = PotentialField(geometry, params).potential
    return hashlib.sha1(np.ascontiguousarray(potential).tobytes()).hexdigest()


def optimize_field(
    scenario: Scenario,
    settings: OptimizerParams | None = None,
    base: FieldParams | None = None,
    sim_params: SimParams | None = None,
    coefficients: Coefficients | None = None,
    progress: Callable[[SweepRow, int, int], None] | None = None,
    cluster: RayCluster | None = None,
) -> OptimizationResult:
    """Run the two-step search on one scenario.

    :param scenario: the environment
    :param settings: run counts, grids and objective weights
    :param base: the non-searched field settings (cell, grad_radius, force scale); its α is kept
    :param sim_params: simulator constants
    :param coefficients: the sheep's behaviour (fear is switched off: the field replaces it)
    :param progress: called after each tried value with (row, index, total)
    :param cluster: a Ray cluster: each tried value is a task there (``settings.workers``
        is then unused); the same rows as on this machine
    :raises EngineError: naming the value whose task failed on the cluster
    """
    settings = settings or OptimizerParams()
    base = base or FieldParams()
    sim_params = sim_params or SimParams()
    coefficients = coefficients or Coefficients()
    started = time.perf_counter()
    geometry = FieldGeometry.build(scenario, base.cell)

    betas = grid_values(*settings.beta_grid)
    gammas = grid_values(*settings.gamma_grid)
    d_start, d_stop, d_step = settings.delta_grid
    if geometry.d_obst_max > 0:
        d_step = max(d_step, 1.0 / geometry.d_obst_max)
    deltas = grid_values(d_start, d_stop, d_step)
    for name, values, lo, hi in (("beta", betas, 0.0, 1.0), ("delta", deltas, 0.0, 1.0)):
        if values.min() < lo or values.max() > hi:
            raise HerdflowError(f"optimiser: the {name} grid must stay within [{lo:g}, {hi:g}]")
    if gammas.min() < 0:
        raise HerdflowError("optimiser: the gamma grid must be >= 0")
    total = len(betas) + len(gammas) * len(deltas)

    workers = 1 if cluster is not None else min(settings.workers, total)
    init_args = (scenario, geometry, sim_params, coefficients, settings, workers > 1)
    pool = ProcessPoolExecutor(workers, initializer=_init_worker, initargs=init_args) if workers > 1 else None
    if pool is None and cluster is None:
        _init_worker(*init_args)

    def mapper(function: Callable, values) -> Iterator[FlowResult]:
        if pool is not None:
            return pool.map(function, values)
        if cluster is None:
            return map(function, values)
        values = list(values)
        labels = [f"{scenario.name}: field value beta={p.beta:g} gamma={p.gamma:g} delta={p.delta:g}" for p in values]
        return cluster.map(_evaluate_task, init_args[:5], values, labels=labels)

    cache: dict[str, FlowResult] = {}
    rows: list[SweepRow] = []

    def sweep(step: int, candidates: Sequence[FieldParams]) -> list[SweepRow]:
        keys = [_field_key(geometry, p) for p in candidates]
        todo: dict[str, FieldParams] = {}
        for k, p in zip(keys, candidates):
            if k not in cache and k not in todo:
                todo[k] = p
        results = zip(todo, mapper(_evaluate, todo.values()))  # lazy: in order, as they finish
        out = []
        first_use = set(todo)
        for k, p in zip(keys, candidates):
            while k not in cache:
                done_key, result = next(results)
                cache[done_key] = result
            row = _row(step, p, cache[k], settings)
            row.reused = k not in first_use
            first_use.discard(k)
            out.append(row)
            rows.append(row)
            if progress is not None:
                progress(row, len(rows), total)
        return out

    try:
        step1 = sweep(1, [base.with_values(beta=float(b), gamma=0.0, delta=0.0) for b in betas])
        beta_row = min(step1, key=lambda r: r.objective)  # first of equals: the sweep order
        step2 = sweep(
            2, [base.with_values(beta=beta_row.beta, gamma=float(g), delta=float(d)) for g in gammas for d in deltas]
        )
        best_row = min(step2, key=lambda r: r.objective)
    finally:
        if pool is not None:
            pool.shutdown()
    best = base.with_values(beta=best_row.beta, gamma=best_row.gamma, delta=best_row.delta)
    return OptimizationResult(
        best=best,
        best_row=best_row,
        beta_row=beta_row,
        rows=rows,
        field=PotentialField(geometry, best),
        seconds=time.perf_counter() - started,
        settings=settings,
    )
