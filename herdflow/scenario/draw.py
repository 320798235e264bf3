"""Pictures of scenarios (matplotlib, Agg backend: no display needed).

:func:`draw_scenario` draws one map onto an axes: the walls, the obstacles, the sheep
spawn disc, the goal disc and the shepherd's start when the file gives one.
:func:`save_scenario_png` writes one map, :func:`contact_sheet` a titled grid of many.
Files are written to a temporary name and renamed into place, so a failed draw never
leaves half a PNG.
"""

from __future__ import annotations

import math
import os

import matplotlib

matplotlib.use("Agg")  # headless: the pipeline runs on servers and in CI

import matplotlib.pyplot as plt  # noqa: E402  (after choosing the backend)
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.patches import Circle, Polygon, Rectangle  # noqa: E402

from herdflow.atomic import atomic_path  # noqa: E402
from herdflow.scenario.schema import Scenario  # noqa: E402

# Colours of the map elements (the same in single pictures and contact sheets).
WALL_COLOUR = "black"
OBSTACLE_COLOUR = "0.45"
START_COLOUR = "tab:blue"
GOAL_COLOUR = "tab:green"
SHEPHERD_COLOUR = "tab:red"
DISC_ALPHA = 0.35
# Picture sizes in inches and resolution; a contact-sheet cell is smaller than a single map.
SINGLE_SIZE_IN = 5.0
SHEET_CELL_IN = 2.4
DPI = 100


def draw_scenario(ax: Axes, scenario: Scenario, title: str | None = None, labels: bool = True) -> None:
    """Draw ``scenario`` on ``ax`` in world coordinates (metres, origin bottom-left).

    :param ax: the matplotlib axes to draw on
    :param scenario: the map
    :param title: axes title (default: the scenario's name)
    :param labels: whether to label the start and goal discs and the axes
    """
    width, height = scenario.world
    for obstacle in scenario.obstacles:
        ax.add_patch(Polygon(obstacle.vertices, closed=True, facecolor=OBSTACLE_COLOUR, edgecolor="none"))
    ax.add_patch(Rectangle((0.0, 0.0), width, height, fill=False, edgecolor=WALL_COLOUR, linewidth=2.0))
    for disc, colour, text in ((scenario.start, START_COLOUR, "start"), (scenario.goal, GOAL_COLOUR, "goal")):
        ax.add_patch(Circle(disc.center, disc.radius, facecolor=colour, alpha=DISC_ALPHA, edgecolor=colour))
        if labels:
            ax.annotate(text, disc.center, ha="center", va="center", fontsize=8, color=colour)
    if scenario.shepherd is not None:
        ax.plot(*scenario.shepherd, marker="^", color=SHEPHERD_COLOUR, markersize=6, linestyle="none")
    ax.set_xlim(0.0, width)
    ax.set_ylim(0.0, height)
    ax.set_aspect("equal")
    ax.set_title(scenario.name if title is None else title, fontsize=9)
    if labels:
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
    else:
        ax.set_xticks([])
        ax.set_yticks([])


def _save_figure(fig, path: str | os.PathLike) -> None:
    """Save as PNG through a temporary file renamed into place; always close the figure."""
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format="png", dpi=DPI)
    finally:
        plt.close(fig)


def save_scenario_png(scenario: Scenario, path: str | os.PathLike) -> None:
    """Write a picture of one map to ``path`` (PNG)."""
    fig, ax = plt.subplots(figsize=(SINGLE_SIZE_IN, SINGLE_SIZE_IN))
    draw_scenario(ax, scenario)
    fig.tight_layout()
    _save_figure(fig, path)


def contact_sheet(scenarios: dict[str, Scenario], path: str | os.PathLike) -> None:
    """Write a grid of all ``scenarios`` (titled by their keys) to ``path`` (PNG).

    :param scenarios: maps keyed by title (e.g. file stem), drawn in order
    :param path: the PNG to write
    """
    count = max(len(scenarios), 1)
    cols = math.ceil(math.sqrt(count))
    rows = math.ceil(count / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(cols * SHEET_CELL_IN, rows * SHEET_CELL_IN), squeeze=False)
    cells = axes.ravel()
    for ax, (title, scenario) in zip(cells, scenarios.items()):
        draw_scenario(ax, scenario, title=title, labels=False)
    for ax in cells[len(scenarios) :]:
        ax.axis("off")
    fig.tight_layout()
    _save_figure(fig, path)
