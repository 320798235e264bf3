"""Stage ``report`` (``herdflow report``): figures (paper Figs. 5–10) and report.md.

The figures come from :mod:`herdflow.evaluate.report`; report.md (the paper's numbers
beside ours, the parameters used, the learner's section, the viewer pictures) is written
here.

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

import json
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import typer

from herdflow.atomic import atomic_dir, check_output_dir
from herdflow.errors import HerdflowError
from herdflow.evaluate.report import (
    PAPER_FEAR,
    PAPER_LATTICE,
    PAPER_NAMES,
    PAPER_PERTURBED,
    PAPER_PRIOR,
    SWEEPS,
    SWEPT_SHORT_NAMES,
    documents_by,
    documents_of,
    episodes_note,
    in_order,
    methods_of,
    x_values,
)
from herdflow.words import counted
from stages.recordings import READ_HELP, cell_recording, recordings_option
from stages.timings import check_timings, read_timings, timings_option, write_timings

REPORT_MD = "report.md"
# The command recorded as the output folder's writer: only it replaces the folder again.
WRITER = "herdflow report"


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
    from herdflow.record.viewer import screenshot

    chosen = pick_recordings(documents, settings.methods, lambda d: recording_of(eval_dir, d, recordings).is_file())
    pictures = []
    for group, document in chosen.items():
        recording = recording_of(eval_dir, document, recordings)
        image = f"viewer-group{group}.png"
        try:
            screenshot(recording, folder / image, settings.window_size)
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
    model_dir: Path = typer.Option(
        None,
        "--model-dir",
        help="The train stage's folder (data/models): train.json (a list of runs, each with model and seed) and "
        "learning_curves.csv (every run's rows, model and seed columns); where they are missing, each "
        "<model>/seed-<n>/ run folder's train.json and learning_curve.csv. A single run's folder "
        "(train.json of one run, learning_curve.csv) works too.",
    ),
    ablation: Path = typer.Option(None, "--ablation", help="The learner's ablation table (a CSV)."),
    timings: Path = timings_option(),
    recordings: Path = recordings_option(READ_HELP),
) -> None:
    """Draw the paper's Figs. 5–10 from the evaluation and write report.md beside them; the
    rollouts' time (TIMINGS/evaluate/*.json, the evaluate stage's) goes to TIMINGS/report.json."""
    from herdflow.evaluate.report import FIGURE_DPI, ReportParams, all_figures, pyplot
    from herdflow.params import read_params

    plt = pyplot()  # the Agg backend before any figure

    settings = read_params(params).report if params.exists() else ReportParams()
    check_output_dir(out, "--out", WRITER, inputs=[eval_dir, params, model_dir, ablation, recordings])
    check_timings(timings / "report.json" if timings is not None else None)
    documents = load_documents(eval_dir)
    figures = all_figures(documents)
    training, curve = _training(model_dir)
    if curve:
        from herdflow.evaluate.report import figure_learning_curve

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
                documents, [n for n in names if n != "learning_curve.png"], pictures, training, curve, ablation_rows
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
    import csv

    if not path.is_file():
        raise HerdflowError(f"{option}: {path} does not exist")
    with path.open(encoding="utf-8", newline="") as stream:
        return list(csv.DictReader(stream))


def _read_json(path: Path):
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise HerdflowError(f"{path}: not valid JSON ({exc})") from None


def _run_folders(model_dir: Path) -> list[tuple[str, int, Path]]:
    """``(model, seed, folder)`` of every ``<model>/seed-<n>/`` run folder, by model then seed."""
    from stages.evaluate import SEED_FOLDER

    found = []
    for folder in model_dir.glob("*/seed-*"):
        match = SEED_FOLDER.match(folder.name)
        if match is not None and folder.is_dir():
            found.append((folder.parent.name, int(match.group(1)), folder))
    return sorted(found, key=lambda f: (f[0], f[1]))


def _run_summary(model_dir: Path, entry: Any) -> dict:
    """One run of the train stage's ``train.json``: its folder's own summary where it is there
    (preset, labels, kept model), under the entry's model name and seed."""
    if not isinstance(entry, dict) or not isinstance(entry.get("folder"), str):
        raise HerdflowError(f"{model_dir / 'train.json'}: runs: expected entries with a folder")
    own = model_dir / entry["folder"] / "train.json"
    details = _read_json(own) if own.is_file() else {}
    if not isinstance(details, dict):
        raise HerdflowError(f"{own}: expected a JSON object (one run's summary)")
    return {**details, **entry, "kept": _kept(details)}


def _training(model_dir: Path | None) -> tuple[list[dict], list[dict]]:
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


# ----------------------------------------------------------------------------------------
# report.md: the paper's numbers beside ours, the parameters used, the learner, the viewer.


def _rate(d: dict | None) -> str:
    """A cell's success: ``rate [Wilson interval]``; several models' runs: their mean with the
    lowest and highest run, ``0.74 (0.70-0.78, 3 seeds)`` (each run: :func:`_seed_table`)."""
    if d is None:
        return "–"
    if d.get("seed_count", 1) > 1:
        return (
            f"{d['success_rate']:.2f} ({d['success_rate_min']:.2f}-{d['success_rate_max']:.2f}, "
            f"{d['seed_count']} seeds)"
        )
    lo, hi = d["success_ci95"]
    return f"{d['success_rate']:.2f} [{lo:.2f}, {hi:.2f}]"


def _seed_table(docs: Sequence[dict]) -> list[str]:
    """Each training run's success per cell (rate [Wilson interval]), for the cells several
    runs played ([] when none did)."""
    seeded = [d for d in docs if d.get("seed_count", 1) > 1]
    if not seeded:
        return []
    runs: list[str] = []
    for d in seeded:
        runs += [b["run"] for b in d["seeds"] if b["run"] not in runs]
    rows = []
    for d in seeded:
        blocks = {b["run"]: b for b in d["seeds"]}
        rows.append(
            [d["condition"], PAPER_NAMES.get(d["method"], d["method"]), _model_of(d)]
            + [_rate(blocks.get(run)) for run in runs]
        )
    return (
        ["Each training run's success on the same episodes (rate [95 % Wilson interval]):", ""]
        + _table(["condition", "method", "model", *runs], rows)
        + [""]
    )


def _model_of(document: dict) -> str:
    """The model (``data/models/<model>/seed-<n>/model.zip``) whose runs played a cell."""
    path = Path(document["seeds"][0].get("model") or "")
    return path.parent.parent.name if path.parent.name.startswith("seed-") else str(path)


def _mean(d: dict | None, key: str, digits: int = 0) -> str:
    if d is None or d.get(key) is None or (isinstance(d[key], float) and math.isnan(d[key])):
        return "–"
    return f"{d[key]:.{digits}f}"


def _table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines


def _success_table(
    docs: Sequence[dict], methods: Sequence[str], paper: dict | None = None, paper_note: str | None = None
) -> list[str]:
    conditions = []
    for d in docs:
        if d["condition"] not in conditions:
            conditions.append(d["condition"])
    cells = documents_by(docs, "condition", "method")
    header = ["condition"] + [f"{PAPER_NAMES.get(m, m)} (ours)" for m in methods]
    if paper:
        header += [f"{PAPER_NAMES[m]} (paper)" for m in paper]
    elif paper_note:
        header += ["paper"]
    rows = []
    for c in conditions:
        row = [c] + [_rate(cells.get((c, m))) for m in methods]
        if paper:
            x = next(d["x_value"] for d in docs if d["condition"] == c)
            row += [f"{values[int(x) - 1]:.2f}" if 0 < int(x) <= len(values) else "–" for values in paper.values()]
        elif paper_note:
            row.append(paper_note)
        rows.append(row)
    return _table(header, rows)


def _quality_table(docs: Sequence[dict], methods: Sequence[str]) -> list[str]:
    header = ["cell", "steps", "path (m)", "max radius (m)", "energy (m/s)"]
    rows = []
    for method in methods:
        for d in docs:
            if d["method"] != method:
                continue
            rows.append(
                [
                    d["cell"],
                    _mean(d, "mean_completion_steps"),
                    _mean(d, "mean_path_length_m", 1),
                    _mean(d, "mean_max_radius_m", 2),
                    _mean(d, "mean_energy_per_s", 2),
                ]
            )
    return _table(header, rows)


def _parameters(documents: Sequence[dict]) -> list[str]:
    rows = []
    for experiment in ("lattice", "pachinko", "perturbed", "fear", "alignment", "separation-cohesion"):
        docs = documents_of(documents, experiment)
        if not docs:
            continue
        first = docs[0]
        values = ", ".join(str(v) for v in x_values(docs))
        coefficients = "; ".join(sorted({d["coefficients"] for d in docs}))
        if experiment in SWEPT_SHORT_NAMES:  # the swept coefficient(s) differ per cell: say so once
            swept = SWEPT_SHORT_NAMES[experiment]
            coefficients = ", ".join(
                f"{name} swept" if name in swept else f"{name} {value}"
                for name, value in (part.split(" ", 1) for part in first["coefficients"].split(", "))
            )
        seeds = f"{first['seed']}..{first['seed'] + first['episodes'] - 1}"
        if first.get("map_seed") is not None:
            seeds += f", maps from map_seed {first['map_seed']}"
        rows.append(
            [
                experiment,
                f"{first['x_name']}: {values}",
                "/".join(str(s) for s in sorted({d["sheep"] for d in docs})),
                coefficients,
                episodes_note(docs),
                seeds,
            ]
        )
    return _table(["experiment", "values", "sheep", "coefficients", "runs, limit", "episode seeds"], rows)


GROUP_TITLES = {1: "goal areas", 2: "perturbed three-layer maps", 3: "robustness sweeps"}
# What a viewer picture shows: the recordings' default blueprint (herdflow.record.rrd),
# its time cursor on the last step. Checked by eye on the pictures of every group.
VIEWER_CAPTION = (
    "The recording's default blueprint at its last step. Left: the world view of episode 000 "
    "(tabs for the other episodes and one with all of them): the map's obstacles (orange), "
    "the goal (green circle) and the start (blue circle), the sheep (white points), the shepherd "
    "(red), the flock's centre and bounding circle (yellow) and the trails of the last "
    "`record.trail_steps` steps (sheep grey, shepherd red). "
    "Right: the events log (each episode's seed and sheep count, then its success or "
    "termination cause). Below: distance to the goal and flock radius of every episode over time."
)


@dataclass(frozen=True)
class ViewerPicture:
    """One experiment group's picture of the Rerun viewer, as the report embeds it.

    :param group: the experiment group (1, 2, 3)
    :param cell: the cell whose recording is shown
    :param recording: the recording's path as the reader should open it
    :param image: the PNG's file name (relative to the report), or None when there is none
    :param problem: why there is no picture (e.g. the viewer found no Vulkan driver)
    """

    group: int
    cell: str
    recording: str
    image: str | None = None
    problem: str | None = None


def pick_recordings(
    documents: Sequence[dict], methods: Sequence[str], has_recording: Callable[[dict], bool]
) -> dict[int, dict]:
    """One cell per experiment group for its viewer picture.

    The group's first experiment (report order) that has a recorded cell of the first of
    ``methods`` that has any; its first cell in report order.

    :param methods: preferred methods, best first
    :param has_recording: whether a cell document's recording exists
    :returns: the chosen cell document per group number
    """
    chosen: dict[int, dict] = {}
    ordered = in_order(documents)
    for group in sorted({int(d["group"]) for d in ordered}):
        in_group = [d for d in ordered if int(d["group"]) == group and has_recording(d)]
        for method in methods:
            candidates = [d for d in in_group if d["method"] == method]
            if candidates:
                chosen[group] = candidates[0]
                break
    return chosen


def _viewer_section(pictures: Sequence[ViewerPicture]) -> list[str]:
    lines = [
        "## The recordings in the viewer (one per experiment group)",
        "",
        "Every cell's episodes are recorded, one `<cell>.rrd` per cell (the pipeline's in "
        "`data/recordings/<experiment>-<method>/`, docs/recordings.md); open one with `herdflow view FILE.rrd`. "
        "These pictures are the real Rerun viewer, run without "
        "a screen (`herdflow view FILE.rrd --screenshot OUT.png`).",
        "",
        VIEWER_CAPTION,
        "",
    ]
    for picture in pictures:
        title = f"Group {picture.group} ({GROUP_TITLES.get(picture.group, 'experiments')}): `{picture.cell}`"
        lines += [f"### {title}", ""]
        if picture.image is not None:
            lines += [f"![{picture.cell} in the Rerun viewer]({picture.image})", ""]
        else:
            lines += [f"_No picture: {picture.problem}_", ""]
        lines += [f"Recording: `{picture.recording}`", ""]
    return lines


WHAT_DIFFERS = [
    "- **The sheep** are the force model of the authors' simulator (jmlien/shepherding): fear first, "
    "then damping, a forward-ray obstacle force, separation, alignment and cohesion filling a 30 N "
    "budget in that order, 0.43 m bodies that only push apart while they touch, explicit Euler, a "
    "Gaussian start with random 1 m/s headings, no behaviour noise. The coefficients are the paper's "
    "(fear 10, alignment 10, 6 m view and fear range), not the authors' example files' (fear 15, "
    "alignment 3, 5 m).",
    "- **The maps**: pachinko is the authors' map (goal 1 is theirs; goals 2-5 are ours, along the "
    "walls). The authors' code has no lattice and no three-layer map: ours are read off the paper's "
    "figures.",
    "- **The rule shepherds** follow the authors' simple rule and the paper's description of the "
    "complex rule, on a roadmap that always connects start and goal (the authors' 80-node roadmap is "
    "often disconnected on the three-layer map). The shepherd's speed is capped at 15 m/s, about "
    "what the authors' uncapped 15 N pull reaches.",
    "- **Step limits** of the lattice goals are ours, derived as the paper says, from the simple rule: "
    "its mean success time per goal, rounded up to 500 steps (`eval.lattice.max_steps`).",
    "- **The learned shepherd** (DRL+PF) is trained for minutes on a CPU, where the paper trained about "
    "20 hours on a GPU; its row shows what that budget buys. By default (`train.preset: state`) it sees the "
    "flock's geometry as 44 numbers (`env.observation.kind: state`, docs/env.md), not the paper's frames, and "
    "learns with the complex rule's labels on its own states; `train.preset: paper` is the paper's learner.",
]
"""The report's list of the ways this reproduction departs from the paper's setup."""


def _kept(run: dict) -> dict:
    """The kept model's entry of a run's summary (``train.keep``): ``model`` in a summary that
    names no model, else ``kept`` ({} when absent: a summary written before train.keep)."""
    for key in ("kept", "model"):
        if isinstance(run.get(key), dict):
            return run[key]
    return {}


def _model_name(run: dict) -> str:
    """A run's model name (``model`` as a string, or the kept model's ``name``; ``dqn`` for a
    summary without one)."""
    if isinstance(run.get("model"), str):
        return run["model"]
    return str(_kept(run).get("name", "dqn"))


def _run_paragraph(training: dict, intro: str = "The model of the DRL+PF rows") -> str:
    """One training run's summary in a sentence or three."""
    demos = training.get("demonstrations") or {}
    stage = training.get("stage") or {}
    nodes = stage.get("expert_roadmap_nodes")  # None: the labelling rule plans on the rules' own roadmap
    roadmap = f" on a {nodes}-node roadmap" if nodes else ""
    kept = _kept(training)
    chosen = (
        f" The rows' model is the {kept.get('keep')} one (`train.keep`): {kept.get('timesteps')} agent steps, "
        f"success {kept.get('eval_success_rate')} and mean return {kept.get('eval_mean_reward')} on those episodes."
        if kept
        else ""
    )
    return (
        f"{intro}: preset `{training.get('preset', 'default')}`, "
        f"{training.get('timesteps')} agent steps on {training.get('device')}, "
        f"{training.get('pretrain_steps', 0)} pre-training steps on "
        f"{demos.get('transitions', 0)} demonstration transitions "
        f"({counted(demos.get('episodes', 0), 'episode')} of `{demos.get('source', 'none')}`), "
        f"rule labels on its own transitions: `{stage.get('expert', 'none')}`{roadmap}. "
        f"Last evaluation on held-out seeds of the training env: success "
        f"{training.get('final_eval_success_rate')}, mean return {training.get('final_eval_mean_reward')}."
        f"{chosen}"
    )


def _runs_table(runs: Sequence[dict]) -> list[str]:
    """One row per training run: what ended it, how far it got, its last and kept evaluation."""
    rows = []
    for run in runs:
        kept = _kept(run)
        stage = run.get("stage") or {}
        rows.append(
            [
                f"`{_model_name(run)}`",
                str(run.get("seed", "–")),
                f"`{run.get('preset', 'default')}`",
                str(run.get("timesteps")),
                str(run.get("stopped_by", "–")),
                f"`{stage.get('expert', 'none')}`",
                str(run.get("final_eval_success_rate")),
                f"{kept.get('keep')}: {kept.get('timesteps')} steps, {kept.get('eval_success_rate')}" if kept else "–",
            ]
        )
    header = ["model", "seed", "preset", "agent steps", "stopped by", "labels", "last eval", "kept"]
    return _table(header, rows)


def models_note(runs: Sequence[dict], documents: Sequence[dict]) -> list[str]:
    """The report's header lines on the learned shepherd's models: how many training runs
    (seeds) each has, which experiments it played, and what ended each run; a run its
    wall-clock cap stopped is said to be a different model. [] when there is no model."""
    served: dict[str, list[str]] = {}
    seeds_of: dict[str, int] = {}
    for d in documents:
        if d["method"] == "dqn" and d.get("seeds"):
            model = _model_of(d)
            if d["experiment"] not in served.setdefault(model, []):
                served[model].append(d["experiment"])
            seeds_of[model] = max(seeds_of.get(model, 0), d.get("seed_count", 1))
    by_model: dict[str, list[dict]] = {}
    for run in runs:
        by_model.setdefault(_model_name(run), []).append(run)
    if not by_model and not served:
        return []
    parts = []
    for model in list(by_model) + [m for m in served if m not in by_model]:
        own = by_model.get(model, [])
        count = len(own) or seeds_of.get(model, 0)
        stops = ", ".join(f"seed {r.get('seed', '?')}: {r.get('stopped_by', '?')}" for r in own)
        where = f", evaluated on {', '.join(served[model])}" if model in served else ""
        parts.append(f"`{model}` {counted(count, 'seed')}{where}" + (f" (stopped by: {stops})" if stops else ""))
    lines = [
        "DRL+PF models (training runs of one model differ only by their seed; a DRL+PF cell gives their "
        "mean and spread, each run's value in the table below its group): " + "; ".join(parts) + "."
    ]
    capped = [r for r in runs if r.get("stopped_by") == "budget_s"]
    if capped:
        names = ", ".join(f"`{_model_name(r)}` seed {r.get('seed', '?')}" for r in capped)
        lines += [
            "",
            f"**{names} stopped at the wall-clock cap (`train.budget_s`)**, not at `train.timesteps`: "
            "how far such a run got depends on the machine's speed, so it is a different model from a run "
            "that reached its step count: compare its rows with the other seeds' with care.",
        ]
    return lines + [""]


def _learner_section(
    training: dict | Sequence[dict] | None, curve: Sequence[dict], ablation: Sequence[dict]
) -> list[str]:
    """How the models of the DRL+PF rows were trained, and the ablation at equal wall-clock budget.

    :param training: the runs' summaries (one ``train.json`` each), or one run's summary
    """
    runs = [training] if isinstance(training, dict) else list(training or [])
    lines = ["## The learned shepherd (DRL+PF)", ""]
    if len(runs) == 1:
        lines += [_run_paragraph(runs[0]), ""]
    elif runs:
        lines += [
            f"{counted(len(runs), 'training run')} (`herdflow train`; each row one run folder "
            "`data/models/<model>/seed-<n>/`):",
            "",
        ]
        lines += _runs_table(runs) + [""]
        first = runs[0]
        lines += [_run_paragraph(first, f"The first run (`{_model_name(first)}` seed {first.get('seed', '?')})"), ""]
    else:
        lines += ["(no training summary found)", ""]
    if curve:
        lines += ["![learning curve](learning_curve.png)", ""]
    if ablation:
        header = list(ablation[0])
        lines += [
            "### Ablation at equal wall-clock budget",
            "",
            "Each row trained with the same `train.budget_s`, then was evaluated on held-out perturbed "
            "three-layer maps with 7 sheep (`experiments/run.sh`; the table is `docs/ablation.csv`, "
            "discussed in `docs/learning.md`). The rows of one batch (the commit they ran at) shared "
            "one 2-core machine: compare rows within a batch.",
            "",
        ]
        lines += _table(header, ([str(row.get(k, "")) for k in header] for row in ablation)) + [""]
    return lines


def report_markdown(
    documents: Sequence[dict],
    figure_files: Sequence[str],
    pictures: Sequence[ViewerPicture] = (),
    training: dict | Sequence[dict] | None = None,
    curve: Sequence[dict] = (),
    ablation: Sequence[dict] = (),
) -> str:
    """The report: our numbers and the paper's side by side, the parameters, how to re-run.

    :param documents: every cell document
    :param figure_files: the figure file names, in order (relative to the report)
    :param pictures: the viewer pictures (none: no such section)
    :param training: the training runs' summaries (``train.json`` of each), or one run's
        (None or []: not shown)
    :param curve: its learning-curve rows (``learning_curve.png`` is then linked)
    :param ablation: rows of the learner's ablation table
    """
    documents = in_order(documents)
    methods = methods_of(documents)
    scales = sorted({d.get("scale", "?") for d in documents})
    lines = [
        "# herdflow evaluation report",
        "",
        f"Scale: **{', '.join(scales)}** (`eval.scale`; `paper` = the paper's run counts and limits). "
        f"Methods: {', '.join(PAPER_NAMES.get(m, m) for m in methods)}. "
        f"{counted(len(documents), 'cell')}, {counted(sum(d['episodes'] for d in documents), 'episode')}.",
        "",
        "Success rates are shown as rate [95 % Wilson interval]; a DRL+PF cell that several training runs "
        "played as their mean (lowest-highest run, how many seeds); means are over successful runs only. "
        "The paper's numbers are from Zhi & Lien (IROS 2022); the paper's "
        "DRL+PF is our `dqn` method"
        + ("" if "dqn" in methods else " (no dqn cells in this evaluation)")
        + f"; {PAPER_PRIOR}. field-flow (no shepherd: the sheep follow the optimised field, fear off) is "
        "the surrogate's reference row, so it does not react to the fear sweep.",
        "",
    ]
    runs = [training] if isinstance(training, dict) else list(training or [])
    lines += models_note(runs, documents)
    lines += ["## What differs from the paper", ""] + WHAT_DIFFERS + [""]
    lines += ["## Parameters", ""] + _parameters(documents) + [""]

    goal_docs = documents_of(documents, "lattice")
    lines += ["## Group 1 — goal areas (paper Fig. 5)", ""]
    if goal_docs:
        lines += ["### Lattice", ""] + _success_table(goal_docs, methods, PAPER_LATTICE) + [""]
    pachinko = documents_of(documents, "pachinko")
    if pachinko:
        lines += (
            ["### Pachinko", ""] + _success_table(pachinko, methods, paper_note="(the paper gives no number)") + [""]
        )
    lines += _seed_table(goal_docs + pachinko)
    perturbed = documents_of(documents, "perturbed")
    lines += ["## Group 2 — perturbed three-layer maps (paper Fig. 6)", ""]
    for sheep in sorted({d["sheep"] for d in perturbed}):
        part = documents_of(perturbed, "perturbed", sheep)
        lines += (
            [f"### {sheep} sheep", ""]
            + _success_table(part, methods, paper_note=PAPER_PERTURBED.get(sheep, "–"))
            + [""]
        )
    lines += _seed_table(perturbed)
    lines += ["## Group 3 — robustness on the six-fence three-layer map (paper Figs. 7–10)", ""]
    for experiment, _stem in SWEEPS:
        docs = documents_of(documents, experiment)
        if docs:
            note = PAPER_FEAR if experiment == "fear" else "(the paper gives no number)"
            lines += [f"### {experiment} ({docs[0]['sheep']} sheep)", ""]
            lines += _success_table(docs, methods, paper_note=note) + [""]
    lines += _seed_table([d for experiment, _stem in SWEEPS for d in documents_of(documents, experiment)])
    if runs or curve or ablation:
        lines += _learner_section(training, curve, ablation)
    lines += ["## Control quality (means over successful runs)", ""]
    lines += _quality_table(documents, methods) + [""]
    lines += ["## Figures", ""] + [f"![{name}]({name})" for name in figure_files] + [""]
    if pictures:
        lines += _viewer_section(pictures)
    lines += [
        "## Re-running",
        "",
        "- One (experiment, method) stage: `dvc repro evaluate@<experiment>-<method>`, "
        "e.g. `dvc repro evaluate@lattice-complex-rule`; the learned shepherd: "
        "`dvc repro evaluate-dqn@<experiment>`; then `dvc repro report`.",
        "- The learned shepherd outside DVC: `herdflow evaluate --group <experiment> --method dqn --models "
        "data/models/<model>` (every `seed-<n>/model.zip` of the model `eval.dqn_models` names), or "
        "`--model FILE` for one model.",
        "- One cell alone (outside DVC, same numbers): `herdflow evaluate --cell <cell>`, "
        "e.g. `herdflow evaluate --cell "
        + (documents[0]["cell"] if documents else "lattice-goal1-complex-rule")
        + "`.",
        "- One group: `herdflow evaluate --group 1` (or an experiment name).",
        "- The paper's scale: `dvc exp run -S eval.scale=paper` (50 tests per goal, 200 per perturbed "
        "variant, 11 000 steps); fewer runs for one experiment: `dvc exp run -S eval.lattice.episodes=10` "
        "re-runs only the lattice stages.",
        "- Per-cell metrics: `data/eval/<experiment>-<method>/cells/<cell>.json`; `dvc metrics show` "
        "lists every success rate.",
        "",
    ]
    return "\n".join(lines)
