"""Stage ``report`` (``herdflow report``): figures (paper Figs. 5–10) and report.md.

Reads every cell document under ``--eval`` (``<experiment>-<method>/cells/*.json``, as
``herdflow evaluate`` writes them), draws the figures, renders one cell's recording per
experiment group in the headless Rerun viewer (``viewer-group<g>.png``, params ``report``)
and writes ``report.md`` next to them; the output folder is built in a temporary folder
and renamed into place. Where the viewer cannot run (no Vulkan driver: ``make
viewer-deps``), the report says so in place of the picture and a warning is printed.
"""

from __future__ import annotations

import json
from pathlib import Path

import typer

from herdflow.atomic import atomic_dir
from herdflow.errors import HerdflowError

REPORT_MD = "report.md"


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


def recording_of(eval_dir: Path, document: dict) -> Path:
    """Where ``herdflow evaluate`` wrote a cell's recording."""
    return eval_dir / f"{document['experiment']}-{document['method']}" / "recordings" / f"{document['cell']}.rrd"


def _viewer_pictures(documents: list[dict], eval_dir: Path, folder: Path, settings) -> list:
    """Render the chosen recordings into ``folder``; a viewer failure becomes the picture's problem."""
    from herdflow.evaluate.report import ViewerPicture, pick_recordings
    from herdflow.record.viewer import screenshot

    chosen = pick_recordings(documents, settings.methods, lambda d: recording_of(eval_dir, d).is_file())
    pictures = []
    for group, document in chosen.items():
        recording = recording_of(eval_dir, document)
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
    out: Path = typer.Option(Path("data/report"), "--out", help="Folder to write (replaced as a whole)."),
    params: Path = typer.Option(
        Path("params.yaml"),
        "--params",
        help="Parameters file (its `report` section; defaults when the file is absent).",
    ),
    model_dir: Path = typer.Option(
        None, "--model-dir", help="The train stage's run directory (train.json, learning_curve.csv)."
    ),
    ablation: Path = typer.Option(None, "--ablation", help="The learner's ablation table (a CSV)."),
) -> None:
    """Draw the paper's Figs. 5–10 from the evaluation and write report.md beside them."""
    import matplotlib.pyplot as plt

    from herdflow.evaluate.report import FIGURE_DPI, ReportParams, all_figures, report_markdown
    from herdflow.params import read_params

    settings = read_params(params).report if params.exists() else ReportParams()
    documents = load_documents(eval_dir)
    figures = all_figures(documents)
    training, curve = _training(model_dir)
    if curve:
        from herdflow.evaluate.report import figure_learning_curve

        figures["learning_curve"] = figure_learning_curve(curve)
    ablation_rows = _csv_rows(ablation, "--ablation") if ablation is not None else []
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_dir(out) as tmp:
        names = []
        for stem, figure in figures.items():
            figure.savefig(tmp / f"{stem}.png", dpi=FIGURE_DPI)
            plt.close(figure)
            names.append(f"{stem}.png")
        pictures = _viewer_pictures(documents, eval_dir, tmp, settings) if settings.screenshots else []
        (tmp / REPORT_MD).write_text(
            report_markdown(
                documents, [n for n in names if n != "learning_curve.png"], pictures, training, curve, ablation_rows
            ),
            encoding="utf-8",
        )
    shots = sum(p.image is not None for p in pictures)
    typer.echo(
        f"wrote {REPORT_MD}, {len(names)} figures and {shots} viewer pictures from {len(documents)} cells -> {out}"
    )


def _csv_rows(path: Path, option: str) -> list[dict]:
    import csv

    if not path.is_file():
        raise HerdflowError(f"{option}: {path} does not exist")
    with path.open(encoding="utf-8", newline="") as stream:
        return list(csv.DictReader(stream))


def _training(model_dir: Path | None) -> tuple[dict | None, list[dict]]:
    """The run's ``train.json`` and learning-curve rows (None and [] where missing)."""
    import json

    if model_dir is None:
        return None, []
    summary = model_dir / "train.json"
    curve = model_dir / "learning_curve.csv"
    training = None
    if summary.is_file():
        try:
            training = json.loads(summary.read_text(encoding="utf-8"))
        except json.JSONDecodeError as exc:
            raise HerdflowError(f"{summary}: not valid JSON ({exc.msg})") from exc
    return training, (_csv_rows(curve, "--model-dir") if curve.is_file() else [])
