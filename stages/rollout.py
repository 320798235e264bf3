"""``herdflow rollout``: K episodes of one method on one scenario, its summary on the terminal.

Every option is checked before any episode runs, so a bad option costs nothing and writes
nothing; the episodes run as one batch (:func:`herdflow.evaluate.runner.run_rollout`), the
summary is :func:`herdflow.evaluate.summary.rollout_table`, and ``--json`` and ``--record``
write the results and a Rerun recording.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import typer

from herdflow.atomic import check_writable, write_json
from herdflow.errors import HerdflowError, ModelError
from herdflow.evaluate.summary import rollout_table
from herdflow.params import read_params
from herdflow.record.output import check_recording_path, recording_field, write_recording_file
from herdflow.scenario import load_scenario
from herdflow.words import counted

# Below this many episode-steps a run is over before a progress bar would help.
PROGRESS_MIN_EPISODE_STEPS = 100_000


def _check_options(
    method: str, methods, learned, record, model, field, sheep, episodes, seed, max_steps, json_out
) -> None:
    """Refuse a bad option, in the order of the command line, before any work.

    :param methods: the methods there are
    :param learned: the learned ones among them (a model each)
    """
    if method not in methods:
        raise HerdflowError(f"--method: unknown method {method!r} (choose from: {', '.join(methods)})")
    if record is not None:
        check_recording_path(record, "--record")
    if model is not None and method not in (*learned, "field-flow"):
        raise HerdflowError(f"--model is only used by --method dqn, dqn-frames or field-flow, not {method}")
    if field is not None and method not in learned:
        raise HerdflowError(
            f"--field is only used by --method dqn or dqn-frames (field-flow takes its field.json as --model), "
            f"not {method}"
        )
    if sheep < 1:
        raise HerdflowError(f"--sheep must be at least 1, got {sheep}")
    if episodes < 1:
        raise HerdflowError(f"--episodes must be at least 1, got {episodes}")
    if seed < 0:
        raise HerdflowError(f"--seed must be >= 0, got {seed}")
    if max_steps is not None and max_steps < 1:
        raise HerdflowError(f"--max-steps must be at least 1, got {max_steps}")
    if json_out is not None:
        check_writable(json_out, "--json")


@contextmanager
def _progress_bar(method: str, episodes: int, limit: int) -> Iterator[Callable[[int, int], None]]:
    """A progress bar on stderr, shown for a long batch on a terminal; yields the batch's
    progress callback ``(steps done, steps in all)``."""
    show_progress = episodes * limit >= PROGRESS_MIN_EPISODE_STEPS and sys.stderr.isatty()
    with typer.progressbar(
        length=limit, label=f"{method} x{episodes}", file=sys.stderr, hidden=not show_progress
    ) as bar:
        last = [0]

        def progress(done: int, total: int) -> None:
            bar.update(done - last[0])
            last[0] = done

        yield progress


def rollout(
    scenario_file: Path = typer.Argument(..., metavar="SCENARIO", help="Scenario YAML file."),
    method: str = typer.Option(..., "--method", help="strombom, simple-rule, complex-rule, field-flow or dqn."),
    model: Path = typer.Option(
        None,
        "--model",
        help="dqn: the trained model.zip (JSON settings and torch tensors: loading reads them, never runs code "
        "from the file); field-flow: the optimiser's field.json (default: params.yaml field.potential).",
    ),
    sheep: int = typer.Option(7, "--sheep", help="Sheep per episode."),
    episodes: int = typer.Option(10, "--episodes", help="Episodes K, run as one batch."),
    seed: int = typer.Option(0, "--seed", help="Seed S >= 0; episode k uses seed S + k."),
    max_steps: int = typer.Option(
        None, "--max-steps", help="Episode limit in simulation steps (default: the scenario's)."
    ),
    record: Path = typer.Option(None, "--record", help="Write a Rerun recording (.rrd)."),
    json_out: Path = typer.Option(None, "--json", help="Write the results as JSON (docs/method.md, *Metrics*)."),
    field: Path = typer.Option(
        None, "--field", help="dqn: field.json of the observation's field line (default: params.yaml field.potential)."
    ),
    params: Path = typer.Option(None, "--params", help="Parameters file (default: ./params.yaml if present)."),
) -> None:
    """Run K episodes of METHOD on SCENARIO and report success rate and control quality."""
    from herdflow.evaluate.controllers import controller_for
    from herdflow.evaluate.runner import rollout_json, run_rollout
    from herdflow.shepherds import LEARNED_METHODS, METHODS, field_params_for

    _check_options(method, METHODS, LEARNED_METHODS, record, model, field, sheep, episodes, seed, max_steps, json_out)
    settings = read_params(params)
    sim_params, coefficients, shepherd_params = settings.sim, settings.behaviour, settings.shepherds
    record_params = settings.record if record is not None else None
    scenario = load_scenario(scenario_file, herdable=True, body_radius=sim_params.body_radius)
    env_params = settings.env if method in LEARNED_METHODS else None
    if field is not None:  # read here first, so that a bad file is named --field (controller_for reads it again)
        try:
            field_params_for(settings.field_potential, field)
        except HerdflowError as exc:
            raise HerdflowError(f"--field: {exc}") from None
    try:
        shepherd = controller_for(method, settings, model, field, env_params)
    except HerdflowError as exc:
        # The model file, a model that does not fit params env, or no --model at all; any
        # other error (params) names its own source.
        if isinstance(exc, ModelError) or (method in LEARNED_METHODS and model is None):
            raise HerdflowError(f"--model: {exc}") from None
        raise

    limit = max_steps or scenario.max_steps or sim_params.default_max_steps
    with _progress_bar(method, episodes, limit) as progress:
        result = run_rollout(
            scenario,
            shepherd,
            episodes=episodes,
            seed=seed,
            n_sheep=sheep,
            coefficients=coefficients,
            max_steps=max_steps,
            sim_params=sim_params,
            control_interval=shepherd_params.control_interval,
            progress=progress,
            record_every=record_params.every if record_params else 0,
        )
    typer.echo(rollout_table(result, sheep, seed))
    if json_out is not None:
        write_json(json_out, rollout_json(result), "--json")
    if record is not None:
        write_recording_file(
            record, scenario, result.traces, recording_field(shepherd, scenario), record_params, "--record"
        )
        typer.echo(f"recording ({counted(episodes, 'episode')}) -> {record}")
