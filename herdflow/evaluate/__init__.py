"""Evaluation: per-episode metrics, aggregates and the batched rollout runner (docs/method.md, evaluation).

Kept light on purpose: the report stage imports :mod:`herdflow.evaluate.report` for every
command, so the names below (numba kernels) load lazily, on first use.
"""

from __future__ import annotations

from herdflow.lazy import lazy_names

_LAZY = {
    "Aggregate": "herdflow.evaluate.metrics",
    "EpisodeMetrics": "herdflow.evaluate.metrics",
    "MetricsAccumulator": "herdflow.evaluate.metrics",
    "aggregate": "herdflow.evaluate.metrics",
    "wilson_interval": "herdflow.evaluate.metrics",
    "RolloutResult": "herdflow.evaluate.runner",
    "rollout_json": "herdflow.evaluate.runner",
    "run_rollout": "herdflow.evaluate.runner",
}

__all__ = sorted(_LAZY)

__getattr__ = lazy_names(__name__, _LAZY)
