"""``herdflow rollout``: K episodes of one method on one scenario, as one batch (DESIGN §10).

Thin over :mod:`herdflow.evaluate.runner`: reads the params sections (``sim``,
``behaviour``, ``shepherds``, ``field``), checks every option before anything runs, shows
a progress bar on stderr, prints a short table and writes the JSON of DESIGN §10 (to a
temporary file renamed into place, so a failed run writes nothing). ``--record OUT.rrd``
writes the whole batch as one Rerun recording (:mod:`herdflow.record`; sampling and
drawing from params.yaml ``record``), also atomically.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import typer

from herdflow.atomic import atomic_file
from herdflow.errors import HerdflowError

# Below this many episode-steps a run is over before a progress bar would help.
PROGRESS_MIN_EPISODE_STEPS = 100_000


def load_run_settings(params_path: Path | None):
    """(SimParams, Coefficients, ShepherdsParams, field section) from the params file.

    With no ``--params`` a ``params.yaml`` in the working directory is used when present,
    else the built-in defaults (which match the shipped params.yaml).
    """
    from herdflow.params import dataclass_from_section, load_params
    from herdflow.shepherds.params import ShepherdsParams
    from herdflow.sim import Coefficients, SimParams

    if params_path is None:
        default = Path("params.yaml")
        if not default.exists():
            return SimParams(), Coefficients(), ShepherdsParams(), {}
        params_path = default
    params = load_params(params_path)
    source = params_path.name
    sim_params = SimParams.from_dict(params.get("sim") or {}, source, "sim")
    coefficients = dataclass_from_section(Coefficients, params.get("behaviour") or {}, source, "behaviour")
    shepherds = ShepherdsParams.from_dict(params.get("shepherds"), source, "shepherds")
    field_section = params.get("field") or {}
    return sim_params, coefficients, shepherds, (field_section, source)


def field_params_for(field_settings, model: Path | None):
    """The field of ``--method field-flow``: the optimiser's field.json, else params.yaml's."""
    from herdflow.field.potential import FieldParams, load_field_params

    base = FieldParams()
    if field_settings:
        section, source = field_settings
        if isinstance(section, dict) and section.get("potential") is not None:
            base = FieldParams.from_dict(section["potential"], source, "field.potential")
    return load_field_params(model, base) if model is not None else base


def build_controller(method: str, shepherd_params, field_settings, model: Path | None = None,
                     field: Path | None = None, env_params=None):
    """The controller of ``method`` as ``rollout`` builds it (shared with ``herdflow evaluate``).

    :param shepherd_params: the ``shepherds`` section (:class:`ShepherdsParams`)
    :param field_settings: the field settings from :func:`load_run_settings`
    :param model: dqn: the trained model; field-flow: the optimiser's field.json (or None)
    :param field: dqn: the field.json of its field line (None: params.yaml ``field.potential``,
        as the env without ``field=``)
    :param env_params: dqn: the ``env`` section (:class:`~herdflow.env.EnvParams`; None: defaults)
    """
    from herdflow.shepherds import make_shepherd

    options = {}
    if method == "field-flow":
        options["field_params"] = field_params_for(field_settings, model)
    elif method == "dqn" and model is not None:
        options.update(model=model, field_params=field_params_for(field_settings, field), env_params=env_params)
    return make_shepherd(method, shepherd_params, **options)


def check_recording_path(path: Path, option: str) -> None:
    """Fail early (one line, before any episode runs) on a ``.rrd`` path that cannot be written."""
    if path.suffix != ".rrd":
        raise HerdflowError(f"{option}: {path}: a recording's name must end in .rrd")
    if path.is_dir():
        raise HerdflowError(f"{option}: {path} is a directory")
    # The nearest existing ancestor must be a writable directory (the rest is created).
    parent = path.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise HerdflowError(f"{option}: {path}: {parent} is not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise HerdflowError(f"{option}: {path}: {parent} is not writable")


def load_record_params(params_path: Path | None):
    """The ``record`` section (:class:`~herdflow.record.RecordParams`), defaults without a params file."""
    from herdflow.params import load_params
    from herdflow.record import RecordParams

    if params_path is None:
        params_path = Path("params.yaml")
        if not params_path.exists():
            return RecordParams()
    return RecordParams.from_dict(load_params(params_path).get("record") or {}, params_path.name)


def recording_field(shepherd, scenario):
    """The potential field drawn under a recording: the one field-flow steered by, else None.

    The rule shepherds use no field, so their recordings show the map alone.
    """
    if getattr(shepherd, "name", None) != "field-flow":
        return None
    from herdflow.field.potential import PotentialField

    # FieldFlow keeps the field it built at reset per map; reuse it rather than rebuild.
    built = getattr(shepherd, "_fields", {}).get(scenario)
    return built if built is not None else PotentialField.build(scenario, shepherd.field_params)


def write_recording_file(path: Path, scenario, traces, field, record_params, option: str = "--record",
                         episode_scenarios=None) -> None:
    """Write a recording; an OS failure (disk full, permissions) becomes a one-line error.

    :param episode_scenarios: one map per trace when the episodes ran on maps of their own
    """
    from herdflow.record import write_recording

    try:
        write_recording(path, scenario, traces, field=field, params=record_params,
                        episode_scenarios=episode_scenarios)
    except OSError as exc:
        raise HerdflowError(f"{option}: {path}: {exc.strerror or exc}") from exc


def _write_json_atomically(path: Path, document: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(path, "w", encoding="utf-8") as stream:
        stream.write(json.dumps(document, indent=2) + "\n")


def _fmt(mean, std, digits: int) -> str:
    if mean is None:
        return "-"
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


def _fmt_all(mean, digits: int) -> str:
    """A mean over every episode (the flock statistics have no std in the summary)."""
    if mean is None:
        return "-"
    return f"{mean:.{digits}f}  (all runs)"


def format_table(result, n_sheep: int, seed: int) -> str:
    """The short terminal summary of a rollout."""
    s = result.summary
    lo, hi = s.success_ci95
    rows = [
        ("success rate", f"{s.success_rate:.2f}  [{lo:.2f}, {hi:.2f}] (95 % Wilson)  {s.successes}/{s.episodes}"),
        ("completion steps", _fmt(s.mean_completion_steps, s.std_completion_steps, 0)),
        ("path length (m)", _fmt(s.mean_path_length_m, s.std_path_length_m, 1)),
        ("max radius (m)", _fmt(s.mean_max_radius_m, s.std_max_radius_m, 2)),
        ("energy (m/s)", _fmt(s.mean_energy_per_s, s.std_energy_per_s, 2)),
        ("flock speed (m/s)", _fmt_all(s.mean_flock_speed_mps, 3)),
        ("flock radius (m)", _fmt_all(s.mean_flock_radius_m, 2)),
        ("shepherd-nearest sheep (m)", _fmt_all(s.mean_shepherd_nearest_sheep_m, 2)),
        ("wall time (s)", f"{result.wall_seconds:.1f}"),
    ]
    head = (f"{result.scenario} · {result.method} · {s.episodes} episodes · {n_sheep} sheep · "
            f"seeds {seed}..{seed + s.episodes - 1}  (means ± std over successes)")
    width = max(len(name) for name, _ in rows)
    return "\n".join([head] + [f"  {name:<{width}}  {value}" for name, value in rows])


def rollout(
    scenario_file: Path = typer.Argument(..., metavar="SCENARIO", help="Scenario YAML file."),
    method: str = typer.Option(..., "--method",
                               help="strombom, simple-rule, complex-rule, field-flow or dqn."),
    model: Path = typer.Option(None, "--model",
                               help="dqn: the trained model; field-flow: the optimiser's field.json "
                                    "(default: params.yaml field.potential)."),
    sheep: int = typer.Option(7, "--sheep", help="Sheep per episode."),
    episodes: int = typer.Option(10, "--episodes", help="Episodes K, run as one batch."),
    seed: int = typer.Option(0, "--seed", help="Seed S; episode k uses seed S + k."),
    max_steps: int = typer.Option(None, "--max-steps", help="Episode limit in simulation steps "
                                                            "(default: the scenario's)."),
    record: Path = typer.Option(None, "--record", help="Write a Rerun recording (.rrd)."),
    json_out: Path = typer.Option(None, "--json", help="Write the results as JSON (DESIGN §10)."),
    field: Path = typer.Option(None, "--field", help="dqn: field.json of the observation's field line "
                                                     "(default: params.yaml field.potential)."),
    params: Path = typer.Option(None, "--params", help="Parameters file (default: ./params.yaml if present)."),
) -> None:
    """Run K episodes of METHOD on SCENARIO and report success rate and control quality."""
    from herdflow.evaluate.runner import rollout_json, run_rollout
    from herdflow.scenario import load_scenario
    from herdflow.shepherds import METHODS

    # Every check before any work, so a bad option costs nothing and writes nothing.
    if method not in METHODS:
        raise HerdflowError(f"--method: unknown method {method!r} (choose from: {', '.join(METHODS)})")
    if record is not None:
        check_recording_path(record, "--record")
    if model is not None and method not in ("dqn", "field-flow"):
        raise HerdflowError(f"--model is only used by --method dqn or field-flow, not {method}")
    if field is not None and method != "dqn":
        raise HerdflowError(f"--field is only used by --method dqn (field-flow takes its field.json as --model), "
                            f"not {method}")
    if sheep < 1:
        raise HerdflowError(f"--sheep must be at least 1, got {sheep}")
    if episodes < 1:
        raise HerdflowError(f"--episodes must be at least 1, got {episodes}")
    if max_steps is not None and max_steps < 1:
        raise HerdflowError(f"--max-steps must be at least 1, got {max_steps}")
    if json_out is not None and json_out.exists() and json_out.is_dir():
        raise HerdflowError(f"--json: {json_out} is a directory")
    sim_params, coefficients, shepherd_params, field_settings = load_run_settings(params)
    record_params = load_record_params(params) if record is not None else None
    scenario = load_scenario(scenario_file)
    env_params = None
    if method == "dqn":
        from herdflow.shepherds.learned import env_params_for

        env_params = env_params_for(params)
    shepherd = build_controller(method, shepherd_params, field_settings, model, field, env_params)

    limit = max_steps or scenario.max_steps or sim_params.default_max_steps
    show_progress = episodes * limit >= PROGRESS_MIN_EPISODE_STEPS and sys.stderr.isatty()
    with typer.progressbar(length=limit, label=f"{method} x{episodes}", file=sys.stderr,
                           hidden=not show_progress) as bar:
        last = [0]

        def progress(done: int, total: int) -> None:
            bar.update(done - last[0])
            last[0] = done

        result = run_rollout(scenario, shepherd, episodes=episodes, seed=seed, n_sheep=sheep,
                             coefficients=coefficients, max_steps=max_steps, sim_params=sim_params,
                             control_interval=shepherd_params.control_interval, progress=progress,
                             record_every=record_params.every if record_params else 0)
    typer.echo(format_table(result, sheep, seed))
    if json_out is not None:
        _write_json_atomically(json_out, rollout_json(result))
    if record is not None:
        write_recording_file(record, scenario, result.traces, recording_field(shepherd, scenario), record_params)
        typer.echo(f"recording ({episodes} episodes) -> {record}")
