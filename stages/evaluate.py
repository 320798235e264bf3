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
                                                  (params ``record``; ``record.evaluate: false``: empty)

With ``--recordings DIR`` (``data/recordings`` in ``dvc.yaml``) the recordings go to
``DIR/<experiment>-<method>/<cell>.rrd`` instead, a folder replaced as a whole as the output
folder is, and the output folder holds no ``recordings``: a recording's bytes differ from
run to run (:mod:`stages.recordings`), the other outputs are the same bytes every time.

``--cell`` re-runs one cell and rewrites only its file inside its folder (and the
folder's metrics and summary).

The learned shepherd (``--method dqn``) plays with one model (``--model PATH``) or with
every training run of one model (``--models DIR``: ``DIR/seed-<n>/model.zip``, in the
order of n; default: each experiment's ``data/models/<model>`` of ``eval.dqn_models``).
``--method dqn-frames`` is the same for the distill stage's frames models (default:
``data/models-frames/<model>``); a model's observation is the one it was trained on.
Every run plays the same episodes of each cell; the cell's document, metrics and summary
row carry the runs' mean (:mod:`herdflow.evaluate.seeds`) in the fields a single model
fills, and each run's result beside it. Only the first run's episodes are recorded.
"""

from __future__ import annotations

import csv
import json
import shutil
from dataclasses import replace
from pathlib import Path

import typer

from herdflow.atomic import atomic_dir, check_output_dir
from herdflow.engine import session
from herdflow.errors import HerdflowError, ModelError
from herdflow.evaluate.seeds import ModelRun
from herdflow.evaluate.suites import select_cells
from herdflow.evaluate.summary import folder_metrics, summary_columns, summary_rows
from herdflow.params import read_params
from herdflow.record.output import write_recording_file
from herdflow.scenario import load_scenario
from herdflow.shepherds import LEARNED_METHODS
from herdflow.timings import check_timings
from herdflow.words import counted
from stages.models import runs_of_experiments
from stages.recordings import EVALUATE_FOLDER, check_recordings_dir, evaluate_recordings, recordings_option
from stages.timings import evaluate_timings, timings_option, write_cell_timings

CELLS_DIR = "cells"
RECORDINGS_DIR = EVALUATE_FOLDER
METRICS_JSON = "metrics.json"
SUMMARY_CSV = "summary.csv"
# The command recorded as each output folder's writer: only it replaces the folder again.
WRITER = "herdflow evaluate"


def folder_name(experiment: str, method: str) -> str:
    """The output folder of one (experiment, method): also the DVC stage's matrix key."""
    return f"{experiment}-{method}"


def _write_folder(tmp: Path, documents: list[dict]) -> None:
    """The cell documents, metrics.json and summary.csv of one output folder, into ``tmp``."""
    (tmp / CELLS_DIR).mkdir(parents=True, exist_ok=True)
    for doc in documents:
        (tmp / CELLS_DIR / f"{doc['cell']}.json").write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    (tmp / METRICS_JSON).write_text(json.dumps(folder_metrics(documents), indent=2) + "\n", encoding="utf-8")
    with (tmp / SUMMARY_CSV).open("w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=summary_columns(documents), restval="", extrasaction="ignore")
        writer.writeheader()
        writer.writerows(summary_rows(documents))


def _write_recordings(folder: Path, cells, results, context, record_params, previous: Path, keep: list[str]) -> None:
    """One ``.rrd`` per cell of ``results`` in ``folder`` (created); ``keep``: other cells' files
    copied from ``previous`` (``--cell`` rewrites only its own)."""
    from herdflow.evaluate.cells import recording_scene

    folder.mkdir(parents=True, exist_ok=True)
    for cell in cells:
        traces = results[cell.id].traces
        if traces is None:
            continue
        scenario, field, maps = recording_scene(cell, context)
        write_recording_file(
            folder / f"{cell.id}.rrd", scenario, traces, field, record_params, "evaluate", episode_scenarios=maps
        )
    for cell_id in keep:
        old = previous / f"{cell_id}.rrd"
        if old.exists():
            shutil.copy2(old, folder / old.name)


def _write_outputs(
    out: Path, folder_cells, cells, documents: dict, results, context, record_params, recordings: Path | None
) -> None:
    """Every output folder that holds a cell of ``documents``, each through a temporary folder;
    ``--cell`` keeps the folder's other cells (their documents and recordings). The recordings
    go into the output folder, or with ``recordings`` into a folder of their own, replaced
    whole as the output folder is."""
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
    # field-flow steers by the field; the learned shepherds draw their field line from it (as in training).
    for env in sorted({c.field_environment for c in cells if c.method in ("field-flow", *LEARNED_METHODS)}):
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


def _plays(cells, config, models: Path | None, model: Path | None) -> dict[str, list[ModelRun]]:
    """The models each experiment's dqn cells play ({} without dqn cells), found before any episode.

    :raises HerdflowError: ``--models`` or ``--model`` without dqn cells, or a bad folder or
        file (:func:`runs_of_experiments`)
    """
    learned = sorted({c.method for c in cells if c.method in LEARNED_METHODS})
    if not learned and (models is not None or model is not None):
        raise HerdflowError("--models and --model are only used by --method dqn or dqn-frames")
    if len(learned) > 1:
        raise HerdflowError(f"one learned method per command: pass --method {learned[0]} or --method {learned[1]}")
    # Before any episode: a bad --models folder or --model file is one line now.
    dqn_experiments = list(dict.fromkeys(c.experiment for c in cells if c.method in LEARNED_METHODS))
    if not learned:
        return {}
    return runs_of_experiments(dqn_experiments, config.dqn_models, models, model, learned[0])


def _context(cells, settings, scenarios: Path, fields: Path, runs: list[ModelRun], option: str):
    """The cells' :class:`~herdflow.evaluate.cells.CellContext`, with the first model and the
    recording settings; every model is loaded first, so one that cannot load, or does not fit
    params env, fails before any episode.

    :param runs: every model the cells play, once
    :param option: where the models came from, for an error (``--model``, ``--models``,
        ``eval.dqn_models``)
    """
    env_params = None
    if runs:
        from herdflow.evaluate.controllers import controller_for

        env_params = settings.env
        for run in runs:
            try:
                controller_for("dqn", settings, run.path, env_params=env_params)
            except ModelError as exc:  # a params error names its own file
                raise HerdflowError(f"{option}: {exc}") from None
    record_params = settings.record
    return replace(
        load_inputs(cells, settings, scenarios, fields),
        model=str(runs[0].path) if runs else None,
        env_params=env_params,
        record_every=record_params.every if record_params.evaluate else 0,
    )


def _progress_of(run: ModelRun | None, several: bool = False):
    """The line printed as each cell of ``run`` (None: the rule cells) finishes."""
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
    from herdflow.evaluate.cells import play_cells

    settings = read_params(params)
    config = settings.eval
    cells, folder_cells = select_cells(config, settings.behaviour, group, method, cell)
    if workers is not None and workers < 1:
        raise HerdflowError(f"--workers must be at least 1, got {workers}")
    plays = _plays(cells, config, models, model)
    runs = list({run.path: run for played in plays.values() for run in played}.values())  # every model, once
    for name in sorted({folder_name(c.experiment, c.method) for c in cells}):
        # Before any episode: a folder the run may not replace fails now, not after the run.
        inputs = [params, scenarios, fields, *(run.path for run in runs)]
        check_output_dir(out / name, "--out", WRITER, inputs=inputs)
        check_timings(evaluate_timings(timings, name))
        if recordings is not None:
            check_recordings_dir(evaluate_recordings(out, recordings, name), out / name, inputs, WRITER)
    option = "--model" if model is not None else "--models" if models is not None else "eval.dqn_models"
    context = _context(cells, settings, scenarios, fields, runs, option)
    with session(settings.engine) as cluster:
        played, results, seconds = play_cells(cells, context, plays, workers or config.workers, _progress_of, cluster)
    documents = {i: {**doc, "scale": config.scale} for i, doc in played.items()}
    # Everything ran: now write, one folder at a time, each through a temporary folder.
    _write_outputs(out, folder_cells, cells, documents, results, context, settings.record, recordings)
    if timings is not None:
        for name in sorted({folder_name(c.experiment, c.method) for c in cells}):
            ids = [c.id for c in folder_cells if folder_name(c.experiment, c.method) == name]
            write_cell_timings(evaluate_timings(timings, name), ids, seconds)
    typer.echo(f"evaluated {counted(len(cells), 'cell')} ({config.scale} scale) -> {out}")
