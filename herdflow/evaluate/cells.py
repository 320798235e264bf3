"""Running evaluation cells (:mod:`herdflow.evaluate.suites`), optionally on several processes.

A cell's K episodes are split into ``workers`` contiguous chunks; worker w runs chunk w
of *every* cell, so the maps it generates and the roadmaps and fields it builds for
chunk w of one cell are reused by the other cells of the same condition family (the 7-
and the 8-sheep cells of a gap variant draw the same maps). Episode k of a cell always
has seed ``cell.seed + k``, coefficients ``cell.draw_coefficients()[k]`` and (perturbed)
map k, whatever the chunking, so the numbers do not depend on ``workers``.

With a Ray cluster (:class:`herdflow.engine.RayCluster`) each chunk is a task of its own,
the cell's episodes cut into as many chunks as the cluster has CPUs; the context (the maps,
the field parameters and the model file's bytes) travels once through the object store, and
each worker process keeps one :class:`CellWorker` per context, so its caches serve every
chunk it runs.

Pure computation: the caller loads the fixed maps and field parameters and passes them in.
"""

from __future__ import annotations

import multiprocessing
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable, Sequence

from herdflow.engine import RayCluster, local_file, worker_cached
from herdflow.errors import HerdflowError
from herdflow.evaluate.controllers import make_controller
from herdflow.evaluate.metrics import EpisodeMetrics, aggregate
from herdflow.evaluate.runner import RolloutResult, rollout_json, run_rollout
from herdflow.evaluate.seeds import ModelRun, seed_spread, widest_interval
from herdflow.evaluate.suites import Cell, perturbed_maps
from herdflow.field.potential import FieldParams, PotentialField
from herdflow.scenario.layouts import LayoutGeometry, PerturbationBounds
from herdflow.scenario.schema import Scenario
from herdflow.shepherds import LEARNED_METHODS
from herdflow.shepherds.params import ShepherdsParams
from herdflow.sim import SimParams

# Cells with fewer episodes per worker than this run whole on one worker (chunks this small
# would spend more on process start-up and roadmap building than they save).
MIN_EPISODES_PER_CHUNK = 4

CellProgress = Callable[[Cell, RolloutResult], None]


@dataclass(frozen=True)
class CellContext:
    """Everything a worker needs besides the cells (picklable).

    :param sim_params: the ``sim`` section
    :param shepherd_params: the ``shepherds`` section
    :param fixed_maps: the fixed maps by name (every cell's ``scenario``)
    :param field_params: the field-flow parameters by field environment
    :param bounds: the perturbation bounds (``scenarios.perturbation``)
    :param geometry: the layout sizes (``scenarios.geometry``)
    :param model: the trained model of the ``dqn`` method (None when no cell uses it)
    :param env_params: the ``env`` section (:class:`~herdflow.env.EnvParams`) the dqn method
        observes and acts with (None: the defaults)
    :param record_every: trace every cell's episodes for a recording, one sample at most
        every this many simulation steps (``record.every``); 0 traces nothing
    """

    sim_params: SimParams
    shepherd_params: ShepherdsParams
    fixed_maps: dict[str, Scenario]
    field_params: dict[str, FieldParams]
    bounds: PerturbationBounds = PerturbationBounds()
    geometry: LayoutGeometry = LayoutGeometry()
    model: str | None = None
    record_every: int = 0
    env_params: Any = None


def chunks(episodes: int, workers: int) -> list[tuple[int, int]]:
    """``(first, count)`` of each worker's share of a cell, in order (empty shares dropped)."""
    parts = max(1, min(workers, episodes // MIN_EPISODES_PER_CHUNK))
    base, extra = divmod(episodes, parts)
    out, first = [], 0
    for p in range(parts):
        count = base + (1 if p < extra else 0)
        out.append((first, count))
        first += count
    return out


class CellWorker:
    """Runs chunks of cells, keeping one controller per method so caches are shared: what each
    evaluation process runs, and what a probe runs to play one cell's episodes as the evaluate
    stage does (:meth:`run`).

    :param context: the maps, parameters and model every cell needs
    """

    def __init__(self, context: CellContext) -> None:
        self.context = context
        self._controllers: dict = {}
        self._maps: dict = {}
        self._model = None

    def _controller(self, cell: Cell):
        # field-flow and the learned shepherds (their observation's field line) use the field of the cell's map family.
        key = (cell.method, cell.field_environment if cell.method in ("field-flow", *LEARNED_METHODS) else None)
        if key not in self._controllers:
            options = {}
            if cell.method == "field-flow":
                options["field_params"] = self.context.field_params[cell.field_environment]
            elif cell.method in LEARNED_METHODS:
                if self._model is None:  # loaded once per worker, shared by its dqn controllers
                    from herdflow.rl.shepherd import load_model  # the learner's env and torch: dqn cells only

                    self._model = load_model(self.context.model)
                options.update(
                    model=self._model,
                    field_params=self.context.field_params[cell.field_environment],
                    env_params=self.context.env_params,
                )
            self._controllers[key] = make_controller(cell.method, self.context.shepherd_params, **options)
        return self._controllers[key]

    def _scenarios(self, cell: Cell, first: int, count: int) -> Scenario | list[Scenario]:
        if cell.gaps is None:
            return self.context.fixed_maps[cell.scenario]
        maps = []
        for k in range(first, first + count):
            key = (cell.gaps, cell.map_seed, k, cell.max_steps)
            if key not in self._maps:
                self._maps[key] = perturbed_maps(
                    cell.gaps, 1, cell.map_seed, self.context.bounds, cell.max_steps, self.context.geometry, first=k
                )[0]
            maps.append(self._maps[key])
        return maps

    def run(self, cell: Cell, first: int, count: int) -> tuple[list[EpisodeMetrics], float, float, list | None]:
        """Episodes ``first .. first + count - 1`` of ``cell``: (records, wall seconds, CPU seconds,
        traces numbered by their episode in the cell, or None when not recording).

        :param cell: the cell
        :param first: its first episode to run (episode seeds and maps follow the number)
        :param count: how many episodes
        """
        started, cpu = time.perf_counter(), time.process_time()
        coefficients = cell.draw_coefficients()[first : first + count]
        result = run_rollout(
            self._scenarios(cell, first, count),
            self._controller(cell),
            episodes=count,
            seed=cell.seed + first,
            n_sheep=cell.sheep,
            coefficients=coefficients,
            max_steps=cell.max_steps,
            sim_params=self.context.sim_params,
            control_interval=self.context.shepherd_params.control_interval,
            record_every=self.context.record_every,
        )
        traces = None
        if result.traces is not None:
            traces = [replace(t, episode=first + t.episode) for t in result.traces]
        return result.episodes, time.perf_counter() - started, time.process_time() - cpu, traces


def _one_torch_thread() -> None:
    """One torch thread per worker process (dqn cells): the same bits on every machine.

    MKL's matrix products give the same bits only at a fixed thread count, so a worker's
    thread count may not follow the machine's cores; ``eval.workers`` spreads a stage over
    them instead. One thread per process also keeps torch's spinning OpenMP threads from
    slowing a dqn cell 6-fold (measured: 26 s against 4.4 s for 4 × 1000 steps with 2
    workers on 2 cores). numba keeps its threads: its workqueue layer does not spin, and an
    episode's numbers do not depend on the thread that steps it.
    """
    import torch

    torch.set_num_threads(1)


def _run_share(context: CellContext, tasks: list[tuple[Cell, int, int]]) -> list[tuple]:
    """One worker process's share: its chunk of every cell, in order."""
    if any(cell.method in LEARNED_METHODS for cell, _, _ in tasks):  # torch is imported only then
        _one_torch_thread()
    worker = CellWorker(context)
    return [(cell.id, first, *worker.run(cell, first, count)) for cell, first, count in tasks]


@dataclass
class CellResult(RolloutResult):
    """A cell's rollout result plus the CPU time its chunks used (process time, numba threads included).

    :param cpu_seconds: CPU seconds summed over the cell's chunks
    """

    cpu_seconds: float = 0.0


def _result(cell: Cell, parts: list[tuple[int, list[EpisodeMetrics], float, float]]) -> CellResult:
    parts = sorted(parts, key=lambda p: p[0])
    records = [ep for part in parts for ep in part[1]]
    traces = [t for part in parts for t in part[4]] if all(p[4] is not None for p in parts) else None
    scenario = cell.scenario or f"three-layer-{cell.gaps}gap-p000..p{cell.episodes - 1:03d}"
    return CellResult(
        scenario,
        cell.method,
        records,
        aggregate(records),
        sum(p[2] for p in parts),
        traces=traces,
        cpu_seconds=sum(p[3] for p in parts),
    )


def _run_chunk(shared: tuple[CellContext, bytes | None], key: str, task: tuple[Cell, int, int]) -> tuple:
    """A Ray task: one chunk of one cell, on the worker process's :class:`CellWorker` of this context."""
    context, model_bytes = shared
    cell, first, count = task
    if cell.method in LEARNED_METHODS:
        _one_torch_thread()

    def build() -> tuple[str | None, CellWorker]:  # once per worker and context, not per chunk
        model = context.model if model_bytes is None else str(local_file(model_bytes, ".zip"))
        return model, CellWorker(replace(context, model=model))

    model, worker = worker_cached(f"cells:{key}", build)
    try:
        return worker.run(cell, first, count)
    except HerdflowError as exc:  # the user's name of the model file, not this node's copy
        if model == context.model:
            raise
        raise HerdflowError(str(exc).replace(model, str(context.model))) from None


def _run_cells_on(
    cluster: RayCluster, cells: Sequence[Cell], context: CellContext, progress: CellProgress | None
) -> dict[str, CellResult]:
    """:func:`run_cells` on a Ray cluster: every chunk a task, the results gathered here."""
    tasks = [(cell, first, count) for cell in cells for first, count in chunks(cell.episodes, cluster.cpus)]
    model = context.model
    model_bytes = Path(model).read_bytes() if model is not None and Path(model).is_file() else None
    labels = [f"cell {cell.id} (episodes {first}-{first + count - 1})" for cell, first, count in tasks]
    parts: dict[str, list] = {cell.id: [] for cell in cells}
    left = {cell.id: sum(1 for t in tasks if t[0].id == cell.id) for cell in cells}
    results: dict[str, CellResult] = {}
    for (cell, first, _), part in zip(tasks, cluster.map(_run_chunk, (context, model_bytes), tasks, labels=labels)):
        parts[cell.id].append((first, *part))
        left[cell.id] -= 1
        if not left[cell.id]:
            results[cell.id] = _result(cell, parts[cell.id])
            if progress is not None:
                progress(cell, results[cell.id])
    return {cell.id: results[cell.id] for cell in cells}


def run_cells(
    cells: Sequence[Cell],
    context: CellContext,
    workers: int = 1,
    progress: CellProgress | None = None,
    cluster: RayCluster | None = None,
) -> dict[str, CellResult]:
    """Run every cell; returns its :class:`CellResult` by cell id (in ``cells`` order).

    :param workers: processes (1: everything in this process, in order; with a dqn cell,
        this process's torch then keeps one thread, as every worker's)
    :param progress: called once per finished cell (in this process)
    :param cluster: a Ray cluster to run the chunks on instead (``workers`` is then unused)
    :raises EngineError: naming the cell of a chunk that failed on the cluster
    """
    if cluster is not None and cells:
        return _run_cells_on(cluster, cells, context, progress)
    plans = {cell.id: chunks(cell.episodes, workers) for cell in cells}
    parts: dict[str, list] = {cell.id: [] for cell in cells}
    results: dict[str, RolloutResult] = {}
    # Field-flow has no shepherd to plan for: its cells take a second or two, less than
    # starting worker processes would.
    cheap = all(cell.method == "field-flow" for cell in cells)
    if workers <= 1 or cheap or sum(len(p) for p in plans.values()) <= 1:
        if any(cell.method in LEARNED_METHODS for cell in cells):
            _one_torch_thread()  # this process's torch then keeps one thread
        worker = CellWorker(context)
        for cell in cells:
            for first, count in plans[cell.id]:
                parts[cell.id].append((first, *worker.run(cell, first, count)))
            results[cell.id] = _result(cell, parts[cell.id])
            if progress is not None:
                progress(cell, results[cell.id])
        return results
    shares: list[list] = [[] for _ in range(workers)]
    for cell in cells:
        plan = plans[cell.id]
        for w, (first, count) in enumerate(plan):
            # Single-chunk cells go to the least loaded worker (by episode-steps).
            target = (
                w if len(plan) > 1 else min(range(workers), key=lambda i: sum(t[2] * t[0].max_steps for t in shares[i]))
            )
            shares[target].append((cell, first, count))
    # "spawn": numba's thread pool does not survive a fork of a process that already used it.
    with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = [pool.submit(_run_share, context, share) for share in shares if share]
        for future in futures:
            for cell_id, first, *part in future.result():
                parts[cell_id].append((first, *part))
    for cell in cells:
        results[cell.id] = _result(cell, parts[cell.id])
        if progress is not None:
            progress(cell, results[cell.id])
    return results


def cell_json(cell: Cell, result: CellResult) -> dict:
    """A cell's metrics document: the ``rollout --json`` document (docs/method.md) plus the cell's description.

    It holds no wall-clock figure (``result.wall_seconds``, ``result.cpu_seconds``): the same
    cell gives the same document on every run.
    """
    s = result.summary
    document = {**cell.info(), **rollout_json(result)}
    document.update(
        {
            "std_completion_steps": s.std_completion_steps,
            "std_path_length_m": s.std_path_length_m,
            "std_max_radius_m": s.std_max_radius_m,
            "std_energy_per_s": s.std_energy_per_s,
            "successes": s.successes,
        }
    )
    return document


@dataclass(frozen=True)
class SeedResult:
    """One trained model's result on a cell (a run of the learned shepherd's training).

    :param run: the run's name, e.g. ``seed-0`` (``model`` for a single ``--model`` file)
    :param seed: its training seed (None where unknown; ``train_seed`` in the document, whose
        ``seed`` is the cell's first episode seed)
    :param model: the model file it played with
    :param result: its result on the cell
    """

    run: str
    seed: int | None
    model: str
    result: CellResult


def seeded_cell_json(cell: Cell, seeds: Sequence[SeedResult]) -> dict:
    """A cell's document when several models played it (docs/method.md, evaluation).

    The fields of :func:`cell_json` hold what the runs give together: ``success_rate`` is
    the mean of the runs' rates (:func:`herdflow.evaluate.seeds.seed_spread`),
    ``success_ci95`` the widest of their Wilson intervals, ``successes`` the sum over every
    run's episodes (``episodes`` stays the count each run played), the quality means and
    standard deviations are over the successful episodes of every run. Beside them:
    ``seed_count``, ``success_rate_min``/``_max``, ``seed_success_rates`` (run name -> rate)
    and ``seeds``, one block per run with its own result and its episodes (``runs``).

    :param cell: the cell
    :param seeds: every model's result, in run order (at least one)
    """
    counts = {s.result.summary.episodes for s in seeds}
    if len(counts) != 1:  # the mean of rates over different episodes would compare nothing
        raise HerdflowError(f"{cell.id}: the runs played different episode counts {sorted(counts)}")
    spread = seed_spread([s.result.summary.success_rate for s in seeds])
    records = [ep for s in seeds for ep in s.result.episodes]
    first = seeds[0].result
    pooled = CellResult(
        first.scenario,
        first.method,
        records,
        aggregate(records),
        sum(s.result.wall_seconds for s in seeds),
        cpu_seconds=sum(s.result.cpu_seconds for s in seeds),
    )
    document = cell_json(cell, pooled)
    document.pop("runs")  # every run's episodes are in its own block
    document.update(
        {
            "episodes": counts.pop(),
            "success_rate": spread.mean,
            "success_ci95": list(widest_interval([s.result.summary.success_ci95 for s in seeds])),
            "seed_count": spread.count,
            "success_rate_min": spread.low,
            "success_rate_max": spread.high,
            "seed_success_rates": {s.run: s.result.summary.success_rate for s in seeds},
            "seeds": [
                {"run": s.run, "train_seed": s.seed, "model": s.model, **_without_cell(cell, cell_json(cell, s.result))}
                for s in seeds
            ],
        }
    )
    return document


def _without_cell(cell: Cell, document: dict) -> dict:
    """A cell document less the cell's description (a run's block repeats none of it but the
    scenario: the maps it played)."""
    info = set(cell.info()) - {"scenario"}
    return {k: v for k, v in document.items() if k not in info}


def play_cells(
    cells: Sequence[Cell],
    context: CellContext,
    plays: dict[str, Sequence[ModelRun]],
    workers: int = 1,
    progress_of: Callable[[ModelRun | None, bool], CellProgress | None] | None = None,
    cluster: RayCluster | None = None,
) -> tuple[dict[str, dict], dict[str, CellResult], dict[str, dict[str, float]]]:
    """Play every cell: the rule cells once, the dqn cells once with each model of their experiment.

    Every model plays the same episodes of a cell (they follow ``eval.seed``, not the
    model); only the first model of each set is traced (``context.record_every``).

    :param cells: the cells to play
    :param context: what every cell needs (its ``model`` is replaced by each run's)
    :param plays: the models each experiment's dqn cells play, by experiment
    :param workers: processes (:func:`run_cells`)
    :param cluster: a Ray cluster to play them on instead (:func:`run_cells`)
    :param progress_of: the progress callback of a run (None for the rule cells) and
        whether it is one of several
    :return: each cell's document (:func:`cell_json`, or :func:`seeded_cell_json` of its
        models' results), each cell's result (a dqn cell's: its first model's), and each
        cell's worker and CPU seconds (a dqn cell's: summed over its models), by cell id
    """
    progress_of = progress_of or (lambda run, several: None)
    rule_cells = [c for c in cells if c.method not in LEARNED_METHODS]
    dqn_cells = [c for c in cells if c.method in LEARNED_METHODS]
    results = run_cells(rule_cells, context, workers, progress_of(None, False), cluster) if rule_cells else {}
    documents = {c.id: cell_json(c, results[c.id]) for c in rule_cells}
    played: dict[str, list[SeedResult]] = {c.id: [] for c in dqn_cells}
    by_models: dict[tuple, list] = {}  # the cells of the experiments one model's runs play
    for c in dqn_cells:
        by_models.setdefault(tuple(plays[c.experiment]), []).append(c)
    for model_set, model_cells in by_models.items():
        for k, run in enumerate(model_set):
            # The recordings are the first run's, the others are not traced.
            run_context = replace(context, model=str(run.path), record_every=context.record_every if k == 0 else 0)
            got = run_cells(model_cells, run_context, workers, progress_of(run, len(model_set) > 1), cluster)
            for c in model_cells:
                played[c.id].append(SeedResult(run.run, run.seed, str(run.path), got[c.id]))
            if k == 0:
                results.update(got)
    documents.update({c.id: seeded_cell_json(c, played[c.id]) for c in dqn_cells})
    parts = {c.id: [results[c.id]] for c in rule_cells} | {i: [s.result for s in runs] for i, runs in played.items()}
    seconds = {
        i: {
            "worker_seconds": round(sum(r.wall_seconds for r in rs), 3),
            "cpu_seconds": round(sum(r.cpu_seconds for r in rs), 3),
        }
        for i, rs in parts.items()
    }
    return documents, results, seconds


def recording_scene(cell: Cell, context: CellContext) -> tuple[Scenario, PotentialField | None, list[Scenario] | None]:
    """What a cell's recording draws its episodes on.

    :return: the map (a perturbed cell's first map), the field the sheep followed (field-flow
        on a fixed map; else None) and a perturbed cell's map of every episode (regenerated
        from its seeds; None for a fixed map)
    """
    if cell.gaps is not None:
        maps = perturbed_maps(cell.gaps, cell.episodes, cell.map_seed, context.bounds, cell.max_steps, context.geometry)
        return maps[0], None, maps
    scenario = context.fixed_maps[cell.scenario]
    if cell.method == "field-flow":  # the field the sheep followed, drawn under the map
        return scenario, PotentialField.build(scenario, context.field_params[cell.field_environment]), None
    return scenario, None, None
