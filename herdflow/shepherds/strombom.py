"""Strömbom et al. (2014) driving/collecting heuristic, for open fields (docs/method.md, the shepherds).

With N sheep, centre of mass Γ and goal G: if some sheep is farther than
f(N) = collect_factor · r_a · N^(2/3) from Γ, the shepherd *collects* it — it heads for
the point collect_offset_factor · r_a behind that sheep on the line from Γ; otherwise
it *drives* — it heads for the point drive_factor · r_a · √N behind Γ on the line from G.
Optionally (``stop_factor`` > 0) it holds still when closer than stop_factor · r_a to any
sheep, as in the original. Obstacles are ignored: this is the open-field baseline.
"""

from __future__ import annotations

import numpy as np

from herdflow.shepherds.base import ShepherdCommand, pull_towards, unit
from herdflow.shepherds.params import ShepherdsParams
from herdflow.sim import FlockState

DRIVING, COLLECTING = 0, 1


class Strombom:
    """The driving/collecting shepherd.

    :param params: all shepherd constants (reads ``pull`` and ``strombom``)
    """

    name = "strombom"
    # The command is a function of the current state alone (no memory between steps).
    memoryless = True
    MODES = ("driving", "collecting")

    def __init__(self, params: ShepherdsParams | None = None) -> None:
        self.params = params or ShepherdsParams()
        self.last_mode: np.ndarray | None = None
        self.last_target: np.ndarray | None = None

    def reset(self, state: FlockState, seed: int = 0) -> None:
        """Nothing to precompute."""

    def act(self, state: FlockState) -> ShepherdCommand:
        rule = self.params.strombom
        alive = state.alive
        count = alive.sum(axis=1)
        centre = state.flock_center()
        gap = np.where(alive, np.linalg.norm(state.positions - centre[:, None, :], axis=-1), -np.inf)
        straggler = np.argmax(gap, axis=1)
        farthest = gap[np.arange(state.n_episodes), straggler]
        collecting = farthest > rule.collect_factor * rule.agent_distance * count ** (2.0 / 3.0)
        straggler_position = state.positions[np.arange(state.n_episodes), straggler]
        collect_point = straggler_position + unit(straggler_position - centre) * (
            rule.collect_offset_factor * rule.agent_distance
        )
        drive_point = (
            centre
            + unit(centre - state.goal_center) * (rule.drive_factor * rule.agent_distance * np.sqrt(count))[:, None]
        )
        target = np.where(collecting[:, None], collect_point, drive_point)
        force = pull_towards(state.shepherd_position, target, self.params.pull.force, self.params.pull.dead_zone)
        if rule.stop_factor > 0:
            nearest = np.where(
                alive, np.linalg.norm(state.positions - state.shepherd_position[:, None, :], axis=-1), np.inf
            ).min(axis=1)
            force = np.where((nearest < rule.stop_factor * rule.agent_distance)[:, None], 0.0, force)
        self.last_mode = np.where(collecting, COLLECTING, DRIVING)
        self.last_target = target
        return ShepherdCommand(force)
