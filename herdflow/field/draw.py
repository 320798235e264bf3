"""Pictures of a potential field: the potential as a colour map, the map, gradient arrows.

Matplotlib with the Agg backend (no display); files go to a temporary name first and are
renamed into place, so a failed draw never leaves half a PNG.
"""

from __future__ import annotations

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless: the pipeline runs on servers and in CI

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from herdflow.atomic import atomic_path  # noqa: E402
from herdflow.field.potential import PotentialField  # noqa: E402
from herdflow.scenario.draw import draw_scenario  # noqa: E402
from herdflow.scenario.schema import Scenario  # noqa: E402

# Picture size (inches) and resolution; arrows every ARROW_STRIDE_M metres so they stay legible.
FIGURE_SIZE_IN = 6.0
DPI = 110
ARROW_STRIDE_M = 2.0
COLOUR_MAP = "viridis"


def draw_field(ax, field: PotentialField, scenario: Scenario, title: str | None = None) -> None:
    """Draw ``field`` (potential colours, arrows) with ``scenario`` on top of it on ``ax``.

    The potential spans orders of magnitude (quadratic in cells, repulsion diverging at
    obstacles), so the colours show its square root, clipped at the largest finite value.
    """
    width, height = scenario.world
    potential = np.where(np.isfinite(field.potential), field.potential, np.nan)
    shown = np.sqrt(np.clip(potential, 0.0, None))
    image = ax.imshow(shown, origin="lower", extent=(0.0, width, 0.0, height), cmap=COLOUR_MAP, interpolation="nearest")
    stride = max(1, int(round(ARROW_STRIDE_M / field.cell)))
    rows, cols = field.shape
    r = np.arange(stride // 2, rows, stride)
    c = np.arange(stride // 2, cols, stride)
    rr, cc = np.meshgrid(r, c, indexing="ij")
    direction = field.direction[rr, cc]
    moving = field.magnitude[rr, cc] > 0
    x = (cc + 0.5) * field.cell
    y = (rr + 0.5) * field.cell
    ax.quiver(
        x[moving],
        y[moving],
        direction[..., 0][moving],
        direction[..., 1][moving],
        color="white",
        angles="xy",
        scale_units="xy",
        scale=1.0 / (0.8 * ARROW_STRIDE_M),
        width=0.003,
        alpha=0.85,
    )
    draw_scenario(ax, scenario, title=title, labels=True)
    plt.colorbar(image, ax=ax, fraction=0.046, pad=0.04, label="sqrt(potential)")


def save_field_png(
    field: PotentialField, scenario: Scenario, path: str | os.PathLike, title: str | None = None
) -> None:
    """Write the picture of ``field`` on ``scenario`` to ``path`` (PNG), atomically."""
    path = Path(path)
    p = field.params
    if title is None:
        title = f"{scenario.name}: α={p.alpha:g} β={p.beta:g} γ={p.gamma:g} δ={p.delta:g}"
    fig, ax = plt.subplots(figsize=(FIGURE_SIZE_IN, FIGURE_SIZE_IN), dpi=DPI)
    try:
        draw_field(ax, field, scenario, title=title)
        fig.tight_layout()
        with atomic_path(path, suffix=".png") as tmp:  # savefig takes the format from the suffix
            fig.savefig(tmp)
    finally:
        plt.close(fig)
