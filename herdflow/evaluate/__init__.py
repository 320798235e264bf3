"""Evaluation: per-episode metrics, aggregates and the batched rollout runner (docs/method.md, evaluation)."""

from herdflow.evaluate.metrics import Aggregate, EpisodeMetrics, MetricsAccumulator, aggregate, wilson_interval
from herdflow.evaluate.runner import RolloutResult, rollout_json, run_rollout

__all__ = [
    "Aggregate",
    "EpisodeMetrics",
    "MetricsAccumulator",
    "RolloutResult",
    "aggregate",
    "rollout_json",
    "run_rollout",
    "wilson_interval",
]
