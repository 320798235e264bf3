"""``herdflow train``: HerdDQN on the perturbed three-layer family (DESIGN §10, issue 6).

Thin over :func:`herdflow.rl.train.train`: reads the params file, checks the options and
writes the run directory (model, checkpoints, SB3 logs, learning curve, summary, and
the evaluations' recordings unless ``record.train`` is false).
"""

from __future__ import annotations

from pathlib import Path

import typer


def train(
    params: Path = typer.Option(Path("params.yaml"), "--params", help="The params file (section train, env, ...)."),
    timesteps: int = typer.Option(None, "--timesteps", help="Agent steps of training (default: train.timesteps)."),
    out: Path = typer.Option(Path("data/models/dqn"), "--out", help="Run directory."),
    field: Path = typer.Option(None, "--field", help="field.json of the three-layer map (stage field)."),
    resume: bool = typer.Option(False, "--resume", help="Continue from the last checkpoint in OUT/checkpoints."),
    device: str = typer.Option("auto", "--device", help="Torch device; auto uses CUDA when present."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
) -> None:
    """Train the DQN shepherd and write OUT/model.zip, checkpoints, logs and the learning curve."""
    from herdflow.params import load_params
    from herdflow.record import RecordParams
    from herdflow.rl.train import train as run

    raw = load_params(params)
    record = RecordParams.from_dict(raw.get("record") or {}, params.name)
    model = run(raw, out, timesteps=timesteps, field=field, resume=resume, device=device, progress=progress,
                source=params.name, record=record if record.train else None)
    typer.echo(f"trained {model.num_timesteps} agent steps on {model.device}: {out / 'model.zip'}")
