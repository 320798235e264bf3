"""Shepherd controllers behind one protocol (docs/method.md, the shepherds): the rules and field-flow.

:func:`make_shepherd` builds a rule or field-flow controller from its command-line method name;
the learned shepherd is the learner's (:mod:`herdflow.rl.shepherd`), and
:mod:`herdflow.evaluate.controllers` builds every method by name.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

from herdflow.errors import HerdflowError
from herdflow.shepherds.base import Shepherd, ShepherdCommand, pull_towards
from herdflow.shepherds.complex_rule import ComplexRule
from herdflow.shepherds.params import ShepherdsParams
from herdflow.shepherds.roadmap import Roadmap, RoadmapBatch
from herdflow.shepherds.simple_rule import SimpleRule
from herdflow.shepherds.strombom import Strombom

if TYPE_CHECKING:
    from herdflow.field.potential import FieldParams

RULE_METHODS = {"strombom": Strombom, "simple-rule": SimpleRule, "complex-rule": ComplexRule}
# The learned shepherds: a trained model each (dqn: the train stage's, on the state observation;
# dqn-frames: the distill stage's, on the paper's frames). The model says what it observes.
LEARNED_METHODS = ("dqn", "dqn-frames")
METHODS = ("strombom", "simple-rule", "complex-rule", "field-flow", *LEARNED_METHODS)


def make_shepherd(method: str, params: ShepherdsParams | None = None, **options) -> Shepherd:
    """The rule or field-flow controller for ``method`` (one of :data:`METHODS` but ``dqn``).

    The learned shepherd (``dqn``) sits in the learner's package, above this one:
    :func:`herdflow.evaluate.controllers.make_controller` builds every method, ``dqn`` included.

    :param params: the rules' constants (``shepherds`` section; None: the defaults)
    :param options: method-specific settings: ``field_params`` for field-flow
    :raises HerdflowError: for an unknown method, or ``dqn``
    """
    params = params or ShepherdsParams()
    if method in RULE_METHODS:
        return RULE_METHODS[method](params)
    if method == "field-flow":
        # The field's compiled kernels load only for the field-flow controller (numba's cache costs a start).
        from herdflow.shepherds.field_flow import FieldFlow

        return FieldFlow(**options)
    if method in LEARNED_METHODS:
        raise HerdflowError(
            f"method {method}: the learned shepherd is built by herdflow.evaluate.controllers.make_controller"
        )
    raise HerdflowError(f"unknown method {method!r} (choose from: {', '.join(METHODS)})")


def field_params_for(base: FieldParams, field_json: str | os.PathLike | None = None) -> FieldParams:
    """The field parameters of a ``field.json`` written by the field optimiser, over ``base``.

    :param base: the params file's ``field.potential``
    :param field_json: the optimiser's ``field.json`` (None: ``base`` itself)
    """
    if field_json is None:
        return base
    from herdflow.field.potential import load_field_params  # the field's kernels: numba's cache costs a start

    return load_field_params(field_json, base)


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
    "field_params_for",
    "make_shepherd",
    "pull_towards",
]
