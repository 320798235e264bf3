"""Field-flow as a controller (docs/method.md): no shepherd, the sheep follow the field.

A thin adapter over :mod:`herdflow.field.flow` (the potential-field developer's code):
at reset it builds one :class:`~herdflow.field.PotentialField` per distinct map and
switches the episodes' fear off (the field force stands in for it); every step it hands
the field force on each sheep to the simulator as the external force and leaves the
shepherd idle.
"""

from __future__ import annotations

import numpy as np

from herdflow.field.flow import FieldForceLookup
from herdflow.field.potential import FieldParams, PotentialField
from herdflow.shepherds.base import ShepherdCommand
from herdflow.sim import FlockState
from herdflow.sim.kernel import C_FEAR


class FieldFlow:
    """The surrogate's upper bound as a rollout method.

    :param field_params: the field's parameters (the optimiser's choice, or params.yaml's)
    """

    name = "field-flow"
    # The field force is a function of the current positions alone.
    memoryless = True

    def __init__(self, field_params: FieldParams | None = None) -> None:
        self.field_params = field_params or FieldParams()
        self._fields: dict = {}
        self._lookup: FieldForceLookup | None = None

    def reset(self, state: FlockState, seed: int = 0) -> None:
        """Build the fields (once per distinct map) and switch fear off in ``state``."""
        fields = []
        for scenario in state.scenarios:
            if scenario not in self._fields:
                self._fields[scenario] = PotentialField.build(scenario, self.field_params)
            fields.append(self._fields[scenario])
        self._lookup = FieldForceLookup(fields, state.n_episodes)
        state.coefficients[:, C_FEAR] = 0.0
        self._idle = np.zeros((state.n_episodes, 2))

    def act(self, state: FlockState) -> ShepherdCommand:
        if self._lookup is None:
            self.reset(state)
        return ShepherdCommand(self._idle, self._lookup(state.positions, state.alive))
