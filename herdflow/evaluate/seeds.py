"""Several trained models of one method on the same cells: how their results combine (docs/method.md).

The learned shepherd comes as several training runs ("seeds") of one model. Each run plays
the same episodes of a cell (the episodes depend on ``eval.seed`` only), so the runs differ
only by what training made of them. A cell's value is the mean of the runs' success rates;
their spread is the lowest and highest rate beside every run's own. The 95 % interval given
with the mean is the widest of the runs' Wilson intervals (the lowest lower bound, the
highest upper bound): it holds both the episodes' sampling error and the runs' spread, and
for one run it is that run's Wilson interval.

Nothing here imports numba or torch: the report reads these names too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from herdflow.errors import HerdflowError


@dataclass(frozen=True)
class ModelRun:
    """One trained model the dqn cells play with.

    :param run: its name in the outputs (``seed-<n>``, or ``model`` for a single model file)
    :param seed: its training seed (None for a single model file)
    :param path: its model file
    """

    run: str
    seed: int | None
    path: Path


@dataclass(frozen=True)
class SeedSpread:
    """The runs' values of one quantity and what the report shows of them.

    :param mean: their mean
    :param low: the lowest
    :param high: the highest
    :param values: every run's value, in run order
    """

    mean: float
    low: float
    high: float
    values: tuple[float, ...]

    @property
    def count(self) -> int:
        """How many runs."""
        return len(self.values)


def seed_spread(values: Sequence[float]) -> SeedSpread:
    """The mean, lowest and highest of the runs' values (e.g. their success rates).

    :param values: one finite value per run, in run order
    :raises HerdflowError: no value, or one that is not finite
    """
    values = tuple(float(v) for v in values)
    if not values:
        raise HerdflowError("no run to combine: a cell needs at least one model")
    if not all(math.isfinite(v) for v in values):
        raise HerdflowError(f"a run's value is not finite: {values}")
    mean = math.fsum(values) / len(values)
    # fsum's mean of equal values can differ from them in the last bit: keep it inside.
    return SeedSpread(min(max(mean, min(values)), max(values)), min(values), max(values), values)


def widest_interval(intervals: Sequence[Sequence[float]]) -> tuple[float, float]:
    """The lowest lower bound and the highest upper bound of the runs' intervals.

    :param intervals: one ``(low, high)`` per run
    """
    if not intervals:
        raise HerdflowError("no run to combine: a cell needs at least one model")
    return min(float(i[0]) for i in intervals), max(float(i[1]) for i in intervals)
