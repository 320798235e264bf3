"""The ``herdflow`` command line: one Typer app, thin over the stages and the library.

The pipeline's stages have their own modules in this package (``stages/scenarios.py``,
``field.py``, ``train.py``, ``evaluate.py``, ``report.py``), each with its command; this
module assembles them and ``rollout`` (``stages/rollout.py``), adds the user's small tools
(``view``, ``env show``, ``scenario check|show``, ``bench``) and turns the library's typed
errors into one ``error: FILE: FIELD: message`` line, exit 2.

Every command line imports this module, so it imports only what the command line itself
needs: torch, Stable-Baselines3, matplotlib, rerun and the simulator's numba kernels load
inside the commands that use them, and ``train`` (whose module subclasses SB3's callbacks)
is registered as a :class:`LazyCommand`.
"""

from __future__ import annotations

import sys
from importlib import import_module
from pathlib import Path
from typing import Any

import click
import typer
from typer.core import TyperGroup

from herdflow.atomic import check_writable, output_errors, write_json
from herdflow.errors import HerdflowError
from herdflow.record import viewer
from herdflow.record.viewer import DEFAULT_WINDOW_SIZE
from herdflow.scenario import load_scenario
from stages.apps import plain_app


class LazyCommand(click.Command):
    """A command (or a group of them) whose module is imported only when it runs (or shows its own help).

    The command list of ``herdflow --help`` shows :attr:`help`, given here, so listing the
    commands imports nothing.

    :param name: the command's name
    :param target: ``"module:name"``: a Typer command function, or a Typer app (a group)
    :param summary: the one line of ``herdflow --help`` (the function's docstring's first line)
    """

    def __init__(self, name: str, target: str, summary: str) -> None:
        super().__init__(name, help=summary, short_help=summary)
        self.target = target
        self._loaded: click.Command | None = None

    def load(self) -> click.Command:
        """The real command: the target function as Typer builds it."""
        if self._loaded is None:
            module, name = self.target.split(":")
            target = getattr(import_module(module), name)
            if isinstance(target, typer.Typer):  # a group of commands (``field optimize``, ``field show``)
                self._loaded = typer.main.get_group(target)
            else:
                single = plain_app()
                single.command(self.name)(target)
                self._loaded = typer.main.get_command(single)
        return self._loaded

    def make_context(self, info_name: str | None, args: list[str], parent: click.Context | None = None, **extra: Any):
        # The group runs ``ctx.command.invoke(ctx)`` on the context made here: the real command's.
        return self.load().make_context(info_name, args, parent=parent, **extra)


# name -> (module:function, the line of `herdflow --help`)
LAZY_COMMANDS = {
    "scenarios": ("stages.scenarios:scenarios_app", "Generate the scenario set (the DVC stage `scenarios`)."),
    "field": ("stages.field:field_app", "Potential-field surrogate: optimise its parameters, draw it."),
    "rollout": (
        "stages.rollout:rollout",
        "Run K episodes of METHOD on SCENARIO and report success rate and control quality.",
    ),
    "evaluate": ("stages.evaluate:evaluate", "Run the paper's experiments (its Sec. V) and write metrics per cell."),
    "report": ("stages.report:report", "Draw the paper's Figs. 5–10 and write report.md beside them."),
    "train": (
        "stages.train:train_command",
        "Train the DQN shepherd: every model of train.models, once per seed, into OUT/<model>/seed-<seed>/.",
    ),
    "distill": (
        "stages.distill:distill_command",
        "Distil every state model of the train stage into a frames model, into OUT/<model>/seed-<seed>/.",
    ),
}


class HerdflowGroup(TyperGroup):
    """The app's group: Typer's, plus :data:`LAZY_COMMANDS` after the others."""

    def __init__(self, **attrs: Any) -> None:
        super().__init__(**attrs)
        for name, (target, summary) in LAZY_COMMANDS.items():
            self.add_command(LazyCommand(name, target, summary))


app = plain_app(
    "Learning to herd amongst obstacles from an optimized surrogate: the pipeline's commands.",
    name="herdflow",
    cls=HerdflowGroup,
    no_args_is_help=True,
)

scenario_app = plain_app("Check or draw one scenario file.", no_args_is_help=True)


@scenario_app.command("check")
def check(file: Path = typer.Argument(..., help="Scenario YAML file.")) -> None:
    """Validate FILE and check it can be herded; print a one-line summary, or one error line and exit 2."""
    typer.echo(f"ok: {file}: {load_scenario(file, herdable=True).summary()}")


@scenario_app.command("show")
def show_scenario(
    file: Path = typer.Argument(..., help="Scenario YAML file."),
    out: Path = typer.Option(..., "--out", help="PNG to write."),
) -> None:
    """Draw FILE (walls, obstacles, start and goal discs, shepherd start) to a PNG."""
    from herdflow.scenario.draw import save_scenario_png

    check_writable(out, "--out")
    scenario = load_scenario(file)
    with output_errors(out, "--out"):
        out.parent.mkdir(parents=True, exist_ok=True)
        save_scenario_png(scenario, out)
    typer.echo(f"wrote {out}")


env_app = plain_app("Look at the learning environment (herdflow/Herd-v0).", no_args_is_help=True)


@env_app.command("show")
def show_env(
    scenario: Path = typer.Argument(..., help="Scenario YAML file."),
    out: Path = typer.Option(..., "--out", help="PNG to write."),
    seed: int = typer.Option(0, "--seed", help="Episode seed, >= 0 (flock, coefficients, noise)."),
    sheep: int = typer.Option(None, "--sheep", help="Number of sheep (default: params env.n_sheep)."),
    steps: int = typer.Option(0, "--steps", help="Agent steps to take first, each a random action from the seed."),
    field: Path = typer.Option(
        None,
        "--field",
        help="field.json of the `field` stage (default: field parameters of --params, else the defaults).",
    ),
    params: Path = typer.Option(None, "--params", help="Parameters file (sections env, world, sim, behaviour, field)."),
) -> None:
    """Write the whole world (left) and the current observation (right, newest frame enlarged,
    the stacked frames below) of one episode of SCENARIO to a PNG."""
    from herdflow.env.picture import save_env_picture

    if seed < 0:
        raise HerdflowError(f"--seed must be >= 0, got {seed}")
    check_writable(out, "--out")  # before the episode's steps
    save_env_picture(scenario, out, seed=seed, n_sheep=sheep, steps=steps, field=field, params=params)
    typer.echo(f"wrote {out}")


def view(
    recording: Path = typer.Argument(..., metavar="FILE.rrd", help="Recording to open."),
    screenshot_out: Path = typer.Option(
        None,
        "--screenshot",
        metavar="OUT.png",
        help="Render without a screen and save a PNG instead of opening a window.",
    ),
    window_size: str = typer.Option(
        DEFAULT_WINDOW_SIZE,
        "--window-size",
        metavar="WxH",
        help="Viewer window size in logical points (with --screenshot).",
    ),
) -> None:
    """Open a recording in the Rerun viewer (or save a headless screenshot of it).

    FILE must be an .rrd recording: anything else is refused before a viewer starts. The
    viewer's server listens on 127.0.0.1 only, and no viewer process outlives the command.
    """
    if screenshot_out is not None:
        check_writable(screenshot_out, "--screenshot")  # before the viewer starts
        written = viewer.screenshot(recording, screenshot_out, window_size)
        typer.echo(f"wrote {written}")
        return
    viewer.open_viewer(recording)


def bench(
    json_out: Path = typer.Option(None, "--json", help="Also write the figures to this JSON file."),
    only: list[str] = typer.Option(
        None, "--only", help="Run only these lists (sim, field, rollout, env, train, learned, startup)."
    ),
    seconds: float = typer.Option(1.0, help="Approximate measuring time per row, seconds."),
    authors: Path = typer.Option(
        None,
        "--authors",
        help="YAML of the authors' C++ env-steps/s per map "
        "(e.g. docs/authors-cpp.yaml): the rollout rows show our ratio to it.",
    ),
) -> None:
    """Measure throughput and print it as tables (and JSON with --json)."""
    from herdflow.bench import format_tables, read_authors_figures, run_benchmarks, with_authors_figures

    if json_out is not None:
        check_writable(json_out, "--json")  # before minutes of measuring
    reference = read_authors_figures(authors) if authors is not None else None
    results = run_benchmarks(only=only or None, seconds=seconds)
    if reference:
        results = with_authors_figures(results, reference)
    typer.echo(format_tables(results))
    if json_out is not None:
        write_json(json_out, results, "--json")


app.add_typer(scenario_app, name="scenario")
app.add_typer(env_app, name="env")
app.command("bench")(bench)
app.command("view")(view)
# scenarios, field, rollout, evaluate, report, train: LAZY_COMMANDS (their modules load when they run)


def main() -> None:
    """Console-script entry point."""
    try:
        app()
    except HerdflowError as exc:
        typer.echo(f"error: {exc}", err=True)
        sys.exit(2)


if __name__ == "__main__":
    main()
