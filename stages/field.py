"""Stage ``field`` (``herdflow field optimize``), and ``herdflow field show`` to draw any field.

The library (:mod:`herdflow.field`) knows nothing of files; this module reads the params
sections (``field.potential``, ``field.optimize``, ``sim``, ``behaviour``), checks the output
before the search starts (only a folder this stage wrote is replaced), writes the stage's
outputs into a temporary folder and renames it into place, so a failed run leaves nothing
half-written.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import replace
from pathlib import Path

import typer

from herdflow.atomic import atomic_dir, check_output_dir, check_writable, output_errors
from herdflow.engine import session
from herdflow.errors import HerdflowError
from herdflow.params import read_params
from herdflow.scenario import load_scenario
from herdflow.timings import check_timings, write_timings
from herdflow.words import counted
from stages.apps import plain_app
from stages.timings import timings_option

field_app = plain_app("Potential-field surrogate: optimise its parameters, draw it.", no_args_is_help=True)

# File names inside the optimiser's output folder (the stage's public layout).
FIELD_JSON = "field.json"
SWEEP_CSV = "sweep.csv"
SWEEP_BETA_CSV = "sweep_beta.csv"  # step 1 only, for `dvc plots` (x = beta)
SWEEP_REPULSION_CSV = "sweep_repulsion.csv"  # step 2 only, for `dvc plots` (x = gamma)
FIELD_NPZ = "field.npz"
FIELD_PNG = "field.png"
# The command recorded as the output folder's writer: only it replaces the folder again.
WRITER = "herdflow field optimize"


def _write_csv(path: Path, rows: list[dict], columns) -> None:
    with path.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(columns))
        writer.writeheader()
        for row in rows:
            writer.writerow({k: ("" if isinstance(v, float) and math.isnan(v) else v) for k, v in row.items()})


@field_app.command("optimize")
def optimize(
    scenario_file: Path = typer.Argument(..., metavar="SCENARIO", help="Scenario YAML file."),
    out: Path = typer.Option(
        ...,
        "--out",
        help="Folder to write: created, or replaced as a whole if empty or written by `field optimize` before; "
        "any other existing file or folder is refused.",
    ),
    runs: int = typer.Option(None, "--runs", help="Episodes per tried value (default: params field.optimize.runs)."),
    workers: int = typer.Option(None, "--workers", help="Processes (default: params field.optimize.workers)."),
    params: Path = typer.Option(Path("params.yaml"), "--params", help="Parameters file."),
    quiet: bool = typer.Option(False, "--quiet", help="No per-value progress lines."),
    timings: Path = timings_option(),
) -> None:
    """Search (1, β*, γ*, δ*) for SCENARIO with the paper's two steps.

    Writes OUT/field.json, OUT/sweep.csv (plus the per-step sweep_beta.csv and
    sweep_repulsion.csv for `dvc plots`), OUT/field.npz and OUT/field.png; the search's
    seconds go to TIMINGS/field/<OUT's name>.json.
    """
    from herdflow.field.draw import save_field_png
    from herdflow.field.optimize import SWEEP_COLUMNS, optimize_field

    settings_file = read_params(params)
    base, settings = settings_file.field_potential, settings_file.field_optimize
    sim_params, coefficients = settings_file.sim, settings_file.behaviour
    scenario = load_scenario(scenario_file, herdable=True, body_radius=sim_params.body_radius)
    overrides = {k: v for k, v in (("runs", runs), ("workers", workers)) if v is not None}
    if overrides:
        try:
            settings = replace(settings, **overrides)
        except HerdflowError as exc:
            raise HerdflowError(f"--runs/--workers: {str(exc).removeprefix('optimiser: ')}") from None

    def progress(row, index, total) -> None:
        if not quiet:
            typer.echo(
                f"[{index:3d}/{total}] step {row.step} beta={row.beta:g} gamma={row.gamma:g} "
                f"delta={row.delta:g}: success {row.success_rate:.2f}, objective {row.objective:.4f}"
                f"{' (same field, reused)' if row.reused else ''}",
                err=True,
            )

    check_output_dir(out, "--out", WRITER, inputs=[scenario_file, params])  # before the search, not after
    timings_file = timings / "field" / f"{out.name}.json" if timings is not None else None
    check_timings(timings_file)
    with session(settings_file.engine) as cluster:
        result = optimize_field(scenario, settings, base, sim_params, coefficients, progress=progress, cluster=cluster)

    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_dir(out, writer=WRITER) as tmp:
        (tmp / FIELD_JSON).write_text(json.dumps(result.to_json(scenario.name), indent=2) + "\n", encoding="utf-8")
        rows = [r.as_dict() for r in result.rows]
        _write_csv(tmp / SWEEP_CSV, rows, SWEEP_COLUMNS)
        _write_csv(tmp / SWEEP_BETA_CSV, [r for r in rows if r["step"] == 1], SWEEP_COLUMNS)
        _write_csv(tmp / SWEEP_REPULSION_CSV, [r for r in rows if r["step"] == 2], SWEEP_COLUMNS)
        result.field.save(tmp / FIELD_NPZ)
        save_field_png(result.field, scenario, tmp / FIELD_PNG)
    if timings_file is not None:
        write_timings(
            timings_file,
            {"scenario": scenario.name, "values_tried": len(result.rows), "seconds": round(result.seconds, 3)},
        )
    b = result.best
    typer.echo(
        f"{scenario.name}: alpha={b.alpha:g} beta={b.beta:g} gamma={b.gamma:g} delta={b.delta:g} "
        f"success {result.best_row.success_rate:.2f} objective {result.best_row.objective:.4f} "
        f"({counted(len(result.rows), 'value')} x {counted(settings.runs, 'run')} in {result.seconds:.1f} s) -> {out}"
    )


@field_app.command("show")
def show(
    scenario_file: Path = typer.Argument(..., metavar="SCENARIO", help="Scenario YAML file."),
    out: Path = typer.Option(..., "--out", help="PNG to write."),
    alpha: float = typer.Option(None, "--alpha", help="α (default: params field.potential)."),
    beta: float = typer.Option(None, "--beta", help="β in [0, 1]."),
    gamma: float = typer.Option(None, "--gamma", help="γ >= 0."),
    delta: float = typer.Option(None, "--delta", help="δ in [0, 1]."),
    field_json: Path = typer.Option(None, "--field", help="Take α, β, γ, δ from an optimiser's field.json."),
    params: Path = typer.Option(Path("params.yaml"), "--params", help="Parameters file."),
) -> None:
    """Draw the potential field of SCENARIO for one parameter set to a PNG."""
    from herdflow.field.draw import save_field_png
    from herdflow.field.potential import PotentialField, load_field_params

    check_writable(out, "--out")
    scenario = load_scenario(scenario_file)
    base = read_params(params).field_potential
    if field_json is not None:
        base = load_field_params(field_json, base)
    values = {k: v for k, v in (("alpha", alpha), ("beta", beta), ("gamma", gamma), ("delta", delta)) if v is not None}
    try:
        field_params = base.with_values(**values)
    except HerdflowError as exc:
        raise HerdflowError(f"--alpha/--beta/--gamma/--delta: {str(exc).removeprefix('field parameters: ')}") from None
    field = PotentialField.build(scenario, field_params)
    with output_errors(out, "--out"):
        out.parent.mkdir(parents=True, exist_ok=True)
        save_field_png(field, scenario, out)
    typer.echo(f"wrote {out} ({field!r})")
