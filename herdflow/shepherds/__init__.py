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
            raise HerdflowError("--method dqn needs a trained model: pass --model PATH (e.g. the train "
                                "stage's data/models/dqn/model.zip)")
        from herdflow.shepherds.learned import LearnedShepherd

        return LearnedShepherd(**options)
    raise HerdflowError(f"unknown method {method!r} (choose from: {', '.join(METHODS)})")


__all__ = ["ComplexRule", "METHODS", "Roadmap", "RoadmapBatch", "Shepherd", "ShepherdCommand",
           "ShepherdsParams", "SimpleRule", "Strombom", "make_shepherd", "pull_towards"]
