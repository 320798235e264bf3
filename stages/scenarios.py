"""Stage ``scenarios``: every generated map of params.yaml ``scenarios`` as ``OUT/<name>.yaml``.

The maps are generated (and validated) first; only then is a temporary folder created
next to the destination, filled, and renamed into place. A failure at any point leaves
the destination as it was, and stale files of an earlier run never survive a new one.
"""

from __future__ import annotations

import os
from pathlib import Path

from herdflow.atomic import atomic_dir
from herdflow.params import read_params
from herdflow.scenario.layouts import ScenariosConfig, generate_all
from herdflow.scenario.schema import save_scenario

CONTACT_SHEET = "contact-sheet.png"


def write_scenario_set(cfg: ScenariosConfig, out: str | os.PathLike, seed: int | None = None) -> list[str]:
    """Generate every map of ``cfg`` and write ``out/<name>.yaml`` plus ``out/contact-sheet.png``.

    :param cfg: the stage's configuration
    :param out: the folder to (re)create; its previous contents are replaced as a whole
    :param seed: seed of the perturbed maps (default ``cfg.seed``)
    :returns: the file stems written, in order
    :raises ScenarioError: if a map cannot be generated (nothing is written then)
    """
    from herdflow.scenario.draw import contact_sheet  # matplotlib is only needed here

    maps = generate_all(cfg, seed)  # every map validated before anything touches the disk
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_dir(out) as staged:
        for stem, scenario in maps.items():
            save_scenario(scenario, staged / f"{stem}.yaml")
        contact_sheet(maps, staged / CONTACT_SHEET)
    return list(maps)


def run(params_path: str | os.PathLike, out: str | os.PathLike) -> list[str]:
    """The stage: read section ``scenarios`` (and ``world``), write the maps and the contact sheet.

    :param params_path: the params file
    :param out: the stage's output folder (replaced as a whole)
    :returns: the map names written
    """
    cfg = read_params(params_path).scenarios  # bad params fail here, before anything is written
    return write_scenario_set(cfg, out)
