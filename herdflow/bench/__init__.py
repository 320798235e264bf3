"""``herdflow bench``: throughput figures, one list per subsystem.

Each list is a function ``(seconds) -> rows`` (rows: flat dicts) in its own module:
:mod:`~herdflow.bench.sim` (the simulator), :mod:`~herdflow.bench.field` (field build and
optimisation), :mod:`~herdflow.bench.rollout` (rule rollouts, beside the authors' C++
simulator: docs/benchmarks.md), :mod:`~herdflow.bench.env` (the learning environment),
:mod:`~herdflow.bench.train` (the learner), :mod:`~herdflow.bench.learned` (the learned
shepherd), :mod:`~herdflow.bench.startup` (how long commands take to start, each a fresh
process) and :mod:`~herdflow.bench.cluster` (what the Ray engine costs). A list is added by
registering its function in :data:`BENCHES`; :func:`format_tables` prints the results.
:mod:`~herdflow.bench.cue_env` is the small image task the train list (and the learner's
tests) fall back on.
"""

from __future__ import annotations

from typing import Callable

from herdflow.bench.cluster import bench_cluster
from herdflow.bench.env import bench_env
from herdflow.bench.field import bench_field
from herdflow.bench.learned import bench_learned
from herdflow.bench.rollout import bench_rollout, read_authors_figures, with_authors_figures
from herdflow.bench.sim import bench_sim
from herdflow.bench.startup import bench_startup
from herdflow.bench.train import bench_train
from herdflow.errors import HerdflowError

__all__ = ["BENCHES", "MISSING", "format_tables", "read_authors_figures", "run_benchmarks", "with_authors_figures"]


BENCHES: dict[str, Callable[[float], list[dict]]] = {
    "sim": bench_sim,
    "field": bench_field,
    "rollout": bench_rollout,
    "env": bench_env,
    "train": bench_train,
    "learned": bench_learned,
    "startup": bench_startup,
    "cluster": bench_cluster,
}


def run_benchmarks(only: list[str] | None = None, seconds: float = 1.0) -> dict[str, list[dict]]:
    """Run the named lists (all by default).

    :param only: names of :data:`BENCHES` to run, in this order (default: all)
    :param seconds: measuring time per row, passed to each list
    :return: list name -> its rows
    :raises HerdflowError: on a name that is not a list
    """
    names = only or list(BENCHES)
    unknown = [n for n in names if n not in BENCHES]
    if unknown:
        raise HerdflowError(f"bench: --only: unknown list {unknown[0]!r} (known: {', '.join(BENCHES)})")
    return {name: BENCHES[name](seconds) for name in names}


# Shown in a table cell whose row has no figure for that column.
MISSING = "-"
# Floats at least this large (rates, steps per second) print with one decimal; smaller ones
# (milliseconds, ratios, gigabytes: rounded by their bench to 2 or 3 decimals) with up to
# SMALL_FLOAT_DECIMALS, so 0.75 and 0.79 do not both show as 0.8.
LARGE_FLOAT = 100.0
SMALL_FLOAT_DECIMALS = 3


def format_tables(results: dict[str, list[dict]]) -> str:
    """Plain-text tables, one per list.

    The rows of one list need not share their keys (the field list has build rows and an
    optimisation row): a list's columns are the union of its rows' keys, in the order they
    first appear, and a row without a column shows :data:`MISSING` there.

    :param results: list name -> its rows (flat dicts), as :func:`run_benchmarks` returns
    :return: the tables, one ``[name]`` block per non-empty list, blank lines between
    """
    blocks = []
    for name, rows in results.items():
        if not rows:
            continue
        # dict.fromkeys keeps first-seen order and drops repeats.
        keys = list(dict.fromkeys(k for row in rows for k in row))
        cells = [[_fmt(row[k]) if k in row else MISSING for k in keys] for row in rows]
        widths = [max(len(k), *(len(line[i]) for line in cells)) for i, k in enumerate(keys)]
        lines = [f"[{name}]", "  ".join(k.ljust(w) for k, w in zip(keys, widths)).rstrip()]
        lines += ["  ".join(c.rjust(w) for c, w in zip(line, widths)) for line in cells]
        blocks.append("\n".join(lines))
    return "\n\n".join(blocks)


def _fmt(value) -> str:
    """One cell: large floats with thousands separators and one decimal, small ones with up
    to :data:`SMALL_FLOAT_DECIMALS` (trailing zeros dropped, one kept), anything else as ``str``."""
    if isinstance(value, float):
        if abs(value) >= LARGE_FLOAT:
            return f"{value:,.1f}"
        text = f"{value:.{SMALL_FLOAT_DECIMALS}f}".rstrip("0")
        return text + "0" if text.endswith(".") else text
    return str(value)
