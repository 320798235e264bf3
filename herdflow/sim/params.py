"""The simulator's parameters (``params.yaml: sim``) and an episode's behaviour coefficients.

Kept apart from :mod:`herdflow.sim.simulator` so that reading them needs no numba (a
scenario check reads the sheep's body radius).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np

from herdflow.errors import HerdflowError, InvalidValue
from herdflow.ranges import RangeChecked, at_least, fraction, non_negative, positive
from herdflow.scenario.grid import SHEEP_BODY_RADIUS_M
from herdflow.sim import layout as K


@dataclass(frozen=True)
class SimParams(RangeChecked):
    """Physical constants shared by every episode of a batch (``params.yaml: sim``).

    :param dt: simulation step in seconds
    :param view_range: sheep neighbour range r_v in metres; the obstacle ray is r_v minus
        the body radius long
    :param body_radius: radius of a sheep's body disc, metres (contact with other sheep,
        obstacles and walls)
    :param fear_range: range r_f within which a sheep fears the shepherd, metres
    :param max_force: force budget of a sheep, newtons: fear first, the rest filled in order
    :param mass: sheep mass, kg
    :param max_speed: sheep speed clamp, m/s
    :param damping: sheep velocity damping coefficient D
    :param noise_std: standard deviation of the Gaussian behaviour-noise force, newtons
        (0: none, as in the authors' simulator)
    :param restitution: fraction of the inward speed kept (reversed) on contact
    :param shepherd_mass: shepherd mass, kg
    :param shepherd_damping: shepherd velocity damping
    :param shepherd_max_speed: shepherd speed clamp, m/s
    :param contact_offset: how far outside an edge a colliding point is placed, metres
    :param min_heading_speed: below this speed a sheep has no heading (no obstacle ray), m/s
    :param contact_separation: least separation coefficient while two sheep touch
    :param alignment_min_speed: two sheep align only when the product of their speeds
        exceeds this squared (m/s)
    :param spawn_speed: speed of every sheep at the start, in a random direction, m/s
    :param default_max_steps: episode limit when neither scenario nor caller gives one
    """

    dt: float = positive(0.05)
    view_range: float = positive(6.0)
    body_radius: float = positive(SHEEP_BODY_RADIUS_M)
    fear_range: float = positive(6.0)
    max_force: float = positive(30.0)
    mass: float = positive(5.0)
    max_speed: float = positive(2.5)
    damping: float = non_negative(1.0)
    noise_std: float = non_negative(0.0, "0: no noise")
    restitution: float = fraction(0.1)
    shepherd_mass: float = positive(0.2)
    shepherd_damping: float = non_negative(1.0)
    # Calibrated against the paper's rule baselines (docs/calibration.md; params.yaml says why).
    shepherd_max_speed: float = positive(15.0)
    contact_offset: float = non_negative(1e-4)
    min_heading_speed: float = non_negative(1e-3)
    contact_separation: float = non_negative(5.0)
    alignment_min_speed: float = non_negative(0.1)
    spawn_speed: float = non_negative(1.0)
    default_max_steps: int = at_least(1, 6000)

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.view_range > self.body_radius:
            # The obstacle ray is view_range - body_radius long: none at all would blind the sheep.
            raise InvalidValue("view_range", f"must exceed body_radius ({self.body_radius:g}), got {self.view_range:g}")

    def pack(self) -> np.ndarray:
        """The kernel's packed parameter vector."""
        out = np.zeros(K.N_PARAMS)
        out[K.P_DT] = self.dt
        out[K.P_VIEW_RANGE] = self.view_range
        out[K.P_BODY_RADIUS] = self.body_radius
        out[K.P_FEAR_RANGE] = self.fear_range
        out[K.P_MAX_FORCE] = self.max_force
        out[K.P_MASS] = self.mass
        out[K.P_MAX_SPEED] = self.max_speed
        out[K.P_DAMPING] = self.damping
        out[K.P_NOISE_STD] = self.noise_std
        out[K.P_RESTITUTION] = self.restitution
        out[K.P_SHEPHERD_MASS] = self.shepherd_mass
        out[K.P_SHEPHERD_DAMPING] = self.shepherd_damping
        out[K.P_SHEPHERD_MAX_SPEED] = self.shepherd_max_speed
        out[K.P_CONTACT_OFFSET] = self.contact_offset
        out[K.P_MIN_HEADING_SPEED] = self.min_heading_speed
        out[K.P_CONTACT_SEPARATION] = self.contact_separation
        out[K.P_ALIGNMENT_MIN_SPEED] = self.alignment_min_speed
        return out


@dataclass(frozen=True)
class Coefficients(RangeChecked):
    """Behaviour coefficients of one episode (docs/method.md, the sheep); the shepherd never reads them.

    :param separation: S
    :param alignment: A
    :param cohesion: C
    :param obstacle: O
    :param fear: Fe
    """

    separation: float = non_negative(1.0, "0: none")
    alignment: float = non_negative(10.0, "0: none")
    cohesion: float = non_negative(5.0, "0: none")
    obstacle: float = non_negative(10.0, "0: none")
    fear: float = non_negative(10.0, "0: none")

    def as_array(self) -> np.ndarray:
        """The kernel's column order."""
        out = np.zeros(K.N_COEFFS)
        out[K.C_SEPARATION] = self.separation
        out[K.C_ALIGNMENT] = self.alignment
        out[K.C_COHESION] = self.cohesion
        out[K.C_OBSTACLE] = self.obstacle
        out[K.C_FEAR] = self.fear
        return out

    @classmethod
    def stack(cls, coefficients: "Coefficients | Sequence[Coefficients]", n_episodes: int) -> np.ndarray:
        """An (E, 5) array from one set (broadcast) or one per episode."""
        if isinstance(coefficients, Coefficients):
            return np.tile(coefficients.as_array(), (n_episodes, 1))
        rows = [c.as_array() for c in coefficients]
        if len(rows) != n_episodes:
            raise HerdflowError(f"got {len(rows)} coefficient sets for {n_episodes} episodes")
        return np.stack(rows)


# The behaviour coefficients by name, in the params file's and the kernel's order.
COEFFICIENT_NAMES = ("separation", "alignment", "cohesion", "obstacle", "fear")


@dataclass(frozen=True)
class CoefficientDistribution:
    """Per-episode behaviour coefficients: a base set, some drawn uniformly from a range.

    The paper gives only ranges (e.g. alignment 8–12); drawing uniformly is our choice.

    :param base: the fixed coefficients
    :param uniform: ``(name, low, high)`` for each coefficient drawn per episode
    """

    base: Coefficients
    uniform: tuple[tuple[str, float, float], ...] = ()

    def draw(self, episodes: int, rng: np.random.Generator) -> list[Coefficients]:
        """One coefficient set per episode (the base when nothing is drawn)."""
        if not self.uniform:
            return [self.base] * episodes
        draws = {name: rng.uniform(low, high, size=episodes) for name, low, high in self.uniform}
        return [
            replace(self.base, **{name: float(values[k]) for name, values in draws.items()}) for k in range(episodes)
        ]

    def describe(self) -> str:
        """E.g. ``S 1, A 8-12, C 5, O 10, Fe 10``."""
        short = {"separation": "S", "alignment": "A", "cohesion": "C", "obstacle": "O", "fear": "Fe"}
        ranges = {name: (low, high) for name, low, high in self.uniform}
        parts = []
        for name in COEFFICIENT_NAMES:
            if name in ranges:
                parts.append(f"{short[name]} {ranges[name][0]:g}-{ranges[name][1]:g}")
            else:
                parts.append(f"{short[name]} {getattr(self.base, name):g}")
        return ", ".join(parts)
