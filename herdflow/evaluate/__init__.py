"""Evaluation: per-episode metrics, aggregates and the batched rollout runner (docs/method.md, evaluation).

Kept light on purpose: the report stage imports :mod:`herdflow.evaluate.report` for every
command, so the names below (numba kernels) load lazily, on first use.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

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


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'herdflow.evaluate' has no attribute {name!r}")
