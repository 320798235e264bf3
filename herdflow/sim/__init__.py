"""Batched flock + shepherd physics (docs/method.md, the sheep)."""

from herdflow.sim.simulator import (
    RUNNING,
    STATUS_NAMES,
    SUCCESS,
    TIMEOUT,
    Coefficients,
    FlockSimulator,
    FlockState,
    SimParams,
    default_shepherd_start,
)

__all__ = [
    "RUNNING",
    "STATUS_NAMES",
    "SUCCESS",
    "TIMEOUT",
    "Coefficients",
    "FlockSimulator",
    "FlockState",
    "SimParams",
    "default_shepherd_start",
]
