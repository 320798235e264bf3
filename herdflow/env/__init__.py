"""The learning environment ``herdflow/Herd-v0`` (``docs/env.md``) and its vectorised twin.

Kept light on purpose: ``import herdflow`` imports this package to register the id, so
the heavy modules load lazily, on first use of the names below.
"""

from __future__ import annotations

from importlib import import_module
from typing import Any

from herdflow.env.registration import ENV_ID, register_envs

_LAZY = {
    "HerdEnv": "herdflow.env.herd_env",
    "EnvSettings": "herdflow.env.herd_env",
    "make_herd_env": "herdflow.env.herd_env",
    "env_settings": "herdflow.env.herd_env",
    "HerdVecEnv": "herdflow.env.vec_env",
    "EnvParams": "herdflow.env.config",
    "env_params_from_params": "herdflow.env.config",
    "ObservationParams": "herdflow.env.observation",
    "RewardParams": "herdflow.env.reward",
}

__all__ = ["ENV_ID", "register_envs", *_LAZY]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'herdflow.env' has no attribute {name!r}")
