"""Stage ``train`` (``herdflow train``): HerdDQN, one run per model and seed (docs/method.md).

``herdflow train`` trains every model of ``train.models`` once per seed of ``train.seeds``
(:mod:`herdflow.training.fanout`: each run in ``OUT/<model>/seed-<seed>/``, ``train.workers``
side by side); one run is :func:`herdflow.training.run.train`, whose docstring lists a run
folder's files.
"""

from __future__ import annotations

from pathlib import Path

import typer

from herdflow.params import read_params
from herdflow.rl.runs import StopSignals
from herdflow.training.fanout import describe_stop, train_runs
from stages.recordings import recordings_option
from stages.timings import timings_option


def train_command(
    params: Path = typer.Option(Path("params.yaml"), "--params", help="The params file (section train, env, ...)."),
    timesteps: int = typer.Option(None, "--timesteps", help="Agent steps of every run (default: train.timesteps)."),
    scenarios: Path = typer.Option(
        Path("data/scenarios"), "--scenarios", help="The scenarios stage's folder (<map>.yaml of the fixed maps)."
    ),
    fields: Path = typer.Option(
        Path("data/fields"), "--fields", help="The field stage's folder (<map>/field.json, one per map)."
    ),
    out: Path = typer.Option(
        Path("data/models"),
        "--out",
        help="Models folder: each run in OUT/<model>/seed-<seed>/ (new or empty, or --overwrite), "
        "every run's summary in OUT/train.json, their learning curves in OUT/learning_curves.csv.",
    ),
    model_names: list[str] = typer.Option(
        None,
        "--model",
        metavar="NAME",
        help="Train this model of train.models (repeat for several; default: every model).",
    ),
    seeds: list[int] = typer.Option(
        None,
        "--seed",
        metavar="SEED",
        help="Train this seed (repeat for several; default: train.seeds), one run per model.",
    ),
    resume: bool = typer.Option(
        False,
        "--resume",
        help="Continue each run folder's own run (its run.json) from its last checkpoint; logs are appended. A "
        "checkpoint is a zip of JSON settings and torch tensors: loading it never runs code from the file.",
    ),
    overwrite: bool = typer.Option(
        False,
        "--overwrite",
        help="Start afresh in run folders that hold another run: first remove that run's files (only those).",
    ),
    device: str = typer.Option("auto", "--device", help="Torch device; auto uses CUDA when present."),
    progress: bool = typer.Option(
        True, "--progress/--no-progress", help="Show a progress bar (when the runs go one at a time)."
    ),
    timings: Path = timings_option(),
    recordings: Path = recordings_option(),
) -> None:
    """Train the DQN shepherd: every model of train.models, once per seed, into OUT/<model>/seed-<seed>/.

    The models: predefined (the lattice and pachinko goal maps, each with its own field,
    alignment drawn in its ranges) and perturbed (a new perturbed three-layer map per episode,
    coefficients from env.randomization). Each run writes model.zip, checkpoints, logs and its
    learning curve; train.workers runs go side by side, one process each, each the run it
    would be alone. A fresh run needs a new or empty folder (or --overwrite); --resume
    continues each folder's own run. Ctrl-C (SIGINT) or SIGTERM stops every run with a
    checkpoint, model.zip and train.json (exit 130 / 143).
    """
    settings = read_params(params)
    stop = StopSignals()
    try:
        finished = train_runs(
            settings.raw, out, scenarios=scenarios, fields=fields, models=model_names or None, seeds=seeds or None,
            timesteps=timesteps, resume=resume, overwrite=overwrite, device=device, progress=progress,
            source=settings.source, stop=stop, report=typer.echo, timings=timings, recordings=recordings,
        )  # fmt: skip
    except KeyboardInterrupt:
        # Before training began (nothing of the run written yet), or a second Ctrl-C during
        # the save (every file is whole: the last checkpoint, or the one before it).
        typer.echo(f"interrupted: stopped without saving; what {out} holds is whole", err=True)
        raise typer.Exit(128 + 2) from None
    if stop.requested:
        typer.echo(describe_stop(stop, finished, out), err=True)
        raise typer.Exit(stop.exit_code)
