"""What the rule shepherds read off the flock: groups, their centres, radii and motion.

Groups are connected components of the "linked" relation (two live sheep within
``link_distance`` that see each other past the obstacles), then split by a compact
radius that grows with the component, as the authors' simulator has it: a sheep farther
than ``compact_factor * sqrt(2 n)`` from the centre of its n-sheep component becomes a
group of its own. The work is one compiled call over all episodes
(:func:`herdflow.shepherds.planning.groups_batch`): O(N²) line-of-sight tests per episode
for the links, and a depth-first search for the components.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from herdflow.shepherds.planning import groups_batch
from herdflow.sim import FlockState


@dataclass
class FlockGroups:
    """Groups of every episode; group slots 0 … 2N−1 (N = sheep slots), empty ones size 0.

    :param labels: (E, N) group of each sheep (dead slots: −1)
    :param size: (E, G) sheep per group
    :param centre: (E, G, 2) mean position of each group
    :param radius: (E, G) distance from the centre to the group's farthest sheep
    :param velocity: (E, G, 2) mean velocity of each group
    :param main: (E,) the biggest group (ties: the lowest slot)
    """

    labels: np.ndarray
    size: np.ndarray
    centre: np.ndarray
    radius: np.ndarray
    velocity: np.ndarray
    main: np.ndarray

    @property
    def count(self) -> np.ndarray:
        """(E,) number of non-empty groups."""
        return (self.size > 0).sum(axis=1)

    def pick(self, values: np.ndarray, group: np.ndarray) -> np.ndarray:
        """``values[e, group[e]]`` for every episode."""
        return values[np.arange(len(group)), group]


def find_groups(state: FlockState, link_distance: float, compact_factor: float) -> FlockGroups:
    """The groups of every episode of ``state`` (see the module docstring)."""
    labels, size, centre, radius, velocity, main = groups_batch(
        state.positions,
        state.velocities,
        state.alive,
        float(link_distance),
        float(compact_factor),
        state.obstacles.segments,
        state.obstacles.polygon_of,
        state.obstacles.count,
    )
    return FlockGroups(labels, size, centre, radius, velocity, main)
