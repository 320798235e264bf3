"""Figures of the evaluation (docs/method.md, evaluation): the paper's Figs. 5–10.

Input: the cell documents ``herdflow evaluate`` writes (the ``rollout --json`` document plus
the cell's description), as a list of dicts. Output: matplotlib figures; the report stage
(``stages/report.py``) saves them and writes report.md (:mod:`herdflow.evaluate.markdown`)
beside them. Nothing here reads or writes files.

- Fig. 5 — success rate per goal area (lattice, pachinko) with 95 % Wilson intervals,
  the paper's lattice numbers drawn beside ours;
- Fig. 6 — success rate per gap variant of the perturbed maps, 7 and 8 sheep;
- Figs. 7–9 — the robustness sweeps (fear, alignment, separation/cohesion) as lines:
  success rate (Wilson band), completion time, path length, maximum radius and energy
  per unit time (mean ± std over successful episodes);
- Fig. 10 — control quality on the goal maps and perturbed maps (the same four metrics).

The paper's own numbers (``PAPER_*``) are here too, for the figures and the report.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

from herdflow.errors import InvalidValue
from herdflow.record.viewer import WINDOW_SIZE_PATTERN

# The paper's headline numbers, Sec. VI and Figs. 5-7 (Zhi & Lien, IROS 2022).
PAPER_LATTICE = {
    "dqn": (0.84, 0.86, 0.74, 0.78, 0.74),  # DRL+PF, goals 1-5
    "simple-rule": (0.68, 0.28, 0.10, 0.10, 0.16),
    "complex-rule": (0.92, 0.74, 0.74, 0.72, 0.84),
}
PAPER_PERTURBED = {
    7: "DRL+PF ≈ 0.80 (0–1 gap); about 10 points above the complex rule",
    8: "DRL+PF 0.65–0.85; about 10 points above the complex rule",
}
PAPER_FEAR = "3 sheep, fear > 20: DRL+PF ≈ 0.80, complex rule ≈ 0.60"
PAPER_PRIOR = "the previous DRL+roadmap method scored 0 with 7–8 sheep"
PAPER_NAMES = {
    "dqn": "DRL+PF (state)",
    "dqn-frames": "DRL+PF (frames, distilled)",
    "simple-rule": "simple rule",
    "complex-rule": "complex rule",
    "field-flow": "field-flow",
    "strombom": "Strömbom",
}
# The paper's own column of a method (its DRL+PF saw the frames).
PAPER_COLUMNS = {"dqn": "DRL+PF"}
# A distilled frames model's name in the report: its state model's, with this after it.
FRAMES_SUFFIX = "-frames"
METHOD_ORDER = ("dqn", "dqn-frames", "complex-rule", "simple-rule", "strombom", "field-flow")
METHOD_COLOURS = {
    "dqn": "tab:red",
    "dqn-frames": "tab:brown",
    "complex-rule": "tab:blue",
    "simple-rule": "tab:orange",
    "strombom": "tab:purple",
    "field-flow": "tab:green",
}
QUALITY = (  # (document key of the mean, of the std, axis label)
    ("mean_completion_steps", "std_completion_steps", "completion time (steps)"),
    ("mean_path_length_m", "std_path_length_m", "shepherd path length (m)"),
    ("mean_max_radius_m", "std_max_radius_m", "maximum group radius (m)"),
    ("mean_energy_per_s", "std_energy_per_s", "energy per unit time (m/s)"),
)
# The coefficients (short names of CoefficientDistribution.describe) each sweep moves.
SWEPT_SHORT_NAMES = {"fear": ("Fe",), "alignment": ("A",), "separation-cohesion": ("S", "C")}
EXPERIMENT_ORDER = ("lattice", "pachinko", "perturbed", "fear", "alignment", "separation-cohesion")
# Metrics of the shepherd's motion: field-flow has no shepherd, so it has no row there.
SHEPHERD_METRICS = ("mean_path_length_m", "mean_energy_per_s")
SWEEPS = (("fear", "fig7_fear"), ("alignment", "fig8_alignment"), ("separation-cohesion", "fig9_separation_cohesion"))
# Width of all bars of one x position together (1 = touching the next position).
GROUP_WIDTH = 0.8
FIGURE_DPI = 110  # ours: readable on screen, small files


def pyplot():
    """``matplotlib.pyplot`` on the file-only Agg backend (never a window).

    matplotlib is imported here, at the first figure, not with the module: the report stage
    imports this module's names and tables for every command line, and matplotlib would add
    about 0.4 s to each start.
    """
    import matplotlib  # deferred to the first figure: about 0.4 s to import

    matplotlib.use("Agg")  # files only; never a window
    import matplotlib.pyplot as plt

    return plt


def _subplots(*args, **kwargs):
    """``matplotlib.pyplot.subplots`` on the Agg backend (:func:`pyplot`)."""
    return pyplot().subplots(*args, **kwargs)


def methods_of(documents: Iterable[dict]) -> list[str]:
    """The methods present, in the report's order (learned, rules, reference)."""
    present = {d["method"] for d in documents}
    return [m for m in METHOD_ORDER if m in present] + sorted(present - set(METHOD_ORDER))


def documents_by(documents: Iterable[dict], *keys: str) -> dict:
    out = {}
    for d in documents:
        out[tuple(d[k] for k in keys)] = d
    return out


def documents_of(documents: Sequence[dict], experiment: str, sheep: int | None = None) -> list[dict]:
    return [d for d in documents if d["experiment"] == experiment and (sheep is None or d["sheep"] == sheep)]


def _x_key(value) -> tuple:
    """Numeric order of an x value: a number, or a label of numbers such as ``1.5/7``."""
    if isinstance(value, (int, float)):
        return (float(value),)
    try:
        return tuple(float(part) for part in str(value).split("/"))
    except ValueError:
        return (math.inf,)


def x_values(documents: Sequence[dict]) -> list:
    """The distinct x values, in numeric order (documents come in file-name order)."""
    values = []
    for d in documents:
        if d["x_value"] not in values:
            values.append(d["x_value"])
    return sorted(values, key=_x_key)


def in_order(documents: Sequence[dict]) -> list[dict]:
    """Documents by experiment (the paper's order), sheep count, then x value."""
    rank = {name: k for k, name in enumerate(EXPERIMENT_ORDER)}
    return sorted(documents, key=lambda d: (rank.get(d["experiment"], len(rank)), d["sheep"], _x_key(d["x_value"])))


def _success_bars(
    ax, documents: Sequence[dict], methods: Sequence[str], title: str, xlabel: str, paper: dict | None = None
) -> None:
    xs = x_values(documents)
    cells = documents_by(documents, "x_value", "method")
    width = GROUP_WIDTH / max(1, len(methods))
    for m, method in enumerate(methods):
        offset = (m - (len(methods) - 1) / 2) * width
        for i, x in enumerate(xs):
            d = cells.get((x, method))
            if d is None:
                continue
            lo, hi = d["success_ci95"]
            rate = d["success_rate"]
            ax.bar(
                i + offset,
                rate,
                width * 0.9,
                color=METHOD_COLOURS.get(method, "grey"),
                label=PAPER_NAMES.get(method, method) if i == 0 else None,
            )
            # max(0, ...): files written before the interval was clamped to hold p̂ may be off by round-off.
            ax.errorbar(
                i + offset, rate, yerr=[[max(0.0, rate - lo)], [max(0.0, hi - rate)]], color="black", capsize=2, lw=1
            )
        if paper and method in paper:
            ys = [paper[method][int(x) - 1] if 0 < int(x) <= len(paper[method]) else np.nan for x in xs]
            ax.plot(
                np.arange(len(xs)) + offset,
                ys,
                linestyle="none",
                marker="D",
                markersize=6,
                markerfacecolor=METHOD_COLOURS.get(method, "grey"),
                markeredgecolor="black",
                label=f"paper: {PAPER_NAMES.get(method, method)}",
            )
    if paper:  # the paper's rows we have no run of (DRL+PF before a model exists)
        for method, values in paper.items():
            if method in methods:
                continue
            ys = [values[int(x) - 1] if 0 < int(x) <= len(values) else np.nan for x in xs]
            ax.plot(
                np.arange(len(xs)),
                ys,
                linestyle="none",
                marker="*",
                markersize=9,
                color=METHOD_COLOURS.get(method, "grey"),
                label=f"paper: {PAPER_NAMES.get(method, method)}",
            )
    ax.set_xticks(np.arange(len(xs)))
    ax.set_xticklabels([str(x) for x in xs])
    ax.set_ylim(0, 1.05)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("success rate (95 % Wilson)")
    ax.set_title(title)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=3, frameon=False)


def _empty(ax, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, color="grey")
    ax.set_xticks([])
    ax.set_yticks([])


def episodes_note(documents: Sequence[dict]) -> str:
    counts = sorted({d["episodes"] for d in documents})
    steps = sorted({d["max_steps"] for d in documents})
    runs = "run" if counts == [1] else "runs"
    return f"{'/'.join(map(str, counts))} {runs} per cell, ≤ {'/'.join(map(str, steps))} steps"


def figure_goals(documents: Sequence[dict]):
    """Paper Fig. 5: success per goal area, lattice and pachinko."""
    methods = methods_of(documents)
    fig, axes = _subplots(1, 2, figsize=(12, 5.0))
    for ax, experiment in zip(axes, ("lattice", "pachinko")):
        docs = documents_of(documents, experiment)
        if not docs:
            _empty(ax, f"no {experiment} cells")
            continue
        _success_bars(
            ax,
            docs,
            methods,
            f"{experiment}: {docs[0]['sheep']} sheep, {episodes_note(docs)}",
            "goal area",
            PAPER_LATTICE if experiment == "lattice" else None,
        )
    fig.suptitle("Fig. 5 — success rate per goal area (black-edged diamonds, stars: the paper's numbers)")
    fig.tight_layout()
    return fig


def figure_perturbed(documents: Sequence[dict]):
    """Paper Fig. 6: success per gap variant on perturbed maps, per sheep count."""
    docs = documents_of(documents, "perturbed")
    counts = sorted({d["sheep"] for d in docs}) or [7, 8]
    methods = methods_of(documents)
    fig, axes = _subplots(1, len(counts), figsize=(6 * len(counts), 5.0), squeeze=False)
    for ax, sheep in zip(axes[0], counts):
        part = documents_of(docs, "perturbed", sheep)
        if not part:
            _empty(ax, "no perturbed cells")
            continue
        _success_bars(ax, part, methods, f"perturbed three-layer, {sheep} sheep, {episodes_note(part)}", "gaps")
        if sheep in PAPER_PERTURBED:
            ax.text(
                0.99,
                0.98,
                "paper: " + PAPER_PERTURBED[sheep],
                transform=ax.transAxes,
                ha="right",
                va="top",
                fontsize=7,
                wrap=True,
            )
    fig.suptitle("Fig. 6 — success rate on perturbed maps (a new seeded map every episode)")
    fig.tight_layout()
    return fig


def _numeric(values: list) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def figure_sweep(documents: Sequence[dict], experiment: str, number: int):
    """Paper Figs. 7–9: one robustness sweep, success and the four quality metrics over the swept value."""
    docs = documents_of(documents, experiment)
    methods = methods_of(docs) if docs else []
    fig, axes = _subplots(1, 5, figsize=(20, 3.8))
    if not docs:
        for ax in axes:
            _empty(ax, f"no {experiment} cells")
        return fig
    xs = x_values(docs)
    positions = xs if _numeric(xs) else list(range(len(xs)))
    cells = documents_by(docs, "x_value", "method")
    for method in methods:
        colour = METHOD_COLOURS.get(method, "grey")
        rows = [cells.get((x, method)) for x in xs]
        rate = [r["success_rate"] if r else np.nan for r in rows]
        lo = [r["success_ci95"][0] if r else np.nan for r in rows]
        hi = [r["success_ci95"][1] if r else np.nan for r in rows]
        label = PAPER_NAMES.get(method, method)
        axes[0].plot(positions, rate, marker="o", color=colour, label=label)
        axes[0].fill_between(positions, lo, hi, color=colour, alpha=0.15)
        for ax, (mean_key, std_key, _label) in zip(axes[1:], QUALITY):
            if method == "field-flow" and mean_key in SHEPHERD_METRICS:
                continue
            mean = [r[mean_key] if r and r[mean_key] is not None else np.nan for r in rows]
            std = [r[std_key] if r and r[std_key] is not None else np.nan for r in rows]
            ax.errorbar(positions, mean, yerr=std, marker="o", color=colour, capsize=3, label=label)
    axes[0].set_ylim(0, 1.05)
    axes[0].set_ylabel("success rate (95 % Wilson band)")
    for ax, (_m, _s, label) in zip(axes[1:], QUALITY):
        ax.set_ylabel(label + "\n(mean ± std, successes)")
    xlabel = docs[0]["x_name"]
    for ax in axes:
        ax.set_xlabel(xlabel)
        ax.grid(alpha=0.3)
        if not _numeric(xs):
            ax.set_xticks(positions)
            ax.set_xticklabels([str(x) for x in xs])
    axes[0].legend(fontsize=7)
    note = f" — paper: {PAPER_FEAR}" if experiment == "fear" else ""
    fig.suptitle(
        f"Fig. {number} — {experiment} sweep on the six-fence three-layer map, {docs[0]['sheep']} sheep, "
        f"{episodes_note(docs)}{note}",
        fontsize=10,
    )
    fig.tight_layout()
    return fig


def figure_quality(documents: Sequence[dict]):
    """Paper Fig. 10: control quality on goal maps and perturbed maps (mean ± std over successes)."""
    docs = [d for d in documents if d["experiment"] in ("lattice", "pachinko", "perturbed")]
    methods = methods_of(docs) if docs else []
    fig, axes = _subplots(4, 1, figsize=(13, 12), sharex=True)
    if not docs:
        for ax in axes:
            _empty(ax, "no goal-map or perturbed cells")
        return fig
    conditions = []
    for d in docs:
        if d["condition"] not in conditions:
            conditions.append(d["condition"])
    cells = documents_by(docs, "condition", "method")
    width = GROUP_WIDTH / max(1, len(methods))
    for ax, (mean_key, std_key, label) in zip(axes, QUALITY):
        for m, method in enumerate(methods):
            if method == "field-flow" and mean_key in SHEPHERD_METRICS:
                continue
            offset = (m - (len(methods) - 1) / 2) * width
            rows = [cells.get((c, method)) for c in conditions]
            mean = np.array([r[mean_key] if r and r[mean_key] is not None else np.nan for r in rows], dtype=float)
            std = np.array([r[std_key] if r and r[std_key] is not None else np.nan for r in rows], dtype=float)
            ax.bar(
                np.arange(len(conditions)) + offset,
                np.nan_to_num(mean),
                width * 0.9,
                yerr=np.nan_to_num(std),
                capsize=2,
                color=METHOD_COLOURS.get(method, "grey"),
                label=PAPER_NAMES.get(method, method),
            )
        ax.set_ylabel(label, fontsize=8)
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(fontsize=7, ncol=len(methods))
    axes[-1].set_xticks(np.arange(len(conditions)))
    axes[-1].set_xticklabels(conditions, rotation=45, ha="right", fontsize=8)
    fig.suptitle(
        "Fig. 10 — control quality on goal and perturbed maps (mean ± std over successful runs; "
        "no bar: no success; field-flow has no shepherd path)",
        fontsize=10,
    )
    fig.tight_layout()
    return fig


def all_figures(documents: Sequence[dict]) -> dict:
    """Every figure by file stem (``fig5_goals`` ... ``fig10_quality``)."""
    documents = in_order(documents)
    figures = {"fig5_goals": figure_goals(documents), "fig6_perturbed": figure_perturbed(documents)}
    for number, (experiment, stem) in enumerate(SWEEPS, start=7):
        figures[stem] = figure_sweep(documents, experiment, number)
    figures["fig10_quality"] = figure_quality(documents)
    return figures


# --------------------------------------------------------------------------------------
# markdown


@dataclass(frozen=True)
class ReportParams:
    """The report stage's own settings (``params.yaml: report``).

    :param screenshots: embed one headless viewer picture per experiment group (needs a
        Vulkan driver; without one the report says why and is written all the same)
    :param methods: the picture shows a cell of the first of these with a recording
    :param window_size: the viewer's window, ``WIDTHxHEIGHT``
    """

    screenshots: bool = True
    methods: tuple[str, ...] = ("complex-rule", "simple-rule", "dqn", "field-flow", "strombom")
    window_size: str = "1200x800"

    def __post_init__(self) -> None:
        # Checked when the params are read, not when the first picture is taken at the end of the stage.
        if not WINDOW_SIZE_PATTERN.match(self.window_size):
            raise InvalidValue("window_size", f"expected WIDTHxHEIGHT, e.g. 1200x800, got {self.window_size!r}")


# Line colours of the learned shepherd's models in the learning-curve figure (others: the cycle).
MODEL_COLOURS = {
    "predefined": "tab:red",
    "perturbed": "tab:blue",
    "predefined-frames": "tab:brown",
    "perturbed-frames": "tab:cyan",
}


def curve_runs(curve: Sequence[dict]) -> dict[tuple[str, str], list[dict]]:
    """Learning-curve rows by training run, ``(model, seed)`` (``""`` where a row has no such
    column: a single run's ``learning_curve.csv``), in the rows' order of first appearance."""
    runs: dict[tuple[str, str], list[dict]] = {}
    for row in curve:
        runs.setdefault((str(row.get("model") or ""), str(row.get("seed") or "")), []).append(row)
    return runs


def run_label(model: str, seed: str) -> str:
    """A training run's name in figures and tables, e.g. ``predefined seed 0``."""
    return " ".join(part for part in (model, f"seed {seed}" if seed != "" else "") if part) or "the run"


def figure_learning_curve(curve: Sequence[dict]):
    """Success and mean return on held-out seeds against agent steps (and against wall time
    where the rows have it), one line per training run (rows with ``model`` and ``seed``
    columns: one run each pair).

    :param curve: the learning-curve rows (``timesteps``, ``success_rate``, ``mean_reward``,
        ``wall_s`` where known, and ``model``/``seed`` where there are several runs)
    """
    from itertools import cycle

    # The train stage's curves hold no wall time (a re-run writes the same bytes); an older
    # run's curve with its wall_s column gets the panels against wall time too.
    x_axes = [("timesteps", "agent steps")]
    if curve and all(row.get("wall_s") not in (None, "") for row in curve):
        x_axes.append(("wall_s", "wall time (s)"))
    # 6.5 inches at the least: the title's line fits above a single column of panels.
    fig, axes = _subplots(
        2, len(x_axes), figsize=(max(6.5, 5 * len(x_axes)), 6), constrained_layout=True, squeeze=False
    )
    runs = curve_runs(curve)
    spare = cycle(("tab:green", "tab:purple", "tab:orange", "tab:brown", "tab:olive", "tab:cyan"))
    colours = {}
    for model, _seed in runs:
        if model not in colours:
            colours[model] = MODEL_COLOURS.get(model) or (METHOD_COLOURS["dqn"] if len(runs) == 1 else next(spare))
    styles = ("-", "--", ":", "-.")
    for column, (x_key, x_label) in enumerate(x_axes):
        for row_index, (y_key, y_label) in enumerate(
            (("success_rate", "success (held-out seeds)"), ("mean_reward", "mean return"))
        ):
            ax = axes[row_index][column]
            seen: dict[str, int] = {}
            for (model, seed), rows in runs.items():
                k = seen[model] = seen.get(model, -1) + 1  # the model's k-th run: its line style
                ax.plot(
                    [float(row[x_key]) for row in rows],
                    [float(row[y_key]) for row in rows],
                    marker="o",
                    markersize=3,
                    linestyle=styles[k % len(styles)],
                    color=colours[model],
                    label=run_label(model, seed),
                )
            ax.set_xlabel(x_label)
            ax.set_ylabel(y_label)
            ax.grid(alpha=0.3)
    if len(runs) > 1:
        axes[0][0].legend(fontsize=7)
    fig.suptitle(
        f"train: learning curve{'s of ' + str(len(runs)) + ' runs' if len(runs) > 1 else ''}\n"
        "(step 0 = after pre-training on the demonstrations)"
    )
    return fig
