"""The one shepherd protocol every controller follows (rules, field-flow, learned).

A controller sees the batched :class:`~herdflow.sim.FlockState` of E episodes and
answers with a :class:`ShepherdCommand`: the command force on each episode's shepherd,
(E, 2), and optionally an external force on every sheep, (E, N, 2) (field-flow pushes
the sheep directly and has no shepherd). ``reset`` is called once per batch, after the
simulator's reset, for per-map precomputation (roadmaps); ``act`` is the per-step hot
path and is vectorised over episodes.

Typical use (what :mod:`herdflow.evaluate.runner` does)::

    state = sim.reset(scenarios, seeds=seeds, n_sheep=7)
    shepherd.reset(state, seed=seeds[0])
    while not state.done.all():
        command = shepherd.act(state)
        sim.step(state, command.shepherd_force, command.external_force)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from herdflow.sim import FlockState


@dataclass
class ShepherdCommand:
    """What a controller asks of the simulator for one (held) step.

    :param shepherd_force: (E, 2) command force on each shepherd, newtons
    :param external_force: (E, N, 2) extra force on each sheep, or None
    """

    shepherd_force: np.ndarray
    external_force: np.ndarray | None = None


@runtime_checkable
class Shepherd(Protocol):
    """A batched controller: ``reset`` once per batch, ``act`` every control step."""

    name: str
    #: True when ``act`` depends on nothing but the state it is given (no memory between
    #: steps): the runner may then reset it on a subset of the episodes and plan for those
    #: alone. Controllers without the attribute count as False (e.g. a learner's frame stack).
    memoryless: bool

    def reset(self, state: FlockState, seed: int = 0) -> None:
        """Prepare for the batch in ``state`` (per-map precomputation goes here)."""

    def act(self, state: FlockState) -> ShepherdCommand:
        """The command for every episode of ``state`` (finished episodes are ignored)."""


def unit(vectors: np.ndarray, eps: float = 1e-12) -> np.ndarray:
    """Unit vectors along the last axis; zero vectors stay zero."""
    length = np.linalg.norm(vectors, axis=-1, keepdims=True)
    return np.where(length > eps, vectors / np.maximum(length, eps), 0.0)


def pull_towards(
    position: np.ndarray, target: np.ndarray, strength: float | np.ndarray, dead_zone: float
) -> np.ndarray:
    """(E, 2) force ``strength · unit(target − position)``, zero within ``dead_zone``.

    :param strength: one number or one per episode (E,)
    """
    offset = target - position
    distance = np.linalg.norm(offset, axis=-1, keepdims=True)
    strength = np.asarray(strength, dtype=float).reshape(-1, 1) if np.ndim(strength) else strength
    return np.where(distance > dead_zone, strength * unit(offset), 0.0)


def inside_world(points: np.ndarray, world: np.ndarray, margin: float) -> np.ndarray:
    """(E,) True where points (E, 2) lie at least ``margin`` inside their world."""
    return np.all((points >= margin) & (points <= world - margin), axis=-1)
