"""Stage ``distill`` (``herdflow distill``): the frames learner of every model, from its state model.

Each train stage run ``TEACHERS/<model>/seed-<seed>/`` (the state observation) is distilled
into a frames HerdDQN in ``OUT/<model>/seed-<seed>/``: the student acts on the paper's
pixel-blob frames and fits the teacher's Q-values on the states its play reaches
(:mod:`herdflow.rl.distill`; the params: :mod:`herdflow.training.distill`). The runs, their
folders and summaries are the train stage's (:mod:`herdflow.training.fanout`), so
``herdflow evaluate --method dqn-frames --models OUT/<model>`` plays them as it plays the
state models.
"""

from __future__ import annotations

from pathlib import Path

import typer

from herdflow.atomic import check_folder_writable
from herdflow.params import read_params
from herdflow.rl.runs import StopSignals
from herdflow.training.distill import distill_params_from, student_params
from herdflow.training.fanout import describe_stop, train_runs, write_summaries
from stages.recordings import recordings_option
from stages.timings import timings_option


def distill_command(
    params: Path = typer.Option(
        Path("params.yaml"), "--params", help="The params file (sections distill, train, env, ...)."
    ),
    teachers: Path = typer.Option(
        Path("data/models"),
        "--teachers",
        help="The train stage's models folder: TEACHERS/<model>/seed-<seed>/model.zip.",
    ),
    scenarios: Path = typer.Option(
        Path("data/scenarios"), "--scenarios", help="The scenarios stage's folder (<map>.yaml of the fixed maps)."
    ),
    fields: Path = typer.Option(
        Path("data/fields"), "--fields", help="The field stage's folder (<map>/field.json, one per map)."
    ),
    out: Path = typer.Option(
        Path("data/models-frames"),
        "--out",
        help="Students' folder: each run in OUT/<model>/seed-<seed>/ (new or empty, or --overwrite), "
        "every run's summary in OUT/train.json, their learning curves in OUT/learning_curves.csv.",
    ),
    model_names: list[str] = typer.Option(
        None,
        "--model",
        metavar="NAME",
        help="Distil this model of train.models (repeat for several; default: distill.models).",
    ),
    seeds: list[int] = typer.Option(
        None, "--seed", metavar="SEED", help="Distil this seed's run (repeat for several; default: train.seeds)."
    ),
    resume: bool = typer.Option(False, "--resume", help="Continue each run folder's own run from its last checkpoint."),
    overwrite: bool = typer.Option(
        False, "--overwrite", help="Start afresh in run folders that hold another run: first remove that run's files."
    ),
    device: str = typer.Option("auto", "--device", help="Torch device; auto uses CUDA when present."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar (runs one at a time)."),
    timings: Path = timings_option(),
    recordings: Path = recordings_option(),
) -> None:
    """Distil every state model of the train stage into a frames model, into OUT/<model>/seed-<seed>/.

    Each student is a HerdDQN on the paper's four stacked 84 x 84 frames, fitted to its
    teacher's Q-values on its own states (policy distillation, DAgger-style); distill.train
    holds its hyper-parameters, every other key is section train's. Ctrl-C (SIGINT) or SIGTERM
    stops every run with a checkpoint, model.zip and train.json (exit 130 / 143).
    """
    settings = read_params(params)
    stop = StopSignals()
    student = student_params(settings.raw, teachers, settings.source)
    models = list(model_names or distill_params_from(settings.raw, settings.source).models)
    if not models:
        check_folder_writable(out, "--out")
        write_summaries(out, [])
        typer.echo(f"nothing to distil (distill.models is [], and no --model): empty summaries in {out}")
        return
    try:
        finished = train_runs(
            student, out, scenarios=scenarios, fields=fields, models=models, seeds=seeds or None,
            resume=resume, overwrite=overwrite, device=device, progress=progress, source=settings.source,
            stop=stop, report=typer.echo, timings=timings, recordings=recordings,
        )  # fmt: skip
    except KeyboardInterrupt:
        typer.echo(f"interrupted: stopped without saving; what {out} holds is whole", err=True)
        raise typer.Exit(128 + 2) from None
    if stop.requested:
        typer.echo(describe_stop(stop, finished, out), err=True)
        raise typer.Exit(stop.exit_code)
