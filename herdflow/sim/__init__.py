"""Batched flock + shepherd physics (docs/method.md, the sheep).

Kept light on purpose: reading the parameters (:mod:`herdflow.sim.params`, e.g. for a
scenario check) must not bring numba, so the names below load lazily, on first use.
"""

from __future__ import annotations

from herdflow.lazy import lazy_names

_LAZY = {
    "RUNNING": "herdflow.sim.simulator",
    "STATUS_NAMES": "herdflow.sim.simulator",
    "SUCCESS": "herdflow.sim.simulator",
    "TIMEOUT": "herdflow.sim.simulator",
    "FlockSimulator": "herdflow.sim.simulator",
    "FlockState": "herdflow.sim.simulator",
    "default_shepherd_start": "herdflow.sim.simulator",
    "Coefficients": "herdflow.sim.params",
    "SimParams": "herdflow.sim.params",
}

__all__ = sorted(_LAZY)

__getattr__ = lazy_names(__name__, _LAZY)
