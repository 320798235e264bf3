"""Figures and the markdown report of the evaluation (docs/method.md, evaluation): the paper's Figs. 5–10.

Input: the cell documents ``herdflow evaluate`` writes (the ``rollout --json`` document plus
the cell's description), as a list of dicts. Output: matplotlib figures and markdown
text; the caller saves them. Nothing here reads or writes files.

- Fig. 5 — success rate per goal area (lattice, pachinko) with 95 % Wilson intervals,
  the paper's lattice numbers drawn beside ours;
- Fig. 6 — success rate per gap variant of the perturbed maps, 7 and 8 sheep;
- Figs. 7–9 — the robustness sweeps (fear, alignment, separation/cohesion) as lines:
  success rate (Wilson band), completion time, path length, maximum radius and energy
  per unit time (mean ± std over successful episodes);
- Fig. 10 — control quality on the goal maps and perturbed maps (the same four metrics).

The report also embeds one picture of the Rerun viewer per experiment group
(:class:`ViewerPicture`; :func:`pick_recordings` chooses the cells, the caller renders them).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Iterable, Sequence

import matplotlib

matplotlib.use("Agg")  # files only; never a window
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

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
    "dqn": "DRL+PF",
    "simple-rule": "simple rule",
    "complex-rule": "complex rule",
    "field-flow": "field-flow",
    "strombom": "Strömbom",
}
METHOD_ORDER = ("dqn", "complex-rule", "simple-rule", "strombom", "field-flow")
METHOD_COLOURS = {
    "dqn": "tab:red",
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


def methods_of(documents: Iterable[dict]) -> list[str]:
    """The methods present, in the report's order (learned, rules, reference)."""
    present = {d["method"] for d in documents}
    return [m for m in METHOD_ORDER if m in present] + sorted(present - set(METHOD_ORDER))


def _by(documents: Iterable[dict], *keys: str) -> dict:
    out = {}
    for d in documents:
        out[tuple(d[k] for k in keys)] = d
    return out


def _of(documents: Sequence[dict], experiment: str, sheep: int | None = None) -> list[dict]:
    return [d for d in documents if d["experiment"] == experiment and (sheep is None or d["sheep"] == sheep)]


def _x_key(value) -> tuple:
    """Numeric order of an x value: a number, or a label of numbers such as ``1.5/7``."""
    if isinstance(value, (int, float)):
        return (float(value),)
    try:
        return tuple(float(part) for part in str(value).split("/"))
    except ValueError:
        return (math.inf,)


def _x_values(documents: Sequence[dict]) -> list:
    """The distinct x values, in numeric order (documents come in file-name order)."""
    values = []
    for d in documents:
        if d["x_value"] not in values:
            values.append(d["x_value"])
    return sorted(values, key=_x_key)


def _in_order(documents: Sequence[dict]) -> list[dict]:
    """Documents by experiment (the paper's order), sheep count, then x value."""
    rank = {name: k for k, name in enumerate(EXPERIMENT_ORDER)}
    return sorted(documents, key=lambda d: (rank.get(d["experiment"], len(rank)), d["sheep"], _x_key(d["x_value"])))


def _success_bars(
    ax, documents: Sequence[dict], methods: Sequence[str], title: str, xlabel: str, paper: dict | None = None
) -> None:
    xs = _x_values(documents)
    cells = _by(documents, "x_value", "method")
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


def _episodes_note(documents: Sequence[dict]) -> str:
    counts = sorted({d["episodes"] for d in documents})
    steps = sorted({d["max_steps"] for d in documents})
    return f"{'/'.join(map(str, counts))} runs per cell, ≤ {'/'.join(map(str, steps))} steps"


def figure_goals(documents: Sequence[dict]):
    """Paper Fig. 5: success per goal area, lattice and pachinko."""
    methods = methods_of(documents)
    fig, axes = plt.subplots(1, 2, figsize=(12, 5.0))
    for ax, experiment in zip(axes, ("lattice", "pachinko")):
        docs = _of(documents, experiment)
        if not docs:
            _empty(ax, f"no {experiment} cells")
            continue
        _success_bars(
            ax,
            docs,
            methods,
            f"{experiment}: {docs[0]['sheep']} sheep, {_episodes_note(docs)}",
            "goal area",
            PAPER_LATTICE if experiment == "lattice" else None,
        )
    fig.suptitle("Fig. 5 — success rate per goal area (black-edged diamonds, stars: the paper's numbers)")
    fig.tight_layout()
    return fig


def figure_perturbed(documents: Sequence[dict]):
    """Paper Fig. 6: success per gap variant on perturbed maps, per sheep count."""
    docs = _of(documents, "perturbed")
    counts = sorted({d["sheep"] for d in docs}) or [7, 8]
    methods = methods_of(documents)
    fig, axes = plt.subplots(1, len(counts), figsize=(6 * len(counts), 5.0), squeeze=False)
    for ax, sheep in zip(axes[0], counts):
        part = _of(docs, "perturbed", sheep)
        if not part:
            _empty(ax, "no perturbed cells")
            continue
        _success_bars(ax, part, methods, f"perturbed three-layer, {sheep} sheep, {_episodes_note(part)}", "gaps")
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
    docs = _of(documents, experiment)
    methods = methods_of(docs) if docs else []
    fig, axes = plt.subplots(1, 5, figsize=(20, 3.8))
    if not docs:
        for ax in axes:
            _empty(ax, f"no {experiment} cells")
        return fig
    xs = _x_values(docs)
    positions = xs if _numeric(xs) else list(range(len(xs)))
    cells = _by(docs, "x_value", "method")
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
        f"{_episodes_note(docs)}{note}",
        fontsize=10,
    )
    fig.tight_layout()
    return fig


def figure_quality(documents: Sequence[dict]):
    """Paper Fig. 10: control quality on goal maps and perturbed maps (mean ± std over successes)."""
    docs = [d for d in documents if d["experiment"] in ("lattice", "pachinko", "perturbed")]
    methods = methods_of(docs) if docs else []
    fig, axes = plt.subplots(4, 1, figsize=(13, 12), sharex=True)
    if not docs:
        for ax in axes:
            _empty(ax, "no goal-map or perturbed cells")
        return fig
    conditions = []
    for d in docs:
        if d["condition"] not in conditions:
            conditions.append(d["condition"])
    cells = _by(docs, "condition", "method")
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
    documents = _in_order(documents)
    figures = {"fig5_goals": figure_goals(documents), "fig6_perturbed": figure_perturbed(documents)}
    for number, (experiment, stem) in enumerate(SWEEPS, start=7):
        figures[stem] = figure_sweep(documents, experiment, number)
    figures["fig10_quality"] = figure_quality(documents)
    return figures


# --------------------------------------------------------------------------------------
# markdown


def _rate(d: dict | None) -> str:
    if d is None:
        return "–"
    lo, hi = d["success_ci95"]
    return f"{d['success_rate']:.2f} [{lo:.2f}, {hi:.2f}]"


def _mean(d: dict | None, key: str, digits: int = 0) -> str:
    if d is None or d.get(key) is None or (isinstance(d[key], float) and math.isnan(d[key])):
        return "–"
    return f"{d[key]:.{digits}f}"


def _table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines


def _success_table(
    docs: Sequence[dict], methods: Sequence[str], paper: dict | None = None, paper_note: str | None = None
) -> list[str]:
    conditions = []
    for d in docs:
        if d["condition"] not in conditions:
            conditions.append(d["condition"])
    cells = _by(docs, "condition", "method")
    header = ["condition"] + [f"{PAPER_NAMES.get(m, m)} (ours)" for m in methods]
    if paper:
        header += [f"{PAPER_NAMES[m]} (paper)" for m in paper]
    elif paper_note:
        header += ["paper"]
    rows = []
    for c in conditions:
        row = [c] + [_rate(cells.get((c, m))) for m in methods]
        if paper:
            x = next(d["x_value"] for d in docs if d["condition"] == c)
            row += [f"{values[int(x) - 1]:.2f}" if 0 < int(x) <= len(values) else "–" for values in paper.values()]
        elif paper_note:
            row.append(paper_note)
        rows.append(row)
    return _table(header, rows)


def _quality_table(docs: Sequence[dict], methods: Sequence[str]) -> list[str]:
    header = ["cell", "steps", "path (m)", "max radius (m)", "energy (m/s)"]
    rows = []
    for method in methods:
        for d in docs:
            if d["method"] != method:
                continue
            rows.append(
                [
                    d["cell"],
                    _mean(d, "mean_completion_steps"),
                    _mean(d, "mean_path_length_m", 1),
                    _mean(d, "mean_max_radius_m", 2),
                    _mean(d, "mean_energy_per_s", 2),
                ]
            )
    return _table(header, rows)


def _parameters(documents: Sequence[dict]) -> list[str]:
    rows = []
    for experiment in ("lattice", "pachinko", "perturbed", "fear", "alignment", "separation-cohesion"):
        docs = _of(documents, experiment)
        if not docs:
            continue
        first = docs[0]
        values = ", ".join(str(v) for v in _x_values(docs))
        coefficients = "; ".join(sorted({d["coefficients"] for d in docs}))
        if experiment in SWEPT_SHORT_NAMES:  # the swept coefficient(s) differ per cell: say so once
            swept = SWEPT_SHORT_NAMES[experiment]
            coefficients = ", ".join(
                f"{name} swept" if name in swept else f"{name} {value}"
                for name, value in (part.split(" ", 1) for part in first["coefficients"].split(", "))
            )
        seeds = f"{first['seed']}..{first['seed'] + first['episodes'] - 1}"
        if first.get("map_seed") is not None:
            seeds += f", maps from map_seed {first['map_seed']}"
        rows.append(
            [
                experiment,
                f"{first['x_name']}: {values}",
                "/".join(str(s) for s in sorted({d["sheep"] for d in docs})),
                coefficients,
                _episodes_note(docs),
                seeds,
            ]
        )
    return _table(["experiment", "values", "sheep", "coefficients", "runs, limit", "episode seeds"], rows)


GROUP_TITLES = {1: "goal areas", 2: "perturbed three-layer maps", 3: "robustness sweeps"}
# What a viewer picture shows: the recordings' default blueprint (herdflow.record.rrd),
# its time cursor on the last step. Checked by eye on the pictures of every group.
VIEWER_CAPTION = (
    "The recording's default blueprint at its last step. Left: the world view of episode 000 "
    "(tabs for the other episodes and one with all of them): the map's obstacles (orange), "
    "the goal (green circle) and the start (blue circle), the sheep (white points), the shepherd "
    "(red), the flock's centre and bounding circle (yellow) and the trails of the last "
    "`record.trail_steps` steps (sheep grey, shepherd red). "
    "Right: the events log (each episode's seed and sheep count, then its success or "
    "termination cause). Below: distance to the goal and flock radius of every episode over time."
)


@dataclass(frozen=True)
class ReportParams:
    """The report stage's own settings (``params.yaml: report``).

    :param screenshots: embed one headless viewer picture per experiment group (needs a
        Vulkan driver; without one the report says why and is written all the same)
    :param methods: the picture shows a cell of the first of these with a recording
    :param window_size: the viewer's window, ``WIDTHxHEIGHT``
    """

    screenshots: bool = True
    methods: tuple = ("complex-rule", "simple-rule", "dqn", "field-flow", "strombom")
    window_size: str = "1200x800"

    @classmethod
    def from_dict(cls, data: dict | None, source: str = "params.yaml") -> "ReportParams":
        """From the ``report`` mapping; unknown keys and wrong types raise :class:`ParamsError`."""
        from herdflow.errors import ParamsError
        from herdflow.params import dataclass_from_section

        params = dataclass_from_section(cls, data, source, "report")
        if not isinstance(params.screenshots, bool):
            raise ParamsError(source, "report.screenshots", f"expected true or false, got {params.screenshots!r}")
        if not isinstance(params.methods, (list, tuple)) or not all(isinstance(m, str) for m in params.methods):
            raise ParamsError(source, "report.methods", "expected a list of method names")
        if not isinstance(params.window_size, str):
            raise ParamsError(source, "report.window_size", "expected WIDTHxHEIGHT, e.g. 1200x800")
        return cls(params.screenshots, tuple(params.methods), params.window_size)


@dataclass(frozen=True)
class ViewerPicture:
    """One experiment group's picture of the Rerun viewer, as the report embeds it.

    :param group: the experiment group (1, 2, 3)
    :param cell: the cell whose recording is shown
    :param recording: the recording's path as the reader should open it
    :param image: the PNG's file name (relative to the report), or None when there is none
    :param problem: why there is no picture (e.g. the viewer found no Vulkan driver)
    """

    group: int
    cell: str
    recording: str
    image: str | None = None
    problem: str | None = None


def pick_recordings(
    documents: Sequence[dict], methods: Sequence[str], has_recording: Callable[[dict], bool]
) -> dict[int, dict]:
    """One cell per experiment group for its viewer picture.

    The group's first experiment (report order) that has a recorded cell of the first of
    ``methods`` that has any; its first cell in report order.

    :param methods: preferred methods, best first
    :param has_recording: whether a cell document's recording exists
    :returns: the chosen cell document per group number
    """
    chosen: dict[int, dict] = {}
    ordered = _in_order(documents)
    for group in sorted({int(d["group"]) for d in ordered}):
        in_group = [d for d in ordered if int(d["group"]) == group and has_recording(d)]
        for method in methods:
            candidates = [d for d in in_group if d["method"] == method]
            if candidates:
                chosen[group] = candidates[0]
                break
    return chosen


def _viewer_section(pictures: Sequence[ViewerPicture]) -> list[str]:
    lines = [
        "## The recordings in the viewer (one per experiment group)",
        "",
        "Every cell's episodes are recorded (`data/eval/<experiment>-<method>/recordings/<cell>.rrd`); "
        "open one with `herdflow view FILE.rrd`. These pictures are the real Rerun viewer, run without "
        "a screen (`herdflow view FILE.rrd --screenshot OUT.png`).",
        "",
        VIEWER_CAPTION,
        "",
    ]
    for picture in pictures:
        title = f"Group {picture.group} ({GROUP_TITLES.get(picture.group, 'experiments')}): `{picture.cell}`"
        lines += [f"### {title}", ""]
        if picture.image is not None:
            lines += [f"![{picture.cell} in the Rerun viewer]({picture.image})", ""]
        else:
            lines += [f"_No picture: {picture.problem}_", ""]
        lines += [f"Recording: `{picture.recording}`", ""]
    return lines


WHAT_DIFFERS = [
    "- **The sheep** are the force model of the authors' simulator (jmlien/shepherding): fear first, "
    "then damping, a forward-ray obstacle force, separation, alignment and cohesion filling a 30 N "
    "budget in that order, 0.43 m bodies that only push apart while they touch, explicit Euler, a "
    "Gaussian start with random 1 m/s headings, no behaviour noise. The coefficients are the paper's "
    "(fear 10, alignment 10, 6 m view and fear range), not the authors' example files' (fear 15, "
    "alignment 3, 5 m).",
    "- **The maps**: pachinko is the authors' map (goal 1 is theirs; goals 2-5 are ours, along the "
    "walls). The authors' code has no lattice and no three-layer map: ours are read off the paper's "
    "figures.",
    "- **The rule shepherds** follow the authors' simple rule and the paper's description of the "
    "complex rule, on a roadmap that always connects start and goal (the authors' 80-node roadmap is "
    "often disconnected on the three-layer map). The shepherd's speed is capped at 15 m/s, about "
    "what the authors' uncapped 15 N pull reaches.",
    "- **Step limits** of the lattice goals are ours, derived as the paper says, from the simple rule: "
    "its mean success time per goal, rounded up to 500 steps (`eval.lattice.max_steps`).",
    "- **The learned shepherd** (DRL+PF) is trained for minutes on a CPU, where the paper trained about "
    "20 hours on a GPU; its row shows what that budget buys.",
]
"""The report's list of the ways this reproduction departs from the paper's setup."""


def figure_learning_curve(curve: Sequence[dict]):
    """Success and mean return on held-out seeds against agent steps and against wall time."""
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(10, 6), constrained_layout=True)
    for column, (x_key, x_label) in enumerate((("timesteps", "agent steps"), ("wall_s", "wall time (s)"))):
        x = [float(row[x_key]) for row in curve]
        for row_index, (y_key, y_label) in enumerate(
            (("success_rate", "success (held-out seeds)"), ("mean_reward", "mean return"))
        ):
            ax = axes[row_index][column]
            ax.plot(x, [float(row[y_key]) for row in curve], marker="o", color=METHOD_COLOURS["dqn"])
            ax.set_xlabel(x_label)
            ax.set_ylabel(y_label)
            ax.grid(alpha=0.3)
    fig.suptitle("train: learning curve (step 0 = after pre-training on the demonstrations)")
    return fig


def _learner_section(training: dict | None, curve: Sequence[dict], ablation: Sequence[dict]) -> list[str]:
    """How the model of the DRL+PF rows was trained, and the ablation at equal wall-clock budget."""
    lines = ["## The learned shepherd (DRL+PF)", ""]
    if training:
        demos = training.get("demonstrations") or {}
        stage = training.get("stage") or {}
        lines += [
            f"The model of the DRL+PF rows: preset `{training.get('preset', 'default')}`, "
            f"{training.get('timesteps')} agent steps in {training.get('wall_s')} s "
            f"({training.get('agent_steps_per_s')} agent steps/s while learning, on {training.get('device')}), "
            f"{training.get('pretrain_steps', 0)} pre-training steps on "
            f"{demos.get('transitions', 0)} demonstration transitions "
            f"({demos.get('episodes', 0)} episodes of `{demos.get('source', 'none')}`), "
            f"rule labels on its own transitions: `{stage.get('expert', 'none')}`. "
            f"Last evaluation on held-out seeds of the training env: success "
            f"{training.get('final_eval_success_rate')}, mean return {training.get('final_eval_mean_reward')}.",
            "",
        ]
    else:
        lines += ["(no training summary found)", ""]
    if curve:
        lines += ["![learning curve](learning_curve.png)", ""]
    if ablation:
        header = list(ablation[0])
        lines += [
            "### Ablation at equal wall-clock budget",
            "",
            "Each row trained with the same `train.budget_s` on the same 2-core machine, then was "
            "evaluated on held-out perturbed three-layer maps with 7 sheep "
            "(`docs/ablation/run.sh`; the table is `docs/ablation.csv`, discussed in `docs/learning.md`).",
            "",
        ]
        lines += _table(header, ([str(row.get(k, "")) for k in header] for row in ablation)) + [""]
    return lines


def report_markdown(
    documents: Sequence[dict],
    figure_files: Sequence[str],
    pictures: Sequence[ViewerPicture] = (),
    training: dict | None = None,
    curve: Sequence[dict] = (),
    ablation: Sequence[dict] = (),
) -> str:
    """The report: our numbers and the paper's side by side, the parameters, how to re-run.

    :param documents: every cell document
    :param figure_files: the figure file names, in order (relative to the report)
    :param pictures: the viewer pictures (none: no such section)
    :param training: the train stage's ``train.json`` (None: not shown)
    :param curve: its learning-curve rows (``learning_curve.png`` is then linked)
    :param ablation: rows of the learner's ablation table
    """
    documents = _in_order(documents)
    methods = methods_of(documents)
    scales = sorted({d.get("scale", "?") for d in documents})
    seconds = sum(d.get("worker_seconds", 0.0) for d in documents)
    cpu = sum(d.get("cpu_seconds", 0.0) for d in documents)
    lines = [
        "# herdflow evaluation report",
        "",
        f"Scale: **{', '.join(scales)}** (`eval.scale`; `paper` = the paper's run counts and limits). "
        f"Methods: {', '.join(PAPER_NAMES.get(m, m) for m in methods)}. "
        f"{len(documents)} cells, {sum(d['episodes'] for d in documents)} episodes, "
        f"{seconds / 60:.1f} worker-minutes of rollouts ({cpu / 60:.1f} CPU-minutes).",
        "",
        "Success rates are shown as rate [95 % Wilson interval]; means are over successful runs only. "
        "The paper's numbers are from Zhi & Lien (IROS 2022); the paper's "
        "DRL+PF is our `dqn` method"
        + ("" if "dqn" in methods else " (no dqn cells in this evaluation)")
        + f"; {PAPER_PRIOR}. field-flow (no shepherd: the sheep follow the optimised field, fear off) is "
        "the surrogate's reference row, so it does not react to the fear sweep.",
        "",
    ]
    lines += ["## What differs from the paper", ""] + WHAT_DIFFERS + [""]
    lines += ["## Parameters", ""] + _parameters(documents) + [""]

    goal_docs = _of(documents, "lattice")
    lines += ["## Group 1 — goal areas (paper Fig. 5)", ""]
    if goal_docs:
        lines += ["### Lattice", ""] + _success_table(goal_docs, methods, PAPER_LATTICE) + [""]
    pachinko = _of(documents, "pachinko")
    if pachinko:
        lines += (
            ["### Pachinko", ""] + _success_table(pachinko, methods, paper_note="(the paper gives no number)") + [""]
        )
    perturbed = _of(documents, "perturbed")
    lines += ["## Group 2 — perturbed three-layer maps (paper Fig. 6)", ""]
    for sheep in sorted({d["sheep"] for d in perturbed}):
        part = _of(perturbed, "perturbed", sheep)
        lines += (
            [f"### {sheep} sheep", ""]
            + _success_table(part, methods, paper_note=PAPER_PERTURBED.get(sheep, "–"))
            + [""]
        )
    lines += ["## Group 3 — robustness on the six-fence three-layer map (paper Figs. 7–10)", ""]
    for experiment, _stem in SWEEPS:
        docs = _of(documents, experiment)
        if docs:
            note = PAPER_FEAR if experiment == "fear" else "(the paper gives no number)"
            lines += [f"### {experiment} ({docs[0]['sheep']} sheep)", ""]
            lines += _success_table(docs, methods, paper_note=note) + [""]
    if training or curve or ablation:
        lines += _learner_section(training, curve, ablation)
    lines += ["## Control quality (means over successful runs)", ""]
    lines += _quality_table(documents, methods) + [""]
    lines += ["## Figures", ""] + [f"![{name}]({name})" for name in figure_files] + [""]
    if pictures:
        lines += _viewer_section(pictures)
    lines += [
        "## Re-running",
        "",
        "- One (experiment, method) stage: `dvc repro evaluate@<experiment>-<method>`, "
        "e.g. `dvc repro evaluate@lattice-complex-rule`; the learned shepherd: "
        "`dvc repro evaluate-dqn@<experiment>`; then `dvc repro report`.",
        "- One cell alone (outside DVC, same numbers): `herdflow evaluate --cell <cell>`, "
        "e.g. `herdflow evaluate --cell "
        + (documents[0]["cell"] if documents else "lattice-goal1-complex-rule")
        + "`.",
        "- One group: `herdflow evaluate --group 1` (or an experiment name).",
        "- The paper's scale: `dvc exp run -S eval.scale=paper` (50 tests per goal, 200 per perturbed "
        "variant, 11 000 steps); fewer runs for one experiment: `dvc exp run -S eval.lattice.episodes=10` "
        "re-runs only the lattice stages.",
        "- Per-cell metrics: `data/eval/<experiment>-<method>/cells/<cell>.json`; `dvc metrics show` "
        "lists every success rate.",
        "",
    ]
    return "\n".join(lines)
