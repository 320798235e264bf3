"""Stage ``report`` (``herdflow report``): figures (paper Figs. 5–10) and report.md.

The figures come from :mod:`herdflow.evaluate.report`, report.md's text (the paper's
numbers beside ours, the parameters used, the learner's section, the viewer pictures) from
:mod:`herdflow.evaluate.markdown`; this stage reads the inputs, says where the pipeline's
files lie (:data:`PIPELINE_TEXT`) and writes the outputs.

Reads every cell document under ``--eval`` (``<experiment>-<method>/cells/*.json``, as
``herdflow evaluate`` writes them), draws the figures, renders one cell's recording per
experiment group in the headless Rerun viewer (``viewer-group<g>.png``, params ``report``;
the recordings under ``--recordings``, the evaluate stage's, or else beside the cells)
and writes ``report.md`` next to them; the output folder is checked before anything is
drawn (only a folder this stage wrote is replaced), built in a temporary folder and
renamed into place. Where the viewer cannot run (no Vulkan driver: ``make
viewer-deps``), the report says so in place of the picture and a warning is printed.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import typer

from herdflow.atomic import atomic_dir, check_output_dir
from herdflow.errors import HerdflowError
from herdflow.evaluate.markdown import PipelineText, ViewerPicture, kept_model, pick_recordings, report_markdown
from herdflow.evaluate.report import (
    FIGURE_DPI,
    FRAMES_SUFFIX,
    ReportParams,
    all_figures,
    figure_learning_curve,
    pyplot,
)
from herdflow.params import read_params
from herdflow.record import viewer
from herdflow.timings import check_timings, read_timings, write_timings
from herdflow.words import counted
from stages.models import SEED_FOLDER
from stages.recordings import READ_HELP, cell_recording, recordings_option
from stages.timings import timings_option

REPORT_MD = "report.md"
# The command recorded as the output folder's writer: only it replaces the folder again.
WRITER = "herdflow report"
# What report.md says of this pipeline's files and commands (the library knows neither).
PIPELINE_TEXT = PipelineText(
    recordings="Every cell's episodes are recorded, one `<cell>.rrd` per cell (the pipeline's in "
    "`data/recordings/<experiment>-<method>/`, docs/recordings.md); open one with `herdflow view FILE.rrd`. "
    "These pictures are the real Rerun viewer, run without "
    "a screen (`herdflow view FILE.rrd --screenshot OUT.png`).",
    run_folders="{runs} (`herdflow train`; each row one run folder `data/models/<model>/seed-<n>/`):",
    ablation="Each row trained with the same `train.budget_s`, then was evaluated on held-out perturbed "
    "three-layer maps with 7 sheep (`experiments/run.sh`; the table is `docs/ablation.csv`, "
    "discussed in `docs/learning.md`). The rows of one batch (the commit they ran at) shared "
    "one 2-core machine: compare rows within a batch.",
    rerunning=(
        "- One (experiment, method) stage: `dvc repro evaluate@<experiment>-<method>`, "
        "e.g. `dvc repro evaluate@lattice-complex-rule`; the learned shepherd: "
        "`dvc repro evaluate-dqn@<experiment>`; then `dvc repro report`.",
        "- The learned shepherd outside DVC: `herdflow evaluate --group <experiment> --method dqn --models "
        "data/models/<model>` (every `seed-<n>/model.zip` of the model `eval.dqn_models` names), or "
        "`--model FILE` for one model.",
        "- One cell alone (outside DVC, same numbers): `herdflow evaluate --cell <cell>`, "
        "e.g. `herdflow evaluate --cell {cell}`.",
        "- One group: `herdflow evaluate --group 1` (or an experiment name).",
        "- The paper's scale: `dvc exp run -S eval.scale=paper` (50 tests per goal, 200 per perturbed "
        "variant, 11 000 steps); fewer runs for one experiment: `dvc exp run -S eval.lattice.episodes=10` "
        "re-runs only the lattice stages.",
        "- Per-cell metrics: `data/eval/<experiment>-<method>/cells/<cell>.json`; `dvc metrics show` "
        "lists every success rate.",
    ),
)


def load_documents(eval_dir: Path) -> list[dict]:
    """Every cell document under ``eval_dir``, in a stable order.

    :raises HerdflowError: when the folder is missing, empty or holds a broken file
    """
    if not eval_dir.is_dir():
        raise HerdflowError(f"{eval_dir}: no such folder (run `dvc repro evaluate` first)")
    documents = []
    for path in sorted(eval_dir.glob("*/cells/*.json")):
        try:
            document = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise HerdflowError(f"{path}: not valid JSON ({exc})") from None
        if not isinstance(document, dict) or "cell" not in document or "success_rate" not in document:
            raise HerdflowError(f"{path}: not a cell document of `herdflow evaluate`")
        documents.append(document)
    if not documents:
        raise HerdflowError(f"{eval_dir}: no cell documents (<experiment>-<method>/cells/*.json)")
    return documents


def recording_of(eval_dir: Path, document: dict, recordings: Path | None = None) -> Path:
    """Where ``herdflow evaluate`` wrote a cell's recording: under ``recordings`` (its
    ``--recordings``) when it is there, else beside the cell in ``eval_dir``."""
    return cell_recording(eval_dir, recordings, document)


def _viewer_pictures(
    documents: list[dict], eval_dir: Path, folder: Path, settings, recordings: Path | None = None
) -> list:
    """Render the chosen recordings into ``folder``; a viewer failure becomes the picture's problem."""
    chosen = pick_recordings(documents, settings.methods, lambda d: recording_of(eval_dir, d, recordings).is_file())
    pictures = []
    for group, document in chosen.items():
        recording = recording_of(eval_dir, document, recordings)
        image = f"viewer-group{group}.png"
        try:
            viewer.screenshot(recording, folder / image, settings.window_size)
            pictures.append(ViewerPicture(group, document["cell"], str(recording), image))
        except HerdflowError as exc:
            typer.echo(f"warning: no viewer picture for group {group}: {exc}", err=True)
            pictures.append(
                ViewerPicture(
                    group,
                    document["cell"],
                    str(recording),
                    problem=f"the headless viewer failed ({exc}); with a Vulkan driver "
                    "(`make viewer-deps`) re-run `dvc repro -f report`.",
                )
            )
    return pictures


def report(
    eval_dir: Path = typer.Option(Path("data/eval"), "--eval", help="The evaluate stage's folder."),
    out: Path = typer.Option(
        Path("data/report"),
        "--out",
        help="Folder to write: created, or replaced as a whole if empty or written by `report` before; "
        "any other existing file or folder is refused.",
    ),
    params: Path = typer.Option(
        Path("params.yaml"),
        "--params",
        help="Parameters file (its `report` section; defaults when the file is absent).",
    ),
    model_dirs: list[Path] = typer.Option(
        None,
        "--model-dir",
        help="The train stage's folder (data/models): train.json (a list of runs, each with model and seed) and "
        "learning_curves.csv (every run's rows, model and seed columns); where they are missing, each "
        "<model>/seed-<n>/ run folder's train.json and learning_curve.csv. A single run's folder "
        "(train.json of one run, learning_curve.csv) works too. Repeat it for the distill stage's folder "
        "(data/models-frames): its models are named <model>-frames.",
    ),
    ablation: Path = typer.Option(None, "--ablation", help="The learner's ablation table (a CSV)."),
    timings: Path = timings_option(),
    recordings: Path = recordings_option(READ_HELP),
) -> None:
    """Draw the paper's Figs. 5–10 from the evaluation and write report.md beside them; the
    rollouts' time (TIMINGS/evaluate/*.json, the evaluate stage's) goes to TIMINGS/report.json."""
    plt = pyplot()  # the Agg backend before any figure

    settings = read_params(params).report if params.exists() else ReportParams()
    model_dirs = list(model_dirs or [])
    check_output_dir(out, "--out", WRITER, inputs=[eval_dir, params, *model_dirs, ablation, recordings])
    check_timings(timings / "report.json" if timings is not None else None)
    documents = load_documents(eval_dir)
    figures = all_figures(documents)
    training, curve = [], []
    for model_dir in model_dirs:
        runs, rows = read_training(model_dir)
        if runs and all(is_distilled(run) for run in runs):
            runs, rows = as_frames_models(runs, rows)
        training += runs
        curve += rows
    if curve:
        figures["learning_curve"] = figure_learning_curve(curve)
    ablation_rows = _csv_rows(ablation, "--ablation") if ablation is not None else []
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_dir(out, writer=WRITER) as tmp:
        names = []
        for stem, figure in figures.items():
            figure.savefig(tmp / f"{stem}.png", dpi=FIGURE_DPI)
            plt.close(figure)
            names.append(f"{stem}.png")
        pictures = _viewer_pictures(documents, eval_dir, tmp, settings, recordings) if settings.screenshots else []
        (tmp / REPORT_MD).write_text(
            report_markdown(
                documents,
                [n for n in names if n != "learning_curve.png"],
                pictures,
                training,
                curve,
                ablation_rows,
                PIPELINE_TEXT,
            ),
            encoding="utf-8",
        )
    shots = sum(p.image is not None for p in pictures)
    rollouts = ""
    if timings is not None:
        spent = rollout_seconds(documents, timings)
        write_timings(timings / "report.json", spent)
        rollouts = (
            f" ({spent['worker_seconds'] / 60:.1f} worker-minutes of rollouts, {spent['cpu_seconds'] / 60:.1f} "
            f"CPU-minutes, timed for {counted(spent['cells_timed'], 'cell')})"
        )
    typer.echo(
        f"wrote {REPORT_MD}, {counted(len(names), 'figure')} and {counted(shots, 'viewer picture')} "
        f"from {counted(len(documents), 'cell')}{rollouts} -> {out}"
    )


def rollout_seconds(documents: Sequence[dict], timings: Path) -> dict[str, Any]:
    """The worker and CPU seconds of the cells in ``documents``, from the evaluate stage's
    timings files under ``timings`` (a cell without one is not counted: ``cells_timed`` says
    how many were)."""
    per_cell: dict[str, dict] = {}
    for path in sorted((timings / "evaluate").glob("*.json")):
        per_cell.update(read_timings(path).get("cells") or {})
    timed = [per_cell[d["cell"]] for d in documents if isinstance(per_cell.get(d.get("cell")), dict)]
    return {
        "cells": len(documents),
        "cells_timed": len(timed),
        "worker_seconds": round(sum(float(t.get("worker_seconds", 0.0)) for t in timed), 3),
        "cpu_seconds": round(sum(float(t.get("cpu_seconds", 0.0)) for t in timed), 3),
    }


def _csv_rows(path: Path, option: str) -> list[dict]:

    if not path.is_file():
        raise HerdflowError(f"{option}: {path} does not exist")
    with path.open(encoding="utf-8", newline="") as stream:
        return list(csv.DictReader(stream))


def _read_json(path: Path):
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise HerdflowError(f"{path}: not valid JSON ({exc})") from None


def is_distilled(run: dict) -> bool:
    """Whether a training run's summary is the distill stage's (a frames student of a teacher)."""
    return run.get("observation") == "frames" and bool((run.get("stage") or {}).get("teacher"))


def as_frames_models(runs: list[dict], curve: list[dict]) -> tuple[list[dict], list[dict]]:
    """The distill stage's runs and curve rows under their report names, ``<model>-frames``
    (their folders are named as their teachers' models)."""
    renamed = []
    for run in runs:
        name = run["model"] if isinstance(run.get("model"), str) else kept_model(run).get("name", "dqn")
        renamed.append({**run, "model": f"{name}{FRAMES_SUFFIX}"})
    return renamed, [{**row, "model": f"{row.get('model') or 'dqn'}{FRAMES_SUFFIX}"} for row in curve]


def _run_folders(model_dir: Path) -> list[tuple[str, int, Path]]:
    """``(model, seed, folder)`` of every ``<model>/seed-<n>/`` run folder, by model then seed."""

    found = []
    for folder in model_dir.glob("*/seed-*"):
        match = SEED_FOLDER.match(folder.name)
        if match is not None and folder.is_dir():
            found.append((folder.parent.name, int(match.group(1)), folder))
    return sorted(found, key=lambda f: (f[0], f[1]))


def _run_summary(model_dir: Path, entry: Any) -> dict:
    """One run of the train stage's ``train.json``: its folder's own summary where it is there
    (observation, labels, kept model), under the entry's model name and seed."""
    if not isinstance(entry, dict) or not isinstance(entry.get("folder"), str):
        raise HerdflowError(f"{model_dir / 'train.json'}: runs: expected entries with a folder")
    own = model_dir / entry["folder"] / "train.json"
    details = _read_json(own) if own.is_file() else {}
    if not isinstance(details, dict):
        raise HerdflowError(f"{own}: expected a JSON object (one run's summary)")
    return {**details, **entry, "kept": kept_model(details)}


def read_training(model_dir: Path | None) -> tuple[list[dict], list[dict]]:
    """The training runs' summaries and their learning-curve rows ([] and [] where missing).

    ``model_dir/train.json`` is a list of runs (each with ``model`` and ``seed``), or one
    run's summary (a single run's folder); ``model_dir/learning_curves.csv`` holds every
    run's rows (``model`` and ``seed`` columns), or ``learning_curve.csv`` one run's. Where
    the folder has neither, each ``<model>/seed-<n>/`` run folder's own files are read.
    """
    if model_dir is None:
        return [], []
    summary = model_dir / "train.json"
    runs: list[dict] = []
    if summary.is_file():
        data = _read_json(summary)
        if isinstance(data, dict) and isinstance(data.get("runs"), dict):
            # The train stage's summary: one entry per run, whose folder's train.json has the details.
            data = [_run_summary(model_dir, entry) for entry in data["runs"].values()]
        elif isinstance(data, dict):
            data = [data]
        if not isinstance(data, list) or not all(isinstance(run, dict) for run in data):
            raise HerdflowError(f"{summary}: expected a list of training runs (JSON objects)")
        runs = data
    folders = _run_folders(model_dir)
    if not runs:
        for model, seed, folder in folders:
            if (folder / "train.json").is_file():
                run = _read_json(folder / "train.json")
                if not isinstance(run, dict):
                    raise HerdflowError(f"{folder / 'train.json'}: expected a JSON object (one run's summary)")
                runs.append({"model": model, "seed": seed, **run})
    curve: list[dict] = []
    if (model_dir / "learning_curves.csv").is_file():
        curve = _csv_rows(model_dir / "learning_curves.csv", "--model-dir")
    elif (model_dir / "learning_curve.csv").is_file():
        curve = _csv_rows(model_dir / "learning_curve.csv", "--model-dir")
    else:
        for model, seed, folder in folders:
            if (folder / "learning_curve.csv").is_file():
                rows = _csv_rows(folder / "learning_curve.csv", "--model-dir")
                curve += [{**row, "model": model, "seed": str(seed)} for row in rows]
    return runs, curve
