"""Stage ``train``'s runs: every model of ``train.models``, once per seed of ``train.seeds``.

A **model** is a training distribution (docs/method.md, the learner's two models):

* ``predefined``: the lattice and pachinko goal maps (scenarios stage files), one drawn per
  episode, each with its own field (the field stage's ``<map>/field.json``), the behaviour
  coefficients of ``behaviour`` but those in ``ranges`` (alignment 8-12), drawn uniformly per
  episode as the evaluation's lattice cells draw them
  (:class:`herdflow.sim.params.CoefficientDistribution`);
* ``perturbed``: a new perturbed three-layer map per episode with one map's field
  (``three-layer-3gap``), every coefficient drawn from ``env.randomization``.

Each (model, seed) is one run of :func:`herdflow.training.run.train` in its own folder::

    OUT/<model>/seed-<seed>/      the run folder (model.zip, best_model.zip, train.json, ...)
    OUT/train.json                every run of the command: model, seed, timesteps, stopped_by
                                  and the kept model's evaluation (written last, whole)
    OUT/learning_curves.csv       every run's learning curve, with model and seed columns

and, with ``timings`` (:mod:`herdflow.timings`), the wall-clock figures apart from them::

    TIMINGS/train/<model>/seed-<seed>/  each run's (:func:`herdflow.training.run.train`'s ``timings``)
    TIMINGS/train/runs.json             every run's wall time and agent steps per second
    TIMINGS/train/learning_curves.csv   OUT/learning_curves.csv's rows with their wall time (wall_s)

and, with ``recordings``, each run's evaluation recordings::

    RECORDINGS/train/<model>/seed-<seed>/eval-<steps>.rrd  instead of the run folder's eval/recordings/

Every input (the models and seeds asked for, their map and field files, each run folder)
is checked before anything is written. ``train.workers`` runs go side by side, one process
each (``python -m herdflow.training.fanout`` reading its run on stdin, in a session of its own so
that a terminal's Ctrl-C reaches this process only, which passes it on to each run once).
A run in its own process is the run it would be alone: the same params with its seed, its
own torch thread count, nothing shared. One worker, or one run, trains in this process.
With ``engine: ray`` every run is a Ray task instead, in a fresh worker process of
``train.torch_threads`` CPUs (docs/cluster.md); the run folders must then be on a file
system every node sees at the same path.
"""

from __future__ import annotations

import copy
import csv
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from herdflow.atomic import atomic_file, check_folder_writable
from herdflow.engine import EngineError, EngineParams, session
from herdflow.errors import HerdflowError, InvalidValue, ParamsError
from herdflow.evaluate.suites import CoefficientDistribution, CoefficientName, coefficient_ranges
from herdflow.loader import dataclass_from_section
from herdflow.params import Params
from herdflow.ranges import Range, RangeChecked, at_least, non_negative, range_problem
from herdflow.rl.config import SECTION, learner_params_from
from herdflow.rl.runs import CHECKPOINTS, RUN_RECORD, StopSignals, last_checkpoint, plan_run
from herdflow.scenario import load_scenario
from herdflow.timings import read_timings, write_timings
from herdflow.training.run import train
from herdflow.training.settings import (
    RUN_TIMINGS,
    check_demos,
    check_device,
    check_precision,
    env_options,
    run_recordings,
    stage_params_from,
)

# maps: this word instead of a list of scenario names: a new perturbed three-layer map per episode.
PERTURBED_MAPS = "perturbed"
# ranges: this word instead of a mapping: every coefficient drawn from env.randomization.
RANDOMIZATION = "randomization"
# A model's name is a folder name.
MODEL_NAME = re.compile(r"^[a-z0-9][a-z0-9_-]*$")
SUMMARY = "train.json"
CURVES = "learning_curves.csv"
# Seconds between two looks at the running workers.
POLL_S = 0.2


def run_folder(out: Path, model: str, seed: int) -> Path:
    """The run folder of ``model`` and ``seed`` under the models folder ``out``."""
    return Path(out) / model / f"seed-{int(seed)}"


@dataclass(frozen=True)
class RunsParams(RangeChecked):
    """Which runs the train stage makes (section ``train``; the models are :class:`ModelSpec`).

    :param seeds: one run per seed and model (each run's ``train.seed``)
    :param workers: runs trained side by side, one process each
    """

    seeds: tuple[int, ...] = non_negative((0,))
    workers: int = at_least(1, 2)

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.seeds:
            raise InvalidValue("seeds", "expected a list of seeds, e.g. [0, 1, 2], got []")
        if len(set(self.seeds)) != len(self.seeds):
            raise InvalidValue("seeds", f"a seed is listed twice: {list(self.seeds)}")


def runs_params_from(params: dict, source: str = "params.yaml") -> RunsParams:
    """``train.seeds`` and ``train.workers``.

    :raises ParamsError: for a bad value, or a ``train.seed`` the seeds supersede
    """
    section = params.get(SECTION) or {}
    if "seed" in section:
        raise ParamsError(
            source, f"{SECTION}.seed", "superseded by train.seeds (one run per seed): set train.seeds: [N] or --seed N"
        )
    data = {key: section[key] for key in ("seeds", "workers") if key in section}
    return dataclass_from_section(RunsParams, data, source, SECTION)


def check_seeds(seeds: Any, source: str, where: str) -> tuple[int, ...]:
    """A non-empty list of distinct integer seeds >= 0.

    :raises ParamsError: naming ``where``
    """
    if not isinstance(seeds, (list, tuple)) or not seeds:
        raise ParamsError(source, where, f"expected a list of seeds, e.g. [0, 1, 2], got {seeds!r}")
    for k, seed in enumerate(seeds):
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ParamsError(source, f"{where}[{k}]", f"expected an integer seed >= 0, got {seed!r}")
    if len(set(seeds)) != len(seeds):
        raise ParamsError(source, where, f"a seed is listed twice: {list(seeds)}")
    return tuple(int(s) for s in seeds)


@dataclass(frozen=True)
class ModelSpec:
    """One model of ``train.models``: what its runs train on.

    :param name: its name (the folder ``OUT/<name>``)
    :param maps: scenario names, one drawn per episode, each with its own field; None: a new
        perturbed three-layer map per episode
    :param field: the map whose field serves every perturbed map (perturbed maps only)
    :param ranges: ``name -> (low, high)``, coefficients drawn uniformly per episode over
        ``behaviour``; None: every coefficient from ``env.randomization``
    """

    name: str
    maps: tuple[str, ...] | None
    field: str | None
    ranges: dict[str, tuple[float, float]] | None

    def files(self, scenarios: Path, fields: Path) -> tuple[list[Path], list[Path]]:
        """The scenario files and the field files its runs read."""
        if self.maps is None:
            return [], [Path(fields) / str(self.field) / "field.json"]
        return [Path(scenarios) / f"{m}.yaml" for m in self.maps], [Path(fields) / m / "field.json" for m in self.maps]


def known_maps(params: dict, source: str) -> tuple[str, ...]:
    """The fixed maps the scenarios stage writes (``scenarios.lattice_goals``, ``pachinko_goals``,
    ``three_layer_gaps``)."""
    cfg = Params(params, source).scenarios
    return (
        *(f"lattice-goal{g}" for g in cfg.lattice_goals),
        *(f"pachinko-goal{g}" for g in cfg.pachinko_goals),
        *(f"three-layer-{g}gap" for g in cfg.three_layer_gaps),
    )


@dataclass(frozen=True, kw_only=True)
class ModelEntry(RangeChecked):
    """One model of ``train.models`` as the file writes it.

    :param maps: ``perturbed`` (a new perturbed three-layer map per episode) or the scenario
        names, one drawn per episode
    :param field: perturbed maps: the map whose field serves them all
    :param ranges: ``randomization`` (every coefficient from ``env.randomization``) or
        ``name: [low, high]``, drawn uniformly over ``behaviour``
    """

    maps: str | tuple[str, ...]
    field: str | None = None
    ranges: str | dict[CoefficientName, tuple[float, float]]

    def __post_init__(self) -> None:
        super().__post_init__()
        if isinstance(self.ranges, dict):
            problem = range_problem(self.ranges, Range(0), "ranges")
            if problem is not None:
                raise InvalidValue(*problem)
            coefficient_ranges(self.ranges)


def models_from(params: dict, source: str = "params.yaml") -> dict[str, ModelSpec]:
    """``train.models``, by name: each entry read by the generic loader, then checked against
    the maps the scenarios stage writes.

    :raises ParamsError: naming the key of a bad entry
    """
    where = f"{SECTION}.models"
    data = (params.get(SECTION) or {}).get("models")
    if not isinstance(data, dict) or not data:
        raise ParamsError(source, where, "expected a mapping of model names to {maps, field, ranges}")
    maps_known = known_maps(params, source)
    specs = {}
    for name, raw in data.items():
        at = f"{where}.{name}"
        if not isinstance(name, str) or not MODEL_NAME.match(name):
            raise ParamsError(source, at, "a model's name is a folder name: lower-case letters, digits, - and _")
        entry = dataclass_from_section(ModelEntry, raw, source, at)
        if entry.maps == PERTURBED_MAPS:
            if entry.field not in maps_known:
                raise ParamsError(
                    source, f"{at}.field", f"perturbed maps need the map whose field serves them, one of {maps_known}"
                )
            if entry.ranges != RANDOMIZATION:
                raise ParamsError(source, f"{at}.ranges", f"perturbed maps draw every coefficient: {RANDOMIZATION}")
            specs[name] = ModelSpec(name, None, entry.field, None)
            continue
        if not isinstance(entry.maps, tuple) or not entry.maps:
            raise ParamsError(source, f"{at}.maps", f"expected {PERTURBED_MAPS} or a list of scenario names")
        for k, m in enumerate(entry.maps):
            if m not in maps_known:
                raise ParamsError(source, f"{at}.maps[{k}]", f"{m!r} is no map of the scenarios stage {maps_known}")
        if len(set(entry.maps)) != len(entry.maps):
            raise ParamsError(source, f"{at}.maps", "a map is listed twice")
        if entry.field is not None:
            raise ParamsError(source, f"{at}.field", "fixed maps each use their own field: leave field out")
        if not isinstance(entry.ranges, dict):
            raise ParamsError(
                source, f"{at}.ranges", f"expected {RANDOMIZATION} or a mapping of coefficient: [low, high]"
            )
        specs[name] = ModelSpec(name, entry.maps, None, entry.ranges)
    return specs


@dataclass(frozen=True)
class TrainingMaps:
    """A model's training environment, its files found: what :func:`herdflow.training.run.train` trains on.

    :param name: the model's name (into the run's ``train.json``)
    :param scenarios: the scenario files, one drawn per episode (empty: perturbed three-layer maps)
    :param fields: one ``field.json`` per scenario file, or the perturbed maps' one
    :param ranges: ``name -> (low, high)`` drawn uniformly over ``behaviour`` (None: ``env.randomization``)
    """

    name: str
    scenarios: tuple[Path, ...]
    fields: tuple[Path, ...]
    ranges: dict[str, tuple[float, float]] | None

    @classmethod
    def of(cls, spec: ModelSpec, scenarios: Path, fields: Path) -> TrainingMaps:
        """The training maps of ``spec`` with the stages' folders ``scenarios`` and ``fields``."""
        maps, field_files = spec.files(scenarios, fields)
        return cls(spec.name, tuple(maps), tuple(field_files), spec.ranges)

    def options(self, params: dict, max_steps: int | None) -> dict[str, Any]:
        """The ``HerdVecEnv.from_options`` keywords of the training episodes.

        :param params: the run's params
        :param max_steps: ``train.max_steps``
        """
        if not self.scenarios:
            return env_options(params, self.fields[0], max_steps)
        from herdflow.env.config import env_params_from_params

        base = env_params_from_params(params).coefficients
        uniform = tuple((name, low, high) for name, (low, high) in (self.ranges or {}).items())
        return dict(
            scenario=[str(p) for p in self.scenarios],
            field=[str(p) for p in self.fields],
            randomize_coefficients=CoefficientDistribution(base, uniform),
            params=params,
            max_steps=max_steps,
        )

    def check(self) -> None:
        """Read every file once, so a missing or bad one is refused before any run begins.

        :raises HerdflowError: naming the file
        """
        from herdflow.env.maps import read_field_json
        from herdflow.field.potential import FieldParams

        for path in self.scenarios:
            if not path.is_file():
                raise HerdflowError(f"{path}: no such file (run `dvc repro scenarios`, or pass --scenarios)")
            load_scenario(path)
        for path in self.fields:
            if not path.is_file():
                raise HerdflowError(
                    f"{path}: no such file (run `dvc repro field@{path.parent.name}`, or pass --fields)"
                )
            read_field_json(path, FieldParams())


@dataclass(frozen=True)
class Run:
    """One (model, seed) run: its folder and what trains it."""

    model: str
    seed: int
    folder: Path
    maps: TrainingMaps

    @property
    def label(self) -> str:
        """``<model>/seed-<seed>``: the run's folder under the models folder."""
        return f"{self.model}/seed-{self.seed}"


def plan_runs(
    params: dict,
    out: Path,
    *,
    scenarios: Path,
    fields: Path,
    models: Sequence[str] | None = None,
    seeds: Sequence[int] | None = None,
    resume: bool = False,
    overwrite: bool = False,
    device: str = "auto",
    source: str = "params.yaml",
) -> tuple[list[Run], RunsParams]:
    """Check everything the runs need, write nothing: the runs, in order (model, then seed).

    :param params: the parsed params file
    :param out: the models folder
    :param scenarios: the scenarios stage's folder
    :param fields: the field stage's folder
    :param models: the models to train (None: every model of ``train.models``)
    :param seeds: the seeds to train (None: ``train.seeds``)
    :param resume: each run continues its folder's run
    :param overwrite: each fresh run may remove its folder's earlier run
    :param device: ``--device``
    :param source: the params file's name
    :raises HerdflowError: one line naming the option, key or file
    """
    runs_params = runs_params_from(params, source)
    specs = models_from(params, source)
    names = list(dict.fromkeys(models)) if models else list(specs)
    for name in names:
        if name not in specs:
            raise HerdflowError(f"--model: unknown model {name!r} ({source}: {SECTION}.models: {', '.join(specs)})")
    for seed in seeds or ():
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise HerdflowError(f"--seed: expected an integer seed >= 0, got {seed!r}")
    chosen = runs_params.seeds if not seeds else tuple(dict.fromkeys(int(s) for s in seeds))
    learner = learner_params_from(params, source)
    stage = stage_params_from(params, source)
    check_demos(stage, params, source)
    check_device(device)
    check_precision(learner.precision, device, source)
    check_folder_writable(out, "--out")
    runs = []
    for name in names:
        maps = TrainingMaps.of(specs[name], scenarios, fields)
        maps.check()
        for seed in chosen:
            if stage.uses_teacher:
                check_teacher(teacher_path(stage.teacher, name, seed), source)
            run = Run(name, int(seed), run_folder(out, name, seed), maps)
            plan_run(run.folder, resume=resume, overwrite=overwrite)
            runs.append(run)
    return runs, runs_params


def teacher_path(template: str, model: str, seed: int) -> Path:
    """A run's teacher file: ``train.teacher`` with ``{model}`` and ``{seed}`` filled in."""
    return Path(str(template).replace("{model}", model).replace("{seed}", str(int(seed))))


def check_teacher(path: Path, source: str) -> None:
    """Refuse, before any run starts, a teacher file that is missing or no loadable model.

    :raises HerdflowError: naming the file and the key
    """
    from herdflow.rl.shepherd import load_model

    if not path.is_file():
        raise HerdflowError(
            f"{source}: {SECTION}.teacher: {path}: no such file (train the state model first: `dvc repro train`)"
        )
    load_model(path)


def run_params(params: dict, seed: int, model: str | None = None) -> dict:
    """The params of one run: ``params`` with ``train.seed`` set to the run's seed (and a
    ``train.teacher`` template filled in for ``model``)."""
    params = copy.deepcopy(params)
    section = params.setdefault(SECTION, {})
    section["seed"] = int(seed)
    if model is not None and section.get("teacher") not in (None, "", "none"):
        section["teacher"] = str(teacher_path(section["teacher"], model, seed))
    return params


def train_one(job: dict[str, Any], stop: StopSignals, progress: bool) -> None:
    """Train one run of :func:`plan_runs` in this process (``job``: :func:`job_of`'s mapping)."""
    params, source = job["params"], job["source"]
    record = Params(params, source).record
    ranges = None if job["ranges"] is None else {k: (float(v[0]), float(v[1])) for k, v in job["ranges"].items()}
    maps = TrainingMaps(job["model"], tuple(map(Path, job["scenarios"])), tuple(map(Path, job["fields"])), ranges)
    train(
        run_params(params, job["seed"], job["model"]),
        Path(job["folder"]),
        timesteps=job["timesteps"],
        maps=maps,
        resume=job["resume"],
        overwrite=job["overwrite"],
        device=job["device"],
        progress=progress,
        source=source,
        record=record if record.train else None,
        stop=stop,
        timings=Path(job["timings"]) if job.get("timings") else None,
        recordings=Path(job["recordings"]) if job.get("recordings") else None,
    )


def job_of(run: Run, params: dict, source: str, **options: Any) -> dict[str, Any]:
    """A run as plain JSON, for its worker process (``options``: timesteps, resume, overwrite, device)."""
    return dict(
        params=params,
        source=source,
        model=run.model,
        seed=run.seed,
        folder=str(run.folder),
        scenarios=[str(p) for p in run.maps.scenarios],
        fields=[str(p) for p in run.maps.fields],
        ranges=run.maps.ranges,
        **options,
    )


def train_runs(
    params: dict,
    out: Path,
    *,
    scenarios: Path,
    fields: Path,
    models: Sequence[str] | None = None,
    seeds: Sequence[int] | None = None,
    timesteps: int | None = None,
    resume: bool = False,
    overwrite: bool = False,
    device: str = "auto",
    progress: bool = True,
    source: str = "params.yaml",
    stop: StopSignals | None = None,
    workers: int | None = None,
    report: Callable[[str], Any] = lambda line: None,
    timings: Path | None = None,
    recordings: Path | None = None,
) -> list[dict[str, Any]]:
    """Train every run of :func:`plan_runs`, then write ``OUT/train.json`` and ``OUT/learning_curves.csv``.

    A signal (SIGINT, SIGTERM) stops every running run with its checkpoint, and no run
    starts after it; ``stop.received`` says which came.

    :param workers: runs side by side (None: ``train.workers``)
    :param report: called with one line per finished run
    :param timings: the ``--timings`` folder (None: no wall-clock figures written)
    :param recordings: the ``--recordings`` folder (None: each run's in its own folder)
    :return: every finished run's row of ``OUT/train.json``
    :raises HerdflowError: for bad input (before anything is written), or a run that failed
    """
    stop = StopSignals() if stop is None else stop
    runs, runs_params = plan_runs(
        params,
        out,
        scenarios=scenarios,
        fields=fields,
        models=models,
        seeds=seeds,
        resume=resume,
        overwrite=overwrite,
        device=device,
        source=source,
    )
    if timings is not None:  # before any run: a timings folder nothing can be written in is one line now
        check_folder_writable(timings, "--timings")
    if recordings is not None:  # the same for the recordings' folder
        check_folder_writable(recordings, "--recordings")
    workers = runs_params.workers if workers is None else int(workers)
    options = dict(timesteps=timesteps, resume=resume, overwrite=overwrite, device=device)
    jobs = [
        {
            **job_of(run, params, source, **options),
            "timings": str(run_timings(timings, run)) if timings else None,
            "recordings": str(run_recordings(recordings, run.label)) if recordings else None,
        }
        for run in runs
    ]
    failures: list[str] = []
    started: list[Run] = []
    engine = Params(params, source).engine
    with stop.installed():
        if engine.on_ray:
            threads = stage_params_from(params, source).torch_threads or 1
            failures = _on_ray(engine, runs, jobs, threads, stop, report, started, timings)
        elif workers == 1 or len(runs) == 1:
            for run, job in zip(runs, jobs):
                if stop.requested:
                    break  # no run starts after a signal
                started.append(run)
                train_one(job, stop, progress)
                report(finished_line(run, timings))
        else:
            failures = _side_by_side(runs, jobs, workers, stop, report, started, timings)
    rows = write_summaries(out, [r for r in started if (r.folder / SUMMARY).is_file()])
    if timings is not None:
        write_run_timings(timings, [r for r in started if (r.folder / SUMMARY).is_file()])
    if failures:
        raise HerdflowError("; ".join(failures))
    return rows


def run_timings(timings: Path, run: Run) -> Path:
    """The timings folder of ``run`` under ``--timings``."""
    return Path(timings) / "train" / run.label


def finished_line(run: Run, timings: Path | None = None) -> str:
    """One line for a run that ended: its agent steps, what stopped it, its model (and its
    wall time, from its timings file)."""
    summary = json.loads((run.folder / SUMMARY).read_text(encoding="utf-8"))
    wall = read_timings(run_timings(timings, run) / RUN_TIMINGS).get("wall_s") if timings is not None else None
    return (
        f"trained {run.label}: {summary['timesteps']} agent steps ({summary['stopped_by']}) "
        f"on {summary['device']}{f' in {wall} s' if wall is not None else ''}: {run.folder / 'model.zip'}"
    )


def write_run_timings(timings: Path, runs: list[Run]) -> None:
    """``TIMINGS/train/runs.json`` and ``TIMINGS/train/learning_curves.csv`` of the runs, from
    each run's timings folder (a run without one is left out)."""
    from herdflow.rl.callbacks import CURVE_WALL_FIELDS

    document, curves = {}, []
    for run in runs:
        folder = run_timings(timings, run)
        if (folder / RUN_TIMINGS).is_file():
            document[run.label] = {"model": run.model, "seed": run.seed, **read_timings(folder / RUN_TIMINGS)}
        if (folder / "learning_curve.csv").is_file():
            with (folder / "learning_curve.csv").open(encoding="utf-8", newline="") as stream:
                curves += [{"model": run.model, "seed": run.seed, **row} for row in csv.DictReader(stream)]
    write_timings(Path(timings) / "train" / "runs.json", {"runs": document})
    with atomic_file(Path(timings) / "train" / CURVES, "w", newline="") as stream:
        writer = csv.DictWriter(stream, fieldnames=["model", "seed", *CURVE_WALL_FIELDS], extrasaction="ignore")
        writer.writeheader()
        writer.writerows(curves)


def _side_by_side(
    runs: list[Run],
    jobs: list[dict],
    workers: int,
    stop: StopSignals,
    report: Callable[[str], Any],
    started: list,
    timings: Path | None = None,
) -> list[str]:
    """Train the runs in up to ``workers`` worker processes at a time (``started`` gets each run
    begun); the failures, one line each."""
    # The worker imports this package from where this process found it (a checkout, not an install).
    root = str(Path(__file__).resolve().parents[2])
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p)}
    pending = list(zip(runs, jobs))
    running: list[tuple[Run, subprocess.Popen, Any]] = []
    failures: list[str] = []
    forwarded = False
    try:
        while pending or running:
            if stop.requested and not forwarded:
                pending, forwarded = [], True  # no run starts after a signal; each running one gets it once
                for _, process, _ in running:
                    _signal(process, int(stop.received))
            while pending and len(running) < workers:
                run, job = pending.pop(0)
                started.append(run)
                running.append((run, *_start_worker(job, env)))
            time.sleep(POLL_S)
            for item in [item for item in running if item[1].poll() is not None]:
                running.remove(item)
                run, process, errors = item
                errors.seek(0)
                lines = errors.read().strip().splitlines()
                errors.close()
                if process.returncode == 0:
                    report(finished_line(run, timings))
                elif not stop.requested:  # stopped runs (or runs killed while they started) are no failure
                    last = lines[-1] if lines else "no message"
                    failures.append(f"{run.folder}: the run failed (exit {process.returncode}): {last}")
    except KeyboardInterrupt:  # a second Ctrl-C: the runs stop without saving, as one run does
        for _, process, _ in running:
            if not forwarded:
                _signal(process, int(stop.received or signal.SIGINT))
            _signal(process, signal.SIGINT)
        raise
    finally:
        for _, process, errors in running:  # never leave a worker behind
            if process.poll() is None and not stop.requested:
                _signal(process, signal.SIGTERM)
            process.wait()
            errors.close()
    return failures


def _on_ray(
    engine: EngineParams,
    runs: list[Run],
    jobs: list[dict],
    threads: int,
    stop: StopSignals,
    report: Callable[[str], Any],
    started: list,
    timings: Path | None,
) -> list[str]:
    """Train every run as a Ray task of ``threads`` CPUs (``started`` gets every run); the
    failure, one line. The run folders must be on a file system every node sees at the same path."""
    attempt = uuid.uuid4().hex  # this command's: a retried task resumes its own attempt's checkpoint
    jobs = [{**job, "attempt": attempt} for job in jobs]
    started.extend(runs)
    labels = [f"run {run.label}" for run in runs]
    with session(engine) as cluster:
        assert cluster is not None
        results = cluster.map(
            _train_task,
            None,
            jobs,
            labels=labels,
            threads=threads,
            cpus=threads,
            stop=lambda: stop.requested,
            fresh_process=True,
        )
        try:
            for run, _ in zip(runs, results):
                report(finished_line(run, timings))
        except EngineError as exc:
            return [str(exc)]
    return []


def _train_task(shared: None, key: str, job: dict) -> None:
    """A Ray task: one run. A retry (its worker died) continues from the run's last checkpoint
    when it reached one, and starts the run again when it did not."""
    marker = Path(tempfile.gettempdir()) / "herdflow-ray-attempts" / job["attempt"] / f"{job['model']}-{job['seed']}"
    if marker.exists():
        folder = Path(job["folder"])
        resumable = (folder / RUN_RECORD).is_file() and last_checkpoint(folder / CHECKPOINTS) is not None
        job = {**job, "resume": resumable, "overwrite": not resumable}
    else:
        marker.parent.mkdir(parents=True, exist_ok=True)
        marker.touch()
    stop = StopSignals()
    try:
        # Ray's cancel (the command was stopped) is a SIGINT in the task: the run stops with its checkpoint.
        with stop.installed():
            train_one(job, stop, progress=False)
    except KeyboardInterrupt:  # a second one: stopped without saving, as a run alone
        pass


def _start_worker(job: dict, env: dict) -> tuple[subprocess.Popen, Any]:
    """A worker process training ``job`` (:func:`main`), and the file its stderr goes to."""
    errors = tempfile.TemporaryFile(mode="w+", encoding="utf-8")
    process = subprocess.Popen(
        [sys.executable, "-m", "herdflow.training.fanout"],
        stdin=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        stderr=errors,
        env=env,
        text=True,
        # Its own session: a terminal's Ctrl-C reaches this process alone, which passes it on once.
        start_new_session=True,
    )
    assert process.stdin is not None
    process.stdin.write(json.dumps(job))
    process.stdin.close()
    return process, errors


def _signal(process: subprocess.Popen, signum: int) -> None:
    if process.poll() is None:
        process.send_signal(signum)


def write_summaries(out: Path, runs: list[Run]) -> list[dict[str, Any]]:
    """``OUT/train.json`` and ``OUT/learning_curves.csv`` of the runs (each written whole).

    :return: the runs' rows of ``train.json``
    """
    rows, curves, columns = [], [], ["model", "seed"]
    for run in runs:
        summary = json.loads((run.folder / SUMMARY).read_text(encoding="utf-8"))
        kept = summary.get("model") or {}
        rows.append(
            {
                "model": run.model,
                "seed": run.seed,
                "folder": run.label,
                "timesteps": summary["timesteps"],
                "stopped_by": summary["stopped_by"],
                "eval_success_rate": kept.get("eval_success_rate"),
                "eval_mean_reward": kept.get("eval_mean_reward"),
                # The checkpoint --resume continues, under the models folder.
                "last_checkpoint": f"{run.label}/{CHECKPOINTS}/{summary['last_checkpoint']}"
                if summary.get("last_checkpoint")
                else None,
            }
        )
        curve = run.folder / "learning_curve.csv"
        if curve.is_file():
            with curve.open(encoding="utf-8", newline="") as stream:
                reader = csv.DictReader(stream)
                columns += [c for c in reader.fieldnames or () if c not in columns]
                curves += [{"model": run.model, "seed": run.seed, **row} for row in reader]
    document = {"runs": {row["folder"]: row for row in rows}, "models": _per_model(rows)}
    Path(out).mkdir(parents=True, exist_ok=True)
    with atomic_file(Path(out) / CURVES, "w", newline="") as stream:
        writer = csv.DictWriter(stream, fieldnames=columns)
        writer.writeheader()
        writer.writerows(curves)
    with atomic_file(Path(out) / SUMMARY, "w") as stream:
        stream.write(json.dumps(document, indent=2) + "\n")
    return rows


def _per_model(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per model, its seeds and the kept models' held-out success rate over them (mean, min, max)."""
    models: dict[str, Any] = {}
    for row in rows:
        entry = models.setdefault(row["model"], {"seeds": [], "rates": []})
        entry["seeds"].append(row["seed"])
        if row["eval_success_rate"] is not None:
            entry["rates"].append(row["eval_success_rate"])
    for entry in models.values():
        rates = entry.pop("rates")
        entry["eval_success_rate_mean"] = round(sum(rates) / len(rates), 4) if rates else None
        entry["eval_success_rate_min"] = min(rates) if rates else None
        entry["eval_success_rate_max"] = max(rates) if rates else None
    return models


def describe_stop(stop: StopSignals, rows: list[dict[str, Any]], out: Path) -> str:
    """The one line of an interrupted command: where each run stopped, and its checkpoint."""
    if not rows:
        return f"interrupted by {stop.name} before any run had begun: nothing written"
    parts = []
    for row in rows:
        checkpoint = row.get("last_checkpoint")
        where = f"checkpoint {Path(out) / checkpoint}" if checkpoint else "no checkpoint: start it with --overwrite"
        parts.append(f"{row['folder']} at {row['timesteps']} agent steps ({where})")
    return f"interrupted by {stop.name}: {', '.join(parts)}; continue with --resume"


def main() -> None:
    """A worker process: train the run given as JSON on stdin (:func:`job_of`); exit as the run did."""
    job = json.loads(sys.stdin.read())
    stop = StopSignals()
    try:
        with stop.installed():  # a signal before training begins still stops the run at its first step
            train_one(job, stop, progress=False)
    except HerdflowError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        sys.exit(128 + 2)
    sys.exit(stop.exit_code)


if __name__ == "__main__":
    main()
