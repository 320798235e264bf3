"""The environment's parameters (``params.yaml: env``, plus ``world``, ``sim``, ``behaviour``).

:class:`EnvParams` gathers everything the learning environment needs; its defaults equal
params.yaml's, so the library works without the file. :func:`env_params_from_params`
reads the whole params mapping and names the key at fault on bad input.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import ClassVar, Mapping

import numpy as np

from herdflow.env.observation import ObservationParams
from herdflow.env.reward import RewardParams
from herdflow.errors import InvalidValue, ParamsError
from herdflow.loader import dataclass_from_section
from herdflow.ranges import RangeChecked, at_least, between, non_negative, positive
from herdflow.scenario.config import world_params
from herdflow.sim import Coefficients, SimParams

SECTION = "env"
# The randomised behaviour coefficients (docs/method.md, the sheep); obstacle repulsion stays fixed.
RANDOMISED_COEFFICIENTS = ("separation", "alignment", "cohesion", "fear")


@dataclass(frozen=True)
class ActionParams(RangeChecked):
    """The shepherd's action (``params.yaml: env.action``).

    :param directions: number of discrete directions (paper: 8), direction k at k * 360/n
        degrees counter-clockwise from +x
    :param force: the fixed force magnitude on the shepherd, newtons
    :param angle_noise_std_deg: standard deviation of the Gaussian angle noise, degrees
    :param angle_noise_max_deg: the noise is clipped to +- this (paper: 22.5 degrees)
    :param stop: one more action, number ``directions``, that applies no force (the
        shepherd's damping then stops it within about ``shepherd_mass / shepherd_damping``
        seconds); the paper has none. With ``waypoint_m`` it holds the decision's start point.
    :param waypoint_m: None: the paper's action, ``force`` in direction k held for the whole
        decision. A distance: action k fixes a waypoint this far from the shepherd in
        direction k, and every simulation step of the decision pulls ``force`` toward it,
        none within ``dead_zone_m`` (the rule shepherds' actuator, ``shepherds.pull``), so
        the shepherd moves about this far and stops instead of running 3.75 m
    :param dead_zone_m: with ``waypoint_m``: no pull this close to the waypoint, metres
    """

    directions: int = at_least(1, 8)
    force: float = positive(15.0)
    angle_noise_std_deg: float = non_negative(11.25, "0: no noise")
    angle_noise_max_deg: float = between(0.0, 180.0, 22.5, note="0: no noise")
    stop: bool = False
    waypoint_m: float | None = positive(None, "or null: the paper's action")
    dead_zone_m: float = non_negative(0.5)

    @property
    def n_actions(self) -> int:
        """Number of discrete actions: the directions, plus the stop action when enabled."""
        return self.directions + int(self.stop)

    def waypoints(self, positions: np.ndarray, forces: np.ndarray) -> np.ndarray:
        """The waypoints ``waypoint_m`` from ``positions`` along the actions' ``forces`` (each of
        magnitude ``force``, or zero for the stop action: the waypoint is then the position)."""
        return positions + (self.waypoint_m / self.force) * forces

    def waypoint_pull(self, waypoints: np.ndarray, positions: np.ndarray) -> np.ndarray:
        """(E, 2) the pull of ``force`` from each position toward its waypoint, none within
        ``dead_zone_m`` (as the rule shepherds pull toward their targets)."""
        offset = waypoints - positions
        distance = np.linalg.norm(offset, axis=-1, keepdims=True)
        return np.where(distance > self.dead_zone_m, self.force * offset / np.maximum(distance, 1e-12), 0.0)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.waypoint_m is not None and not self.waypoint_m > self.dead_zone_m:
            raise InvalidValue("waypoint_m", "must exceed dead_zone_m (or be null: the paper's action)")


@dataclass(frozen=True)
class RandomizationParams(RangeChecked):
    """Domain randomisation of the behaviour coefficients (``params.yaml: env.randomization``).

    Each coefficient is drawn from a Gaussian with the range's middle as mean and
    ``std_fraction`` of its width as standard deviation, clipped to the range.

    :param separation: (low, high) (paper: 0.5-1.5)
    :param alignment: (low, high) (paper: 8-12)
    :param cohesion: (low, high) (paper: 3-7)
    :param fear: (low, high) (paper: 8-12)
    :param std_fraction: standard deviation as a fraction of the range width
    """

    separation: tuple[float, float] = non_negative((0.5, 1.5))
    alignment: tuple[float, float] = non_negative((8.0, 12.0))
    cohesion: tuple[float, float] = non_negative((3.0, 7.0))
    fear: tuple[float, float] = non_negative((8.0, 12.0))
    std_fraction: float = non_negative(0.25, "0: always the range's middle")

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in RANDOMISED_COEFFICIENTS:
            low, high = getattr(self, name)
            if not low <= high:
                raise InvalidValue(name, f"expected [low, high] with low <= high, got {[low, high]}")

    def draw(self, base: Coefficients, rng: np.random.Generator) -> Coefficients:
        """``base`` with the randomised coefficients drawn from ``rng`` (fixed order)."""
        values = {}
        for name in RANDOMISED_COEFFICIENTS:
            low, high = getattr(self, name)
            mean, std = 0.5 * (low + high), self.std_fraction * (high - low)
            values[name] = float(np.clip(rng.normal(mean, std), low, high)) if std > 0 else mean
        return dataclasses.replace(base, **values)


@dataclass(frozen=True)
class EnvParams(RangeChecked):
    """Everything the learning environment reads from params.yaml.

    :param frame_skip: simulation steps per agent step (paper: 5)
    :param frame_stack: frames per observation (paper: 4)
    :param n_sheep: (low, high) sheep per episode, drawn uniformly (equal for a fixed count)
    :param observation: how frames are drawn
    :param action: the shepherd's action
    :param reward: the reward constants
    :param randomization: coefficient ranges used when randomisation is on
    :param render_px_per_m: scale of the ``rgb_array`` world picture
    :param parallel_threshold: batches of at least this many episodes step on threads
        (smaller ones on one thread: waking threads costs more than a few episodes' work)
    :param sim: the simulator's physics
    :param coefficients: the behaviour coefficients when not randomised
    """

    # Sections of their own: the flock's physics and its fixed behaviour coefficients.
    ELSEWHERE: ClassVar[dict[str, str]] = {"sim": "sim", "coefficients": "behaviour"}

    frame_skip: int = at_least(1, 5)
    frame_stack: int = at_least(1, 4)
    n_sheep: tuple[int, int] = at_least(1, (5, 6))
    observation: ObservationParams = ObservationParams()
    action: ActionParams = ActionParams()
    reward: RewardParams = RewardParams()
    randomization: RandomizationParams = RandomizationParams()
    render_px_per_m: float = positive(10.0)
    parallel_threshold: int = at_least(1, 64)
    sim: SimParams = field(default_factory=SimParams)
    coefficients: Coefficients = field(default_factory=Coefficients)

    def __post_init__(self) -> None:
        super().__post_init__()
        low, high = self.n_sheep
        if not low <= high:
            raise InvalidValue("n_sheep", f"expected [low, high] with low <= high, got {[low, high]}")


# ---------------------------------------------------------------------------------------
# reading params.yaml


def env_params_from_params(params: Mapping, source: str = "params.yaml") -> EnvParams:
    """:class:`EnvParams` from the whole params mapping: section ``env``, with ``world``'s pixel
    scale, ``sim`` and ``behaviour`` (a missing section keeps its defaults).

    :raises ParamsError: naming the key at fault
    """
    env = dataclass_from_section(EnvParams, params.get(SECTION), source, SECTION)
    px_per_m = world_params(params, source).px_per_m
    try:
        # Only here do the pixel values meet the blob levels at world's scale.
        observation = dataclasses.replace(env.observation, px_per_m=px_per_m)
    except InvalidValue as exc:
        key = "world.px_per_m" if exc.key == "px_per_m" else f"{SECTION}.observation.{exc.key}"
        raise ParamsError(source, key, exc.message) from None
    sim = dataclass_from_section(SimParams, params.get("sim"), source, "sim")
    coefficients = dataclass_from_section(Coefficients, params.get("behaviour"), source, "behaviour")
    return dataclasses.replace(env, observation=observation, sim=sim, coefficients=coefficients)
