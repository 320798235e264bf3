"""The potential-field surrogate (docs/method.md, the paper's Sec. IV-A): grid distances, potentials, gradient,
field-flow (sheep following the field with no shepherd) and the two-step optimiser.

Modules: :mod:`~herdflow.field.potential` (the field), :mod:`~herdflow.field.flow`
(field-flow runner and controller), :mod:`~herdflow.field.optimize` (the paper's search),
:mod:`~herdflow.field.draw` (pictures). Its ``bench`` figures are in :mod:`herdflow.bench.field`.
"""

from herdflow.field.flow import FieldFlowController, FlowResult, field_flow_force, run_field_flow
from herdflow.field.potential import FieldGeometry, FieldParams, PotentialField, load_field_params

__all__ = [
    "FieldFlowController",
    "FieldGeometry",
    "FieldParams",
    "FlowResult",
    "PotentialField",
    "field_flow_force",
    "load_field_params",
    "run_field_flow",
]
