"""A folder of evaluated cells summed up, and a rollout's terminal table.

:func:`folder_metrics` is the mapping of a folder's ``metrics.json`` (what ``dvc metrics``
compares), :func:`summary_columns` and :func:`summary_rows` its ``summary.csv`` (one row per
cell, for ``dvc plots`` and the report), :func:`rollout_table` what ``herdflow rollout``
prints. The caller writes them: nothing here reads or writes files, and nothing imports
numba (the command line imports this module at every start).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from herdflow.words import counted

SUMMARY_COLUMNS = (
    "cell",
    "experiment",
    "group",
    "method",
    "condition",
    "x_name",
    "x_value",
    "sheep",
    "episodes",
    "successes",
    "success_rate",
    "ci95_low",
    "ci95_high",
    "mean_completion_steps",
    "std_completion_steps",
    "mean_path_length_m",
    "std_path_length_m",
    "mean_max_radius_m",
    "std_max_radius_m",
    "mean_energy_per_s",
    "std_energy_per_s",
)
# After SUMMARY_COLUMNS in a folder of several models' cells: then one success_rate_<run> per run.
SEED_COLUMNS = ("seed_count", "success_rate_min", "success_rate_max")


def summary_columns(documents: Sequence[dict]) -> list[str]:
    """summary.csv's columns: :data:`SUMMARY_COLUMNS`, and where the cells were played by
    models' runs (dqn) :data:`SEED_COLUMNS` and ``success_rate_<run>`` of every run."""
    runs: list[str] = []
    for doc in documents:
        runs += [run for run in doc.get("seed_success_rates", {}) if run not in runs]
    if not runs:
        return list(SUMMARY_COLUMNS)
    return [*SUMMARY_COLUMNS, *SEED_COLUMNS, *(f"success_rate_{run}" for run in runs)]


def summary_row(document: dict) -> dict:
    """One summary.csv row from a cell document."""
    lo, hi = document["success_ci95"]
    row = {key: document.get(key) for key in (*SUMMARY_COLUMNS, *SEED_COLUMNS)}
    row.update({"ci95_low": lo, "ci95_high": hi})
    row.update({f"success_rate_{run}": rate for run, rate in document.get("seed_success_rates", {}).items()})
    return row


def summary_rows(documents: Sequence[dict]) -> list[dict]:
    """summary.csv's rows, one per cell document, a missing value (None, NaN) as ``""``."""
    return [
        {k: ("" if v is None or (isinstance(v, float) and math.isnan(v)) else v) for k, v in summary_row(doc).items()}
        for doc in documents
    ]


def folder_metrics(documents: Sequence[dict]) -> dict[str, dict]:
    """metrics.json's mapping: each condition's success rate, 95 % Wilson bounds and episode
    count; where several models' runs played the cell, also their count, lowest and highest
    rate and each run's rate (the rate above is their mean)."""
    metrics = {}
    for doc in documents:
        lo, hi = doc["success_ci95"]
        metrics[doc["condition"]] = {
            "success_rate": doc["success_rate"],
            "ci95_low": lo,
            "ci95_high": hi,
            "episodes": doc["episodes"],
        }
        if "seed_success_rates" in doc:  # several models' runs: the mean above, each run here
            metrics[doc["condition"]].update(
                {
                    "seed_count": doc["seed_count"],
                    "success_rate_min": doc["success_rate_min"],
                    "success_rate_max": doc["success_rate_max"],
                    "per_seed": dict(doc["seed_success_rates"]),
                }
            )
    return metrics


def _mean_std(mean, std, digits: int) -> str:
    if mean is None:
        return "-"
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


def _mean_of_all(mean, digits: int) -> str:
    """A mean over every episode (the flock statistics have no std in the summary)."""
    if mean is None:
        return "-"
    return f"{mean:.{digits}f}  (all runs)"


def rollout_table(result, n_sheep: int, seed: int) -> str:
    """The short terminal summary of a rollout.

    :param result: the rollout's :class:`~herdflow.evaluate.runner.RolloutResult`
    :param n_sheep: sheep per episode
    :param seed: the first episode's seed
    """
    s = result.summary
    seeds = f"seed {seed}" if s.episodes == 1 else f"seeds {seed}..{seed + s.episodes - 1}"
    lo, hi = s.success_ci95
    rows = [
        ("success rate", f"{s.success_rate:.2f}  [{lo:.2f}, {hi:.2f}] (95 % Wilson)  {s.successes}/{s.episodes}"),
        ("completion steps", _mean_std(s.mean_completion_steps, s.std_completion_steps, 0)),
        ("path length (m)", _mean_std(s.mean_path_length_m, s.std_path_length_m, 1)),
        ("max radius (m)", _mean_std(s.mean_max_radius_m, s.std_max_radius_m, 2)),
        ("energy (m/s)", _mean_std(s.mean_energy_per_s, s.std_energy_per_s, 2)),
        ("flock speed (m/s)", _mean_of_all(s.mean_flock_speed_mps, 3)),
        ("flock radius (m)", _mean_of_all(s.mean_flock_radius_m, 2)),
        ("shepherd-nearest sheep (m)", _mean_of_all(s.mean_shepherd_nearest_sheep_m, 2)),
        ("wall time (s)", f"{result.wall_seconds:.1f}"),
    ]
    head = (
        f"{result.scenario} · {result.method} · {counted(s.episodes, 'episode')} · {n_sheep} sheep · "
        f"{seeds}  (means ± std over successes)"
    )
    width = max(len(name) for name, _ in rows)
    return "\n".join([head] + [f"  {name:<{width}}  {value}" for name, value in rows])
