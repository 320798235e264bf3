"""Stage ``scenarios``: every generated map of params.yaml ``scenarios`` as ``OUT/<name>.yaml``.

The destination is checked first (it may be replaced only when absent, empty, or written
by this stage before: :func:`herdflow.atomic.check_output_dir`). The maps are generated
(and validated) next; only then is a temporary folder created next to the destination,
filled, and renamed into place. A failure at any point leaves the destination as it was,
and stale files of an earlier run never survive a new one.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path

import typer

from herdflow.atomic import atomic_dir, check_output_dir
from herdflow.params import read_params
from herdflow.scenario.layouts import ScenariosConfig, generate_all
from herdflow.scenario.schema import save_scenario
from herdflow.words import counted
from stages.apps import plain_app

CONTACT_SHEET = "contact-sheet.png"
# The command recorded as the folder's writer: only it replaces the folder again.
WRITER = "herdflow scenarios generate"


def write_scenario_set(
    cfg: ScenariosConfig,
    out: str | os.PathLike,
    seed: int | None = None,
    inputs: Iterable[str | os.PathLike] = (),
) -> list[str]:
    """Generate every map of ``cfg`` and write ``out/<name>.yaml`` plus ``out/contact-sheet.png``.

    :param cfg: the stage's configuration
    :param out: the folder to (re)create: absent, empty, or written by this stage before
        (then its previous contents are replaced as a whole)
    :param seed: seed of the perturbed maps (default ``cfg.seed``)
    :param inputs: files the caller read (the params file), which ``out`` must not hold
    :returns: the file stems written, in order
    :raises OutputError: if ``out`` may not be replaced (checked before any map is generated)
    :raises ScenarioError: if a map cannot be generated (nothing is written then)
    """
    from herdflow.scenario.draw import contact_sheet  # matplotlib is only needed here

    out = Path(out)
    check_output_dir(out, "--out", WRITER, inputs)
    maps = generate_all(cfg, seed)  # every map validated before anything touches the disk
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_dir(out, writer=WRITER) as staged:
        for stem, scenario in maps.items():
            save_scenario(scenario, staged / f"{stem}.yaml")
        contact_sheet(maps, staged / CONTACT_SHEET)
    return list(maps)


def run(params_path: str | os.PathLike, out: str | os.PathLike) -> list[str]:
    """The stage: read section ``scenarios`` (and ``world``), write the maps and the contact sheet.

    :param params_path: the params file
    :param out: the stage's output folder (replaced as a whole when this stage wrote it)
    :returns: the map names written
    """
    cfg = read_params(params_path).scenarios  # bad params fail here, before anything is written
    return write_scenario_set(cfg, out, inputs=[params_path])


scenarios_app = plain_app("Generate the scenario set (the DVC stage `scenarios`).", no_args_is_help=True)


@scenarios_app.command("generate")
def generate(
    params: Path = typer.Option(Path("params.yaml"), "--params", help="Parameters file (its `scenarios` section)."),
    out: Path = typer.Option(
        Path("data/scenarios"),
        "--out",
        help="Folder to write: created, or replaced as a whole if empty or written by `scenarios generate` "
        "before; any other existing file or folder is refused.",
    ),
) -> None:
    """Write every map of the `scenarios` section as OUT/<name>.yaml, plus OUT/contact-sheet.png."""
    names = run(params, out)
    typer.echo(f"wrote {counted(len(names), 'scenario')} and contact-sheet.png to {out}")
