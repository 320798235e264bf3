"""Registers ``herdflow/Herd-v0`` with Gymnasium (done on ``import herdflow``).

The entry point is a string, so registering imports only Gymnasium: the environment's
own modules (OpenCV, numba kernels) load on the first ``gymnasium.make``, and torch never.
"""

from __future__ import annotations

ENV_ID = "herdflow/Herd-v0"
ENTRY_POINT = "herdflow.env.herd_env:make_herd_env"


def register_envs() -> None:
    """Register the herding environment once (re-imports leave the registry as it is)."""
    import gymnasium

    if ENV_ID not in gymnasium.registry:
        gymnasium.register(id=ENV_ID, entry_point=ENTRY_POINT)
