"""herdflow: learning to herd amongst obstacles from an optimized surrogate (docs/method.md)."""

# First, before numpy or torch load: the same CPU code paths on every machine (imports neither).
from herdflow.cpu_paths import pin_cpu_paths as _pin_cpu_paths

_pin_cpu_paths()

# Registers the Gymnasium id "herdflow/Herd-v0" (imports gymnasium only; never torch).
from herdflow.env.registration import register_envs as _register_envs  # noqa: E402

_register_envs()
