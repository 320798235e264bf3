"""Evaluation: per-episode metrics, aggregates and the batched rollout runner (docs/method.md, evaluation)."""

from herdflow.evaluate.metrics import Aggregate, EpisodeMetrics, MetricsAccumulator, aggregate, wilson_interval
from herdflow.evaluate.runner import RolloutResult, bench_rollout, rollout_json, run_rollout

__all__ = [
    "Aggregate",
    "EpisodeMetrics",
    "MetricsAccumulator",
    "RolloutResult",
    "aggregate",
    "bench_rollout",
    "rollout_json",
    "run_rollout",
    "wilson_interval",
]
