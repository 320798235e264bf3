"""``herdflow bench``: the performance figures the issues ask for."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from herdflow.atomic import atomic_file


def bench(
    json_out: Path = typer.Option(None, "--json", help="Also write the figures to this JSON file."),
    only: list[str] = typer.Option(None, "--only", help="Run only these lists (sim, field, rollout, env, train, learned)."),
    seconds: float = typer.Option(1.0, help="Approximate measuring time per row, seconds."),
    authors: Path = typer.Option(None, "--authors", help="YAML of the authors' C++ env-steps/s per map "
                                 "(e.g. docs/authors-cpp.yaml): the rollout rows show our ratio to it."),
) -> None:
    """Measure throughput and print it as tables (and JSON with --json)."""
    from herdflow.bench import format_tables, run_benchmarks, with_authors_figures

    reference = _authors_figures(authors) if authors is not None else None
    results = run_benchmarks(only=only or None, seconds=seconds)
    if reference:
        results = with_authors_figures(results, reference)
    typer.echo(format_tables(results))
    if json_out is not None:
        json_out.parent.mkdir(parents=True, exist_ok=True)
        with atomic_file(json_out, "w", encoding="utf-8") as stream:
            stream.write(json.dumps(results, indent=2) + "\n")


def _authors_figures(path: Path) -> dict[str, float]:
    """The ``env_steps_per_s`` of each map in the authors' figures file."""
    import yaml

    from herdflow.errors import ParamsError

    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as error:
        raise ParamsError(str(path), "file", f"cannot read: {error}") from error
    maps = data.get("maps") if isinstance(data, dict) else None
    if not isinstance(maps, dict):
        raise ParamsError(str(path), "maps", "expected a mapping of map name to figures")
    out = {}
    for name, figures in maps.items():
        rate = figures.get("env_steps_per_s") if isinstance(figures, dict) else None
        if isinstance(rate, bool) or not isinstance(rate, (int, float)) or rate <= 0:
            raise ParamsError(str(path), f"maps.{name}.env_steps_per_s", f"expected a positive number, got {rate!r}")
        out[str(name)] = float(rate)
    return out
