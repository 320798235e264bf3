"""report.md: the paper's numbers beside ours, the parameters used, the learner, the viewer.

Input: the cell documents ``herdflow evaluate`` writes (as a list of dicts), the training
runs' summaries, their learning-curve rows, the ablation rows and the viewer pictures, all
read by the caller; output: the report's markdown text. What the report says of the
pipeline around it (where its files lie, how to re-run it) is the caller's
(:class:`PipelineText`): nothing here reads or writes files.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from herdflow.evaluate.report import (
    FRAMES_SUFFIX,
    PAPER_COLUMNS,
    PAPER_FEAR,
    PAPER_LATTICE,
    PAPER_NAMES,
    PAPER_PERTURBED,
    PAPER_PRIOR,
    SWEEPS,
    SWEPT_SHORT_NAMES,
    documents_by,
    documents_of,
    episodes_note,
    in_order,
    methods_of,
    x_values,
)
from herdflow.shepherds import LEARNED_METHODS
from herdflow.words import counted


@dataclass(frozen=True)
class PipelineText:
    """What the report says of the pipeline that made it: where its files lie, how to re-run it.

    :param recordings: the viewer section's opening paragraph ("": none)
    :param run_folders: the line above the table of several training runs; ``{runs}``
        stands for how many (e.g. ``3 training runs``)
    :param ablation: the ablation table's opening paragraph ("": none)
    :param rerunning: the lines of the section ``Re-running``; ``{cell}`` stands for one
        cell of the report (none: no such section)
    """

    recordings: str = ""
    run_folders: str = "{runs}:"
    ablation: str = ""
    rerunning: tuple[str, ...] = ()


def _rate(d: dict | None) -> str:
    """A cell's success: ``rate [Wilson interval]``; several models' runs: their mean with the
    lowest and highest run, ``0.74 (0.70-0.78, 3 seeds)`` (each run: :func:`_seed_table`)."""
    if d is None:
        return "–"
    if d.get("seed_count", 1) > 1:
        return (
            f"{d['success_rate']:.2f} ({d['success_rate_min']:.2f}-{d['success_rate_max']:.2f}, "
            f"{d['seed_count']} seeds)"
        )
    lo, hi = d["success_ci95"]
    return f"{d['success_rate']:.2f} [{lo:.2f}, {hi:.2f}]"


def _seed_table(docs: Sequence[dict]) -> list[str]:
    """Each training run's success per cell (rate [Wilson interval]), for the cells several
    runs played ([] when none did)."""
    seeded = [d for d in docs if d.get("seed_count", 1) > 1]
    if not seeded:
        return []
    runs: list[str] = []
    for d in seeded:
        runs += [b["run"] for b in d["seeds"] if b["run"] not in runs]
    rows = []
    for d in seeded:
        blocks = {b["run"]: b for b in d["seeds"]}
        rows.append(
            [d["condition"], PAPER_NAMES.get(d["method"], d["method"]), _model_of(d)]
            + [_rate(blocks.get(run)) for run in runs]
        )
    return (
        ["Each training run's success on the same episodes (rate [95 % Wilson interval]):", ""]
        + _table(["condition", "method", "model", *runs], rows)
        + [""]
    )


def _model_of(document: dict) -> str:
    """The model whose runs played a cell: ``<model>`` of its first run's ``<model>/seed-<n>/model.zip``
    (``<model>-frames`` for the distilled frames models of ``dqn-frames``)."""
    path = Path(document["seeds"][0].get("model") or "")
    name = path.parent.parent.name if path.parent.name.startswith("seed-") else str(path)
    return f"{name}{FRAMES_SUFFIX}" if document.get("method") == "dqn-frames" else name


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
    cells = documents_by(docs, "condition", "method")
    header = ["condition"] + [f"{PAPER_NAMES.get(m, m)} (ours)" for m in methods]
    if paper:
        header += [f"{PAPER_COLUMNS.get(m, PAPER_NAMES[m])} (paper)" for m in paper]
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
        docs = documents_of(documents, experiment)
        if not docs:
            continue
        first = docs[0]
        values = ", ".join(str(v) for v in x_values(docs))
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
                episodes_note(docs),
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
    ordered = in_order(documents)
    for group in sorted({int(d["group"]) for d in ordered}):
        in_group = [d for d in ordered if int(d["group"]) == group and has_recording(d)]
        for method in methods:
            candidates = [d for d in in_group if d["method"] == method]
            if candidates:
                chosen[group] = candidates[0]
                break
    return chosen


def viewer_section(pictures: Sequence[ViewerPicture], intro: str = "") -> list[str]:
    """The section of the viewer pictures, one per experiment group.

    :param intro: its opening paragraph (where the recordings are; "": none)
    """
    lines = ["## The recordings in the viewer (one per experiment group)", ""]
    if intro:
        lines += [intro, ""]
    lines += [VIEWER_CAPTION, ""]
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
    "20 hours on a GPU; its row shows what that budget buys. The pipeline's recipe sees the "
    "flock's geometry as 44 numbers (`env.observation.kind: state`, docs/env.md), not the paper's frames, and "
    "learns with the complex rule's labels on its own states: `DRL+PF (state)`. `DRL+PF (frames, distilled)` "
    "sees the paper's frames with the paper's network, and learned by fitting the state model's Q-values on "
    "its own states (the distill stage), not by RL; the paper's learner is a params file of its own "
    "(docs/method.md).",
]
"""The report's list of the ways this reproduction departs from the paper's setup."""


def kept_model(run: dict) -> dict:
    """The kept model's entry of a run's summary (``train.keep``): ``model`` in a summary that
    names no model, else ``kept`` ({} when absent: a summary written before train.keep)."""
    for key in ("kept", "model"):
        if isinstance(run.get(key), dict):
            return run[key]
    return {}


def _model_name(run: dict) -> str:
    """A run's model name (``model`` as a string, or the kept model's ``name``; ``dqn`` for a
    summary without one)."""
    if isinstance(run.get("model"), str):
        return run["model"]
    return str(kept_model(run).get("name", "dqn"))


def _run_paragraph(training: dict, intro: str = "The model of the DRL+PF rows") -> str:
    """One training run's summary in a sentence or three."""
    demos = training.get("demonstrations") or {}
    stage = training.get("stage") or {}
    nodes = stage.get("expert_roadmap_nodes")  # None: the labelling rule plans on the rules' own roadmap
    roadmap = f" on a {nodes}-node roadmap" if nodes else ""
    kept = kept_model(training)
    chosen = (
        f" The rows' model is the {kept.get('keep')} one (`train.keep`): {kept.get('timesteps')} agent steps, "
        f"success {kept.get('eval_success_rate')} and mean return {kept.get('eval_mean_reward')} on those episodes."
        if kept
        else ""
    )
    return (
        f"{intro}: the `{training.get('observation', 'frames')}` observation, "
        f"{training.get('timesteps')} agent steps on {training.get('device')}, "
        f"{training.get('pretrain_steps', 0)} pre-training steps on "
        f"{demos.get('transitions', 0)} demonstration transitions "
        f"({counted(demos.get('episodes', 0), 'episode')} of `{demos.get('source', 'none')}`), "
        f"rule labels on its own transitions: `{stage.get('expert', 'none')}`{roadmap}. "
        f"Last evaluation on held-out seeds of the training env: success "
        f"{training.get('final_eval_success_rate')}, mean return {training.get('final_eval_mean_reward')}."
        f"{chosen}"
    )


def _runs_table(runs: Sequence[dict]) -> list[str]:
    """One row per training run: what ended it, how far it got, its last and kept evaluation."""
    rows = []
    for run in runs:
        kept = kept_model(run)
        stage = run.get("stage") or {}
        rows.append(
            [
                f"`{_model_name(run)}`",
                str(run.get("seed", "–")),
                f"`{run.get('observation', 'frames')}`",
                str(run.get("timesteps")),
                str(run.get("stopped_by", "–")),
                f"`{stage.get('expert', 'none')}`",
                str(run.get("final_eval_success_rate")),
                f"{kept.get('keep')}: {kept.get('timesteps')} steps, {kept.get('eval_success_rate')}" if kept else "–",
            ]
        )
    header = ["model", "seed", "observation", "agent steps", "stopped by", "labels", "last eval", "kept"]
    return _table(header, rows)


def models_note(runs: Sequence[dict], documents: Sequence[dict]) -> list[str]:
    """The report's header lines on the learned shepherd's models: how many training runs
    (seeds) each has, which experiments it played, and what ended each run; a run its
    wall-clock cap stopped is said to be a different model. [] when there is no model."""
    served: dict[str, list[str]] = {}
    seeds_of: dict[str, int] = {}
    for d in documents:
        if d["method"] in LEARNED_METHODS and d.get("seeds"):
            model = _model_of(d)
            if d["experiment"] not in served.setdefault(model, []):
                served[model].append(d["experiment"])
            seeds_of[model] = max(seeds_of.get(model, 0), d.get("seed_count", 1))
    by_model: dict[str, list[dict]] = {}
    for run in runs:
        by_model.setdefault(_model_name(run), []).append(run)
    if not by_model and not served:
        return []
    parts = []
    for model in list(by_model) + [m for m in served if m not in by_model]:
        own = by_model.get(model, [])
        count = len(own) or seeds_of.get(model, 0)
        stops = ", ".join(f"seed {r.get('seed', '?')}: {r.get('stopped_by', '?')}" for r in own)
        where = f", evaluated on {', '.join(served[model])}" if model in served else ""
        parts.append(f"`{model}` {counted(count, 'seed')}{where}" + (f" (stopped by: {stops})" if stops else ""))
    lines = [
        "DRL+PF models (training runs of one model differ only by their seed; a DRL+PF cell gives their "
        "mean and spread, each run's value in the table below its group): " + "; ".join(parts) + "."
    ]
    capped = [r for r in runs if r.get("stopped_by") == "budget_s"]
    if capped:
        names = ", ".join(f"`{_model_name(r)}` seed {r.get('seed', '?')}" for r in capped)
        lines += [
            "",
            f"**{names} stopped at the wall-clock cap (`train.budget_s`)**, not at `train.timesteps`: "
            "how far such a run got depends on the machine's speed, so it is a different model from a run "
            "that reached its step count: compare its rows with the other seeds' with care.",
        ]
    return lines + [""]


def learner_section(
    training: dict | Sequence[dict] | None,
    curve: Sequence[dict],
    ablation: Sequence[dict],
    pipeline: PipelineText = PipelineText(),
) -> list[str]:
    """How the models of the DRL+PF rows were trained, and the ablation at equal wall-clock budget.

    :param training: the runs' summaries (one ``train.json`` each), or one run's summary
    :param curve: their learning-curve rows (``learning_curve.png`` is then linked)
    :param ablation: rows of the learner's ablation table
    :param pipeline: what the section says of the runs' folders and the ablation's script
    """
    runs = [training] if isinstance(training, dict) else list(training or [])
    lines = ["## The learned shepherd (DRL+PF)", ""]
    if len(runs) == 1:
        lines += [_run_paragraph(runs[0]), ""]
    elif runs:
        lines += [pipeline.run_folders.format(runs=counted(len(runs), "training run")), ""]
        lines += _runs_table(runs) + [""]
        first = runs[0]
        lines += [_run_paragraph(first, f"The first run (`{_model_name(first)}` seed {first.get('seed', '?')})"), ""]
    else:
        lines += ["(no training summary found)", ""]
    if curve:
        lines += ["![learning curve](learning_curve.png)", ""]
    if ablation:
        header = list(ablation[0])
        lines += ["### Ablation at equal wall-clock budget", ""]
        if pipeline.ablation:
            lines += [pipeline.ablation, ""]
        lines += _table(header, ([str(row.get(k, "")) for k in header] for row in ablation)) + [""]
    return lines


def _header(documents: Sequence[dict], methods: Sequence[str]) -> list[str]:
    """The report's title and opening paragraphs: what was run, how to read the numbers."""
    scales = sorted({d.get("scale", "?") for d in documents})
    return [
        "# herdflow evaluation report",
        "",
        f"Scale: **{', '.join(scales)}** (`eval.scale`; `paper` = the paper's run counts and limits). "
        f"Methods: {', '.join(PAPER_NAMES.get(m, m) for m in methods)}. "
        f"{counted(len(documents), 'cell')}, {counted(sum(d['episodes'] for d in documents), 'episode')}.",
        "",
        "Success rates are shown as rate [95 % Wilson interval]; a DRL+PF cell that several training runs "
        "played as their mean (lowest-highest run, how many seeds); means are over successful runs only. "
        "The paper's numbers are from Zhi & Lien (IROS 2022); the paper's "
        "DRL+PF learns on its pixel-blob frames: our `dqn-frames` method (a frames model distilled from the "
        "state model), while `dqn` is the state model itself, which sees the flock's geometry as numbers"
        + ("" if any(m in methods for m in LEARNED_METHODS) else " (no learned cells in this evaluation)")
        + f"; {PAPER_PRIOR}. field-flow (no shepherd: the sheep follow the optimised field, fear off) is "
        "the surrogate's reference row, so it does not react to the fear sweep.",
        "",
    ]


def _groups(documents: Sequence[dict], methods: Sequence[str]) -> list[str]:
    """The success tables of the three experiment groups (paper Figs. 5–10), each with its
    table of every training run's success where several played."""
    goal_docs = documents_of(documents, "lattice")
    lines = ["## Group 1 — goal areas (paper Fig. 5)", ""]
    if goal_docs:
        lines += ["### Lattice", ""] + _success_table(goal_docs, methods, PAPER_LATTICE) + [""]
    pachinko = documents_of(documents, "pachinko")
    if pachinko:
        lines += (
            ["### Pachinko", ""] + _success_table(pachinko, methods, paper_note="(the paper gives no number)") + [""]
        )
    lines += _seed_table(goal_docs + pachinko)
    perturbed = documents_of(documents, "perturbed")
    lines += ["## Group 2 — perturbed three-layer maps (paper Fig. 6)", ""]
    for sheep in sorted({d["sheep"] for d in perturbed}):
        part = documents_of(perturbed, "perturbed", sheep)
        lines += (
            [f"### {sheep} sheep", ""]
            + _success_table(part, methods, paper_note=PAPER_PERTURBED.get(sheep, "–"))
            + [""]
        )
    lines += _seed_table(perturbed)
    lines += ["## Group 3 — robustness on the six-fence three-layer map (paper Figs. 7–10)", ""]
    for experiment, _stem in SWEEPS:
        docs = documents_of(documents, experiment)
        if docs:
            note = PAPER_FEAR if experiment == "fear" else "(the paper gives no number)"
            lines += [f"### {experiment} ({docs[0]['sheep']} sheep)", ""]
            lines += _success_table(docs, methods, paper_note=note) + [""]
    lines += _seed_table([d for experiment, _stem in SWEEPS for d in documents_of(documents, experiment)])
    return lines


def report_markdown(
    documents: Sequence[dict],
    figure_files: Sequence[str],
    pictures: Sequence[ViewerPicture] = (),
    training: dict | Sequence[dict] | None = None,
    curve: Sequence[dict] = (),
    ablation: Sequence[dict] = (),
    pipeline: PipelineText = PipelineText(),
) -> str:
    """The report: our numbers and the paper's side by side, the parameters, how to re-run.

    :param documents: every cell document
    :param figure_files: the figure file names, in order (relative to the report)
    :param pictures: the viewer pictures (none: no such section)
    :param training: the training runs' summaries (``train.json`` of each), or one run's
        (None or []: not shown)
    :param curve: its learning-curve rows (``learning_curve.png`` is then linked)
    :param ablation: rows of the learner's ablation table
    :param pipeline: what the report says of the pipeline around it
    """
    documents = in_order(documents)
    methods = methods_of(documents)
    lines = _header(documents, methods)
    runs = [training] if isinstance(training, dict) else list(training or [])
    lines += models_note(runs, documents)
    lines += ["## What differs from the paper", ""] + WHAT_DIFFERS + [""]
    lines += ["## Parameters", ""] + _parameters(documents) + [""]
    lines += _groups(documents, methods)
    if runs or curve or ablation:
        lines += learner_section(training, curve, ablation, pipeline)
    lines += ["## Control quality (means over successful runs)", ""]
    lines += _quality_table(documents, methods) + [""]
    lines += ["## Figures", ""] + [f"![{name}]({name})" for name in figure_files] + [""]
    if pictures:
        lines += viewer_section(pictures, pipeline.recordings)
    if pipeline.rerunning:
        example = documents[0]["cell"] if documents else "lattice-goal1-complex-rule"
        lines += ["## Re-running", ""] + [line.format(cell=example) for line in pipeline.rerunning] + [""]
    return "\n".join(lines)
