"""``herdflow bench``: the performance figures the issues ask for."""

from __future__ import annotations

import json
from pathlib import Path

import typer


def bench(
    json_out: Path = typer.Option(None, "--json", help="Also write the figures to this JSON file."),
    only: list[str] = typer.Option(None, "--only", help="Run only these lists (sim, field, rollout, env, train, learned)."),
    seconds: float = typer.Option(1.0, help="Approximate measuring time per row, seconds."),
) -> None:
    """Measure throughput and print it as tables (and JSON with --json)."""
    from herdflow.bench import run_benchmarks, format_tables

    results = run_benchmarks(only=only or None, seconds=seconds)
    typer.echo(format_tables(results))
    if json_out is not None:
        json_out.parent.mkdir(parents=True, exist_ok=True)
        json_out.write_text(json.dumps(results, indent=2) + "\n")
