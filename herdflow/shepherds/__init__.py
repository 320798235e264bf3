"""Shepherd controllers behind one protocol (docs/method.md, the shepherds): rules, field-flow, learned.

:func:`make_shepherd` builds a controller from its command-line method name.
"""

from __future__ import annotations

from herdflow.errors import HerdflowError
from herdflow.shepherds.base import Shepherd, ShepherdCommand, pull_towards
from herdflow.shepherds.complex_rule import ComplexRule
from herdflow.shepherds.params import ShepherdsParams
from herdflow.shepherds.roadmap import Roadmap, RoadmapBatch
from herdflow.shepherds.simple_rule import SimpleRule
from herdflow.shepherds.strombom import Strombom

RULE_METHODS = {"strombom": Strombom, "simple-rule": SimpleRule, "complex-rule": ComplexRule}
METHODS = ("strombom", "simple-rule", "complex-rule", "field-flow", "dqn")


def make_shepherd(method: str, params: ShepherdsParams | None = None, **options) -> Shepherd:
    """The controller for ``method`` (one of :data:`METHODS`).

    :param options: method-specific settings: ``field_params`` for field-flow; ``model``
        (a path or loaded model), ``env_params`` and ``field_params`` for dqn
        (:class:`~herdflow.shepherds.learned.LearnedShepherd`)
    :raises HerdflowError: for an unknown method or one whose support is not built yet
    """
    params = params or ShepherdsParams()
    if method in RULE_METHODS:
        return RULE_METHODS[method](params)
    if method == "field-flow":
        from herdflow.shepherds.field_flow import FieldFlow

        return FieldFlow(**options)
    if method == "dqn":
        if options.get("model") is None:
            raise HerdflowError("method dqn needs a trained model (the train stage's model.zip)")
        from herdflow.shepherds.learned import LearnedShepherd

        return LearnedShepherd(**options)
    raise HerdflowError(f"unknown method {method!r} (choose from: {', '.join(METHODS)})")


def field_params_for(base, field_json=None):
    """The field parameters of a ``field.json`` written by the field optimiser, over ``base``.

    :param base: the params file's ``field.potential`` (:class:`~herdflow.field.potential.FieldParams`)
    :param field_json: the optimiser's ``field.json`` (None: ``base`` itself)
    """
    from herdflow.field.potential import load_field_params

    return load_field_params(field_json, base) if field_json is not None else base


def controller_for(method: str, params, model=None, field=None, env_params=None) -> Shepherd:
    """The controller of ``method`` as a rollout or an evaluation cell builds it.

    :param params: the parameters (:class:`~herdflow.params.Params`): sections ``shepherds``
        and ``field.potential``
    :param model: dqn: the trained model; field-flow: the optimiser's ``field.json`` (None:
        ``field.potential``)
    :param field: dqn: the ``field.json`` of its observation's field line (None:
        ``field.potential``, as the env without ``field=``)
    :param env_params: dqn: the ``env`` parameters it was trained with (None: defaults)
    """
    options = {}
    if method == "field-flow":
        options["field_params"] = field_params_for(params.field_potential, model)
    elif method == "dqn" and model is not None:
        options.update(model=model, field_params=field_params_for(params.field_potential, field), env_params=env_params)
    return make_shepherd(method, params.shepherds, **options)


__all__ = [
    "ComplexRule",
    "METHODS",
    "Roadmap",
    "RoadmapBatch",
    "Shepherd",
    "ShepherdCommand",
    "ShepherdsParams",
    "SimpleRule",
    "Strombom",
    "controller_for",
    "field_params_for",
    "make_shepherd",
    "pull_towards",
]
