"""Stage ``evaluate`` (``herdflow evaluate``): the paper's experiments (its Sec. V, Figs. 5–10).

Reads the ``eval`` section (which experiments, methods, counts; see params.yaml), the
fixed maps of the scenarios stage and, for field-flow, the field stage's ``field.json``
of each map family. Perturbed three-layer maps are generated here from
``eval.perturbed.map_seed`` (map k of gap variant g: ``default_rng([map_seed, g, k])``,
the scenarios stage's recipe), so a cell of 200 runs gets 200 different maps without the
scenarios stage writing them.

Output, one folder per (experiment, method) — the unit of one DVC stage instance
``evaluate@<experiment>-<method>``, replaced as a whole (temporary folder, then rename).
``OUT`` itself is shared and never replaced; each of its sub-folders the run writes is
checked before any episode runs and replaced only when absent, empty or written by
``herdflow evaluate`` before (:func:`herdflow.atomic.check_output_dir`)::

    OUT/<experiment>-<method>/cells/<cell>.json   the rollout JSON (docs/method.md) + cell info
    OUT/<experiment>-<method>/metrics.json        success rate and 95 % Wilson bounds per condition
    OUT/<experiment>-<method>/summary.csv         one row per cell (for `dvc plots` and the report)
    OUT/<experiment>-<method>/recordings/<cell>.rrd  the cell's episodes as one Rerun recording
                                                  (params ``record``; empty folder with
                                                  ``record.evaluate: false``)

With ``--recordings DIR`` (``data/recordings`` in ``dvc.yaml``) the recordings go to
``DIR/<experiment>-<method>/<cell>.rrd`` instead, a folder replaced as a whole as the output
folder is, and the output folder holds no ``recordings``: a recording's bytes differ from
run to run (:mod:`stages.recordings`), the other outputs are the same bytes every time.

``--cell`` re-runs one cell and rewrites only its file inside its folder (and the
folder's metrics and summary).

The learned shepherd (``--method dqn``) plays with one model (``--model PATH``) or with
every training run of one model (``--models DIR``: ``DIR/seed-<n>/model.zip``, in the
order of n; default: each experiment's ``data/models/<model>`` of ``eval.dqn_models``).
Every run plays the same episodes of each cell; the cell's document, metrics and summary
row carry the runs' mean (:mod:`herdflow.evaluate.seeds`) in the fields a single model
fills, and each run's result beside it. Only the first run's episodes are recorded.
"""

from __future__ import annotations

import csv
import json
import math
import re
import shutil
from dataclasses import dataclass, replace
from pathlib import Path

import typer

from herdflow.atomic import atomic_dir, check_output_dir
from herdflow.errors import HerdflowError, ModelError, OutputError
from herdflow.words import counted
from stages.recordings import EVALUATE_FOLDER, evaluate_recordings, recordings_option
from stages.timings import check_timings, read_timings, timings_option, write_timings

CELLS_DIR = "cells"
RECORDINGS_DIR = EVALUATE_FOLDER
METRICS_JSON = "metrics.json"
SUMMARY_CSV = "summary.csv"
# The command recorded as each output folder's writer: only it replaces the folder again.
WRITER = "herdflow evaluate"
SUMMARY_COLUMNS = (
    "cell",
    "experiment",
    "group",
    "method",
    "condition",
    "x_name",
    "x_value",
    "sheep",
    "episodes",
    "successes",
    "success_rate",
    "ci95_low",
    "ci95_high",
    "mean_completion_steps",
    "std_completion_steps",
    "mean_path_length_m",
    "std_path_length_m",
    "mean_max_radius_m",
    "std_max_radius_m",
    "mean_energy_per_s",
    "std_energy_per_s",
)


# A training run's folder under --models: seed-<training seed>.
SEED_FOLDER = re.compile(r"^seed-(\d+)$")
MODEL_FILE = "model.zip"


@dataclass(frozen=True)
class ModelRun:
    """One trained model the dqn cells play with.

    :param run: its name in the outputs (``seed-<n>``, or ``model`` for ``--model``)
    :param seed: its training seed (None for ``--model``)
    :param path: its model file
    """

    run: str
    seed: int | None
    path: Path


def model_runs(models: Path | None, model: Path | None, option: str = "--models") -> list[ModelRun]:
    """The models of ``--models DIR`` (every ``DIR/seed-<n>/model.zip``, n in numeric order) or
    the one of ``--model PATH``.

    :param option: how errors about DIR name where it came from

    :raises HerdflowError: both or neither given, DIR not a folder or without ``seed-*``
        folders, a ``seed-*`` folder not named ``seed-<number>`` or without ``model.zip``,
        PATH not a file
    """
    if models is not None and model is not None:
        raise HerdflowError("--models and --model exclude each other: give the run folders or one model file")
    if model is not None:
        if not model.is_file():
            raise HerdflowError(
                f"--model: method dqn needs a trained model: {model} does not exist or is not a file "
                "(run `dvc repro train`, or pass --models DIR)"
            )
        return [ModelRun("model", None, model)]
    if models is None:
        raise HerdflowError(
            "method dqn needs trained models: pass --models DIR (DIR/seed-<n>/model.zip, e.g. "
            "data/models/predefined) or --model PATH, or leave dqn out of eval.methods"
        )
    if not models.is_dir():
        what = "is a file, not a folder of seed-<n> run folders" if models.exists() else "does not exist"
        raise HerdflowError(f"{option}: {models} {what} (run `dvc repro train`)")
    try:
        entries = sorted(models.iterdir())
    except OSError as exc:
        raise HerdflowError(f"{option}: {models}: cannot be read ({exc.strerror})") from None
    runs = []
    for folder in (p for p in entries if p.name.startswith("seed-")):
        match = SEED_FOLDER.match(folder.name)
        if match is None or not folder.is_dir():
            raise HerdflowError(f"{option}: {folder}: expected a run folder named seed-<number>")
        if not (folder / MODEL_FILE).is_file():
            raise HerdflowError(f"{option}: {folder}: no {MODEL_FILE} (an unfinished or failed training run?)")
        runs.append(ModelRun(folder.name, int(match.group(1)), folder / MODEL_FILE))
    if not runs:
        inner = sorted(p.name for p in entries if p.is_dir() and any(p.glob("seed-*")))
        hint = f"; give one model's folder, e.g. {models / inner[0]}" if inner else " (run `dvc repro train`)"
        raise HerdflowError(f"{option}: {models}: no seed-<n> run folders{hint}")
    return sorted(runs, key=lambda r: r.seed)


# Where the train stage writes each model's runs (data/models/<model>/seed-<n>/): the
# default of --models, with the model eval.dqn_models names for the experiment.
MODELS_DIR = Path("data/models")


def runs_of_experiments(
    experiments: list[str], dqn_models: dict[str, str], models: Path | None, model: Path | None
) -> dict[str, list[ModelRun]]:
    """The models each experiment's dqn cells play: those of ``--models``/``--model`` for
    all, else each experiment's ``data/models/<eval.dqn_models[experiment]>/seed-<n>``.

    :raises HerdflowError: a bad folder or file (:func:`model_runs`), or an experiment that
        ``eval.dqn_models`` names no model for while neither option is given
    """
    if models is not None or model is not None:
        runs = model_runs(models, model)
        return {e: runs for e in experiments}
    plays = {}
    for experiment in experiments:
        name = dqn_models.get(experiment)
        if name is None:
            raise HerdflowError(
                f"method dqn on {experiment}: eval.dqn_models names no model for it; pass --models DIR or --model PATH"
            )
        plays[experiment] = model_runs(MODELS_DIR / name, None, f"eval.dqn_models.{experiment}")
    return plays


def folder_name(experiment: str, method: str) -> str:
    """The output folder of one (experiment, method): also the DVC stage's matrix key."""
    return f"{experiment}-{method}"


# After SUMMARY_COLUMNS in a folder of several models' cells: then one success_rate_<run> per run.
SEED_COLUMNS = ("seed_count", "success_rate_min", "success_rate_max")


def summary_columns(documents: list[dict]) -> list[str]:
    """summary.csv's columns: :data:`SUMMARY_COLUMNS`, and where the cells were played by
    models' runs (dqn) :data:`SEED_COLUMNS` and ``success_rate_<run>`` of every run."""
    runs: list[str] = []
    for doc in documents:
        runs += [run for run in doc.get("seed_success_rates", {}) if run not in runs]
    if not runs:
        return list(SUMMARY_COLUMNS)
    return [*SUMMARY_COLUMNS, *SEED_COLUMNS, *(f"success_rate_{run}" for run in runs)]


def summary_row(document: dict) -> dict:
    """One summary.csv row from a cell document."""
    lo, hi = document["success_ci95"]
    row = {key: document.get(key) for key in (*SUMMARY_COLUMNS, *SEED_COLUMNS)}
    row.update({"ci95_low": lo, "ci95_high": hi})
    row.update({f"success_rate_{run}": rate for run, rate in document.get("seed_success_rates", {}).items()})
    return row


def timings_file(timings: Path | None, folder: str) -> Path | None:
    """The timings file of the evaluate folder ``folder`` under ``--timings`` (None: none)."""
    return timings / "evaluate" / f"{folder}.json" if timings is not None else None


def _write_timings(path: Path, ids: list[str], results: dict, played: dict) -> None:
    """Each cell's worker and CPU seconds (a learned shepherd's: summed over its runs); the
    cells of the folder this command did not play (``--cell``) keep theirs."""
    cells = dict(read_timings(path).get("cells") or {})
    for cell_id in ids:
        parts = [seed.result for seed in played[cell_id]] if cell_id in played else [results[cell_id]]
        cells[cell_id] = {
            "worker_seconds": round(sum(r.wall_seconds for r in parts), 3),
            "cpu_seconds": round(sum(r.cpu_seconds for r in parts), 3),
        }
    write_timings(path, {"cells": cells})


def check_recordings_dir(folder: Path, output: Path, inputs: list) -> None:
    """Refuse, before any episode, a ``--recordings`` folder that cannot be replaced, or one
    that is, holds or lies in the output folder ``output`` (replacing one would delete the other).

    :raises OutputError: one line naming ``folder``
    """
    check_output_dir(folder, "--recordings", WRITER, inputs=inputs)
    where, cells = folder.resolve(), output.resolve()
    if where.is_relative_to(cells) or cells.is_relative_to(where):
        raise OutputError(str(folder), "--recordings", f"give a folder apart from the output folder {output}")


def _write_folder(tmp: Path, documents: list[dict]) -> None:
    (tmp / CELLS_DIR).mkdir(parents=True, exist_ok=True)
    metrics = {}
    for doc in documents:
        (tmp / CELLS_DIR / f"{doc['cell']}.json").write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
        lo, hi = doc["success_ci95"]
        metrics[doc["condition"]] = {
            "success_rate": doc["success_rate"],
            "ci95_low": lo,
            "ci95_high": hi,
            "episodes": doc["episodes"],
        }
        if "seed_success_rates" in doc:  # several models' runs: the mean above, each run here
            metrics[doc["condition"]].update(
                {
                    "seed_count": doc["seed_count"],
                    "success_rate_min": doc["success_rate_min"],
                    "success_rate_max": doc["success_rate_max"],
                    "per_seed": dict(doc["seed_success_rates"]),
                }
            )
    (tmp / METRICS_JSON).write_text(json.dumps(metrics, indent=2) + "\n", encoding="utf-8")
    with (tmp / SUMMARY_CSV).open("w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=summary_columns(documents), restval="", extrasaction="ignore")
        writer.writeheader()
        for doc in documents:
            writer.writerow(
                {
                    k: ("" if v is None or (isinstance(v, float) and math.isnan(v)) else v)
                    for k, v in summary_row(doc).items()
                }
            )


def _write_recordings(folder: Path, cells, results, context, record_params, previous: Path, keep: list[str]) -> None:
    """One ``.rrd`` per cell of ``results`` in ``folder`` (created); ``keep``: other cells' files
    copied from ``previous`` (``--cell`` rewrites only its own)."""
    from herdflow.evaluate.suites import perturbed_maps
    from herdflow.field.potential import PotentialField
    from herdflow.record.output import write_recording_file

    folder.mkdir(parents=True, exist_ok=True)
    for cell in cells:
        traces = results[cell.id].traces
        if traces is None:
            continue
        field, maps = None, None
        if cell.gaps is None:
            scenario = context.fixed_maps[cell.scenario]
            if cell.method == "field-flow":
                # The field the sheep followed, drawn under the map.
                field = PotentialField.build(scenario, context.field_params[cell.field_environment])
        else:
            # Perturbed cells: every episode has its own map (regenerated: the same seeds).
            maps = perturbed_maps(
                cell.gaps, cell.episodes, cell.map_seed, context.bounds, cell.max_steps, context.geometry
            )
            scenario = maps[0]
        write_recording_file(
            folder / f"{cell.id}.rrd", scenario, traces, field, record_params, "evaluate", episode_scenarios=maps
        )
    for cell_id in keep:
        old = previous / f"{cell_id}.rrd"
        if old.exists():
            shutil.copy2(old, folder / old.name)


def load_inputs(cells, settings, scenarios_dir: Path, fields_dir: Path):
    """The fixed maps and field parameters the cells need (errors before any episode runs).

    :param cells: the cells to run
    :param settings: the whole params tree (:func:`herdflow.params.read_params`)
    :param scenarios_dir: the scenarios stage's folder (``<name>.yaml`` per fixed map)
    :param fields_dir: the field stage's folder (``<environment>/field.json``)
    :return: the :class:`~herdflow.evaluate.cells.CellContext` of the cells, without a model
    :raises HerdflowError: a map or a field file the cells need is missing
    """
    from herdflow.evaluate.cells import CellContext
    from herdflow.scenario import load_scenario
    from herdflow.shepherds import field_params_for

    sim_params, shepherd_params = settings.sim, settings.shepherds
    scenarios_cfg = settings.scenarios
    fixed = {}
    for name in sorted({c.scenario for c in cells if c.scenario is not None}):
        path = scenarios_dir / f"{name}.yaml"
        if not path.exists():
            raise HerdflowError(f"{path}: no such file (run `dvc repro scenarios`, or pass --scenarios)")
        fixed[name] = load_scenario(path, herdable=True, body_radius=sim_params.body_radius)
    field_params = {}
    # field-flow steers by the field; dqn draws its field line from it (as in training).
    for env in sorted({c.field_environment for c in cells if c.method in ("field-flow", "dqn")}):
        path = fields_dir / env / "field.json"
        if not path.exists():
            raise HerdflowError(
                f"{path}: no such file: field-flow and dqn need the field stage's parameters "
                f"(run `dvc repro field@{env}`, or pass --fields)"
            )
        field_params[env] = field_params_for(settings.field_potential, path)
    return CellContext(
        sim_params, shepherd_params, fixed, field_params, scenarios_cfg.perturbation, scenarios_cfg.geometry
    )


def select_cells(config, behaviour, group: str | None, method: str | None, cell: str | None):
    """The cells of ``eval`` that ``--group``, ``--method`` and ``--cell`` choose.

    :param config: the ``eval`` section
    :param behaviour: the ``behaviour`` section
    :param group: an experiment or a group number (None: every experiment of ``eval.experiments``)
    :param method: one method (None: every method of ``eval.methods``)
    :param cell: one cell id (None: every cell of the chosen experiments and methods)
    :return: the cells to run, and every cell of the chosen experiments and methods (the
        cells of their output folders)
    :raises HerdflowError: an unknown group, method or cell
    """
    from herdflow.evaluate.suites import EVAL_METHODS, EXPERIMENTS, GROUP_OF, build_cells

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


def evaluate(
    params: Path = typer.Option(Path("params.yaml"), "--params", help="Parameters file (its `eval` section)."),
    out: Path = typer.Option(
        Path("data/eval"),
        "--out",
        help="Output folder, shared: one sub-folder per experiment and method, each replaced as a whole if "
        "empty or written by `evaluate` before; any other file or folder in its place is refused.",
    ),
    group: str = typer.Option(
        None,
        "--group",
        help="Only this experiment (lattice, pachinko, perturbed, fear, "
        "alignment, separation-cohesion) or group (1, 2, 3).",
    ),
    method: str = typer.Option(None, "--method", help="Only this method (default: eval.methods)."),
    cell: str = typer.Option(None, "--cell", help="Only this cell, e.g. lattice-goal3-complex-rule."),
    scenarios: Path = typer.Option(Path("data/scenarios"), "--scenarios", help="The scenarios stage's folder."),
    fields: Path = typer.Option(Path("data/fields"), "--fields", help="The field stage's folder."),
    models: Path = typer.Option(
        None,
        "--models",
        help="dqn: a folder of training runs of one model (DIR/seed-<n>/model.zip, e.g. data/models/predefined): "
        "every run plays the same episodes of each cell; the outputs carry the runs' mean, its spread and each "
        "run's result; only the first run's episodes are recorded. Excludes --model. Default: each "
        "experiment's data/models/<model> of eval.dqn_models.",
    ),
    model: Path = typer.Option(
        None,
        "--model",
        help="dqn: one trained model file instead of --models (a zip of JSON settings and torch tensors; "
        "loading reads them, never runs code from the file).",
    ),
    workers: int = typer.Option(None, "--workers", help="Processes (default: eval.workers)."),
    timings: Path = timings_option(),
    recordings: Path = recordings_option(),
) -> None:
    """Run the paper's experiments (its Sec. V) and write metrics per cell; each cell's
    worker and CPU seconds go to TIMINGS/evaluate/<experiment>-<method>.json, its recording
    (with --recordings) to RECORDINGS/<experiment>-<method>/<cell>.rrd."""
    from herdflow.evaluate.cells import SeedResult, cell_json, run_cells, seeded_cell_json
    from herdflow.params import read_params

    settings = read_params(params)
    config = settings.eval
    cells, folder_cells = select_cells(config, settings.behaviour, group, method, cell)
    if workers is not None and workers < 1:
        raise HerdflowError(f"--workers must be at least 1, got {workers}")
    uses_model = any(c.method == "dqn" for c in cells)
    if not uses_model and (models is not None or model is not None):
        raise HerdflowError("--models and --model are only used by --method dqn")
    # Before any episode: a bad --models folder or --model file is one line now.
    dqn_experiments = list(dict.fromkeys(c.experiment for c in cells if c.method == "dqn"))
    plays = runs_of_experiments(dqn_experiments, config.dqn_models, models, model) if uses_model else {}
    runs = list({run.path: run for played in plays.values() for run in played}.values())  # every model, once
    for name in sorted({folder_name(c.experiment, c.method) for c in cells}):
        # Before any episode: a folder the run may not replace fails now, not after the run.
        inputs = [params, scenarios, fields, *(run.path for run in runs)]
        check_output_dir(out / name, "--out", WRITER, inputs=inputs)
        check_timings(timings_file(timings, name))
        if recordings is not None:
            check_recordings_dir(evaluate_recordings(out, recordings, name), out / name, inputs)
    env_params = None
    if uses_model:
        from herdflow.evaluate.controllers import controller_for

        env_params = settings.env
        # Fails here, before any episode, if a model cannot load or does not fit params env.
        option = "--model" if model is not None else "--models" if models is not None else "eval.dqn_models"
        for run in runs:
            try:
                controller_for("dqn", settings, run.path, env_params=env_params)
            except ModelError as exc:  # a params error names its own file
                raise HerdflowError(f"{option}: {exc}") from None
    record_params = settings.record
    context = replace(
        load_inputs(cells, settings, scenarios, fields),
        model=str(runs[0].path) if runs else None,
        env_params=env_params,
        record_every=record_params.every if record_params.evaluate else 0,
    )

    def progress_of(run: ModelRun | None, several: bool = False):
        label = f" [{run.run}]" if run is not None and several else ""

        def progress(done_cell, result) -> None:
            s = result.summary
            typer.echo(
                f"{done_cell.id}{label}: success {s.success_rate:.2f} "
                f"[{s.success_ci95[0]:.2f}, {s.success_ci95[1]:.2f}] "
                f"({s.successes}/{s.episodes}, {result.wall_seconds:.1f} s, {result.cpu_seconds:.1f} s CPU)",
                err=True,
            )

        return progress

    n_workers = workers or config.workers
    rule_cells = [c for c in cells if c.method != "dqn"]
    dqn_cells = [c for c in cells if c.method == "dqn"]
    results = run_cells(rule_cells, context, n_workers, progress_of(None)) if rule_cells else {}
    documents = {c.id: {**cell_json(c, results[c.id]), "scale": config.scale} for c in rule_cells}
    played: dict[str, list[SeedResult]] = {c.id: [] for c in dqn_cells}
    by_models: dict[tuple, list] = {}  # the cells of the experiments one model's runs play
    for c in dqn_cells:
        by_models.setdefault(tuple(plays[c.experiment]), []).append(c)
    for model_set, model_cells in by_models.items():
        for k, run in enumerate(model_set):
            # Every run plays the same episodes (they follow eval.seed, not the model); the
            # recordings are the first run's, the others are not traced.
            run_context = replace(context, model=str(run.path), record_every=context.record_every if k == 0 else 0)
            got = run_cells(model_cells, run_context, n_workers, progress_of(run, len(model_set) > 1))
            for c in model_cells:
                played[c.id].append(SeedResult(run.run, run.seed, str(run.path), got[c.id]))
            if k == 0:
                results.update(got)
    documents.update({c.id: {**seeded_cell_json(c, played[c.id]), "scale": config.scale} for c in dqn_cells})

    # Everything ran: now write, one folder at a time, each through a temporary folder.
    out.mkdir(parents=True, exist_ok=True)
    folders: dict[str, list[str]] = {}
    for c in folder_cells:
        folders.setdefault(folder_name(c.experiment, c.method), []).append(c.id)
    for name, ids in folders.items():
        if not any(i in documents for i in ids):
            continue
        previous = out / name / CELLS_DIR
        docs = []
        for i in ids:
            if i in documents:
                docs.append(documents[i])
            elif (previous / f"{i}.json").exists():  # --cell: keep the folder's other cells
                docs.append(json.loads((previous / f"{i}.json").read_text(encoding="utf-8")))
        recorded = ([c for c in cells if c.id in ids], results, context, record_params)
        previous_recordings = evaluate_recordings(out, recordings, name)
        kept = [i for i in ids if i not in documents]
        with atomic_dir(out / name, writer=WRITER) as tmp:
            _write_folder(tmp, docs)
            if recordings is None:
                _write_recordings(tmp / RECORDINGS_DIR, *recorded, previous_recordings, kept)
            else:  # a folder of their own, replaced as a whole as the output folder is
                previous_recordings.parent.mkdir(parents=True, exist_ok=True)
                with atomic_dir(previous_recordings, writer=WRITER, option="--recordings") as held:
                    _write_recordings(held, *recorded, previous_recordings, kept)
        if timings is not None:
            _write_timings(timings_file(timings, name), [c.id for c in cells if c.id in ids], results, played)
    typer.echo(f"evaluated {counted(len(cells), 'cell')} ({config.scale} scale) -> {out}")
