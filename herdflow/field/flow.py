"""Field-flow: sheep follow the potential field with no shepherd (docs/method.md, the potential field).

The field force replaces fear: it is handed to the simulator as the per-sheep external
force, recomputed from the sheep's cells at every simulation step, while the episodes'
fear coefficient is set to 0 so the (idle) shepherd has no effect. This is the upper
bound the learner's surrogate promises, the optimiser's inner loop, and the
``field-flow`` rollout method.

Typical use::

    result = run_field_flow(FlockSimulator(), scenario, seeds=range(100), n_sheep=7, field=field)
    result.success.mean(), result.steps, result.max_radius
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Sequence

import numba as nb
import numpy as np

from herdflow.errors import HerdflowError
from herdflow.field.potential import PotentialField
from herdflow.scenario.schema import Scenario
from herdflow.sim import RUNNING, Coefficients, FlockSimulator, FlockState
from herdflow.sim.kernel import flock_center_radius


@nb.njit(cache=True)
def _lookup(positions, alive, forces, episode_field, cell, out):
    """out[e, i] = force of the cell holding sheep i of episode e (zero on padding)."""
    E, N = alive.shape
    rows = forces.shape[1]
    cols = forces.shape[2]
    for e in range(E):
        g = episode_field[e]
        for i in range(N):
            if not alive[e, i]:
                out[e, i, 0] = 0.0
                out[e, i, 1] = 0.0
                continue
            c = int(np.floor(positions[e, i, 0] / cell))
            r = int(np.floor(positions[e, i, 1] / cell))
            c = min(max(c, 0), cols - 1)
            r = min(max(r, 0), rows - 1)
            out[e, i, 0] = forces[g, r, c, 0]
            out[e, i, 1] = forces[g, r, c, 1]


@nb.njit(cache=True)
def _update_max_radius(positions, alive, was_running, max_radius):
    """max_radius[e] = max(max_radius[e], flock radius) for the episodes that just ran."""
    E = alive.shape[0]
    for e in range(E):
        if not was_running[e]:
            continue
        _cx, _cy, r, n = flock_center_radius(positions, alive, e)
        if n == 0:
            continue
        if r > max_radius[e]:
            max_radius[e] = r


def _as_field_list(fields: PotentialField | Sequence[PotentialField], n_episodes: int) -> list[PotentialField]:
    if isinstance(fields, PotentialField):
        return [fields] * n_episodes
    fields = list(fields)
    if len(fields) != n_episodes:
        raise HerdflowError(f"got {len(fields)} fields for {n_episodes} episodes")
    return fields


class FieldForceLookup:
    """Batched field-force lookup for a fixed assignment of fields to episodes.

    Stacks the distinct fields' force grids once, so each step is one fancy-indexing
    call over all (episode, sheep) pairs.

    :param fields: one field for every episode, or one per episode
    :param n_episodes: E
    """

    def __init__(self, fields: PotentialField | Sequence[PotentialField], n_episodes: int) -> None:
        fields = _as_field_list(fields, n_episodes)
        distinct: dict[int, int] = {}
        index = np.empty(n_episodes, dtype=np.int64)
        unique: list[PotentialField] = []
        for e, f in enumerate(fields):
            key = id(f)
            if key not in distinct:
                distinct[key] = len(unique)
                unique.append(f)
            index[e] = distinct[key]
        shapes = {f.shape for f in unique}
        cells = {f.cell for f in unique}
        if len(shapes) != 1 or len(cells) != 1:
            raise HerdflowError("field-flow needs all episodes' fields on the same grid (shape and cell)")
        self.shape = unique[0].shape
        self.cell = unique[0].cell
        self.forces = np.stack([f.force_grid for f in unique])  # (F, rows, cols, 2)
        self.episode_field = index

    def __call__(
        self, positions: np.ndarray, alive: np.ndarray | None = None, out: np.ndarray | None = None
    ) -> np.ndarray:
        """Field force (E, N, 2) at sheep ``positions`` (E, N, 2); zero on padding slots.

        :param out: optional (E, N, 2) float buffer to fill instead of a new array
        """
        positions = np.ascontiguousarray(positions, dtype=np.float64)
        if alive is None:
            alive = np.ones(positions.shape[:2], dtype=bool)
        if out is None:
            out = np.empty(positions.shape)
        _lookup(positions, alive, self.forces, self.episode_field, float(self.cell), out)
        return out


def field_flow_force(fields: PotentialField | Sequence[PotentialField], state: FlockState) -> np.ndarray:
    """The external force (E, N, 2) the field puts on every sheep of ``state``.

    :param fields: one field for all episodes, or one per episode
    :param state: the batch
    """
    return FieldForceLookup(fields, state.n_episodes)(state.positions, state.alive)


def field_flow_coefficients(
    coefficients: Coefficients | Sequence[Coefficients] | None, n_episodes: int
) -> list[Coefficients]:
    """The episodes' coefficients with fear switched off (the field stands in for it)."""
    if coefficients is None:
        coefficients = Coefficients()
    if isinstance(coefficients, Coefficients):
        coefficients = [coefficients] * n_episodes
    return [replace(c, fear=0.0) for c in coefficients]


@dataclass
class FlowResult:
    """Per-episode outcome of a field-flow batch (the optimiser's metrics).

    :param seeds: (E,) episode seeds
    :param success: (E,) every sheep in the goal at one step
    :param steps: (E,) simulation steps run (the completion step when successful)
    :param max_steps: (E,) the episodes' limits
    :param max_radius: (E,) largest flock radius over the episode, metres
    """

    seeds: np.ndarray
    success: np.ndarray
    steps: np.ndarray
    max_steps: np.ndarray
    max_radius: np.ndarray

    @property
    def success_rate(self) -> float:
        return float(self.success.mean())

    @property
    def time_for_objective(self) -> np.ndarray:
        """Completion steps with failures counted as the time limit (the paper's Sec. IV-A.2)."""
        return np.where(self.success, self.steps, self.max_steps)

    def runs(self) -> list[dict]:
        """One plain dict per episode (for JSON)."""
        return [
            {
                "seed": int(s),
                "success": bool(ok),
                "steps": int(n),
                "max_radius_m": float(r),
                "termination": "success" if ok else "timeout",
            }
            for s, ok, n, r in zip(self.seeds, self.success, self.steps, self.max_radius)
        ]


class FieldFlowController:
    """Steps a batch with the field force and tracks the maximum flock radius.

    For callers that drive the loop themselves (a rollout runner recording frames):
    ``controller.step(state)`` advances every running episode by one simulation step.

    :param sim: the simulator
    :param fields: one field for all episodes, or one per episode
    :param state: a batch from ``sim.reset`` (with fear 0: see :func:`field_flow_coefficients`)
    """

    def __init__(
        self, sim: FlockSimulator, fields: PotentialField | Sequence[PotentialField], state: FlockState
    ) -> None:
        self.sim = sim
        self.state = state
        self.lookup = FieldForceLookup(fields, state.n_episodes)
        self.max_radius = state.flock_radius().astype(float)
        self._idle = np.zeros((state.n_episodes, 2))
        self._force = np.empty(state.positions.shape)

    def force(self) -> np.ndarray:
        """The current external force on every sheep (E, N, 2) (a fresh array)."""
        return self.lookup(self.state.positions, self.state.alive)

    def step(self) -> None:
        """One simulation step of every running episode, then update the radius record."""
        state = self.state
        running = state.status == RUNNING
        self.lookup(state.positions, state.alive, out=self._force)
        self.sim.step(state, shepherd_force=self._idle, external_force=self._force)
        _update_max_radius(state.positions, state.alive, running, self.max_radius)

    def run(self) -> None:
        """Step until every episode succeeded or timed out."""
        while not self.state.done.all():
            self.step()


def run_field_flow(
    sim: FlockSimulator,
    scenarios: Scenario | Sequence[Scenario],
    seeds: Sequence[int],
    n_sheep: int | Sequence[int],
    field: PotentialField | Sequence[PotentialField],
    coefficients: Coefficients | Sequence[Coefficients] | None = None,
    max_steps: int | Sequence[int] | None = None,
) -> FlowResult:
    """Run a whole batch of field-flow episodes (one batched simulator call per step).

    :param sim: the simulator
    :param scenarios: one scenario for all episodes, or one per episode
    :param seeds: one per episode (spawn and noise)
    :param n_sheep: sheep per episode
    :param field: the field of every episode, or one per episode (same grid)
    :param coefficients: behaviour coefficients; fear is switched off regardless
    :param max_steps: episode limits (default: the scenarios')
    """
    seeds = np.asarray([int(s) for s in seeds], dtype=np.int64)
    state = sim.reset(
        scenarios,
        seeds=seeds,
        n_sheep=n_sheep,
        coefficients=field_flow_coefficients(coefficients, len(seeds)),
        max_steps=max_steps,
    )
    controller = FieldFlowController(sim, field, state)
    controller.run()
    return FlowResult(
        seeds=seeds,
        success=state.success.copy(),
        steps=state.step.copy(),
        max_steps=state.max_steps.copy(),
        max_radius=controller.max_radius.copy(),
    )
