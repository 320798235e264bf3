"""herdflow: learning to herd amongst obstacles from an optimized surrogate (docs/method.md)."""

# Registers the Gymnasium id "herdflow/Herd-v0" (imports gymnasium only; never torch).
from herdflow.env.registration import register_envs as _register_envs

_register_envs()
