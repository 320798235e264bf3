"""What the rule shepherds read off the flock: groups, their centres, radii and motion.

Groups are connected components of the "linked" relation (two live sheep within
``link_distance`` that see each other past the obstacles), then split by a compact
radius that grows with the component, as the authors' simulator has it: a sheep farther
than ``compact_factor * sqrt(2 n)`` from the centre of its n-sheep component becomes a
group of its own. Everything is batched over episodes; the only Python loop is the
label propagation, at most N rounds of an (E, N, N) array operation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from herdflow.shepherds.base import unit
from herdflow.shepherds.visibility import sheep_links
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


def _group_stats(labels: np.ndarray, positions: np.ndarray, velocities: np.ndarray, n_groups: int):
    member = labels[:, None, :] == np.arange(n_groups)[None, :, None]           # (E, G, N)
    size = member.sum(axis=2)
    weight = member / np.maximum(size, 1)[:, :, None]
    centre = np.einsum("egn,end->egd", weight, positions)
    velocity = np.einsum("egn,end->egd", weight, velocities)
    gap = np.linalg.norm(positions[:, None, :, :] - centre[:, :, None, :], axis=-1)
    radius = np.where(member, gap, 0.0).max(axis=2)
    return size, centre, radius, velocity


def find_groups(state: FlockState, link_distance: float, compact_factor: float) -> FlockGroups:
    """The groups of every episode of ``state`` (see the module docstring)."""
    E, N = state.alive.shape
    links = sheep_links(state.positions, state.alive, float(link_distance), state.obstacles.segments,
                        state.obstacles.count)
    unassigned = 2 * N
    labels = np.where(state.alive, np.arange(N)[None, :], unassigned)
    for _round in range(N):
        spread = np.where(links, labels[:, None, :], unassigned).min(axis=2)
        spread = np.where(state.alive, np.minimum(spread, labels), unassigned)
        if np.array_equal(spread, labels):
            break
        labels = spread
    n_groups = 2 * N
    component_size, centre, _radius, _vel = _group_stats(labels, state.positions, state.velocities, n_groups)
    own = np.minimum(labels, n_groups - 1)
    own_centre = np.take_along_axis(centre, own[:, :, None], axis=1)
    compact_radius = compact_factor * np.sqrt(2.0 * np.take_along_axis(component_size, own, axis=1))
    stray = state.alive & (np.linalg.norm(state.positions - own_centre, axis=-1) > compact_radius)
    labels = np.where(stray, N + np.arange(N)[None, :], labels)
    size, centre, radius, velocity = _group_stats(labels, state.positions, state.velocities, n_groups)
    main = np.argmax(size, axis=1)
    return FlockGroups(np.where(state.alive, labels, -1), size, centre, radius, velocity, main)


def heading_error(velocity: np.ndarray, desired: np.ndarray) -> np.ndarray:
    """(E,) angle in radians between velocities (E, 2) and desired directions (E, 2)."""
    cosine = np.sum(unit(velocity) * unit(desired), axis=-1)
    return np.arccos(np.clip(cosine, -1.0, 1.0))
