"""Every shepherd controller by its method name: the rules, field-flow and the learned shepherd.

The rules and field-flow are :mod:`herdflow.shepherds`'; the learned shepherd is the
learner's (:mod:`herdflow.rl.shepherd`). This module sits above both, so a rollout or an
evaluation cell builds any method through one call.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

from herdflow.errors import HerdflowError
from herdflow.shepherds import LEARNED_METHODS, Shepherd, ShepherdsParams, field_params_for, make_shepherd

if TYPE_CHECKING:
    from herdflow.env.config import EnvParams

    # The aggregate of every section sits above this package.
    from herdflow.params import Params


def make_controller(method: str, params: ShepherdsParams | None = None, **options) -> Shepherd:
    """The controller for ``method`` (one of :data:`herdflow.shepherds.METHODS`).

    :param params: the rules' constants (``shepherds`` section; None: the defaults)
    :param options: method-specific settings: ``field_params`` for field-flow; ``model``
        (a path or loaded model), ``env_params`` and ``field_params`` for dqn
    :raises HerdflowError: for an unknown method, or dqn without a model
    """
    if method in LEARNED_METHODS:
        if options.get("model") is None:
            raise HerdflowError(f"method {method} needs a trained model (the train or distill stage's model.zip)")
        # The learner's env and model load only for the learned shepherd: OpenCV, numba's env kernels, torch.
        from herdflow.rl.shepherd import LearnedShepherd

        return LearnedShepherd(**options)
    return make_shepherd(method, params, **options)


def controller_for(
    method: str,
    params: "Params",
    model: str | os.PathLike | None = None,
    field: str | os.PathLike | None = None,
    env_params: "EnvParams | None" = None,
) -> Shepherd:
    """The controller of ``method`` as a rollout or an evaluation cell builds it.

    :param params: the parameters: sections ``shepherds`` and ``field.potential``
    :param model: dqn: the trained model; field-flow: the optimiser's ``field.json`` (None:
        ``field.potential``)
    :param field: dqn: the ``field.json`` of its observation's field line (None:
        ``field.potential``, as the env without ``field=``)
    :param env_params: dqn: the ``env`` parameters it was trained with (None: defaults)
    """
    options = {}
    if method == "field-flow":
        options["field_params"] = field_params_for(params.field_potential, model)
    elif method in LEARNED_METHODS and model is not None:
        options.update(model=model, field_params=field_params_for(params.field_potential, field), env_params=env_params)
    return make_controller(method, params.shepherds, **options)
