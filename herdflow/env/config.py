"""The environment's parameters (``params.yaml: env``, plus ``world``, ``sim``, ``behaviour``).

:class:`EnvParams` gathers everything the learning environment needs; its defaults equal
params.yaml's, so the library works without the file. :func:`env_params_from_params`
reads the whole params mapping and names the key at fault on bad input.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from herdflow.env.observation import ObservationParams, PixelValues
from herdflow.env.reward import RewardParams
from herdflow.errors import InvalidValue, ParamsError
from herdflow.params import check_keys, dataclass_from_section
from herdflow.sim import Coefficients, SimParams

SECTION = "env"
# The randomised behaviour coefficients (docs/method.md, the sheep); obstacle repulsion stays fixed.
RANDOMISED_COEFFICIENTS = ("separation", "alignment", "cohesion", "fear")


@dataclass(frozen=True)
class ActionParams:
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

    directions: int = 8
    force: float = 15.0
    angle_noise_std_deg: float = 11.25
    angle_noise_max_deg: float = 22.5
    stop: bool = False
    waypoint_m: float | None = None
    dead_zone_m: float = 0.5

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
        if self.directions < 1:
            raise ParamsError("params.yaml", "env.action.directions", "must be >= 1")
        if self.force <= 0:
            raise ParamsError("params.yaml", "env.action.force", "must be positive")
        if self.angle_noise_std_deg < 0 or self.angle_noise_max_deg < 0:
            raise ParamsError("params.yaml", "env.action", "angle noise must be >= 0")
        if self.dead_zone_m < 0:
            raise InvalidValue("dead_zone_m", "must be >= 0")
        if self.waypoint_m is not None and not self.waypoint_m > self.dead_zone_m:
            raise InvalidValue("waypoint_m", "must exceed dead_zone_m (or be null: the paper's action)")


@dataclass(frozen=True)
class RandomizationParams:
    """Domain randomisation of the behaviour coefficients (``params.yaml: env.randomization``).

    Each coefficient is drawn from a Gaussian with the range's middle as mean and
    ``std_fraction`` of its width as standard deviation, clipped to the range.

    :param separation: (low, high) (paper: 0.5-1.5)
    :param alignment: (low, high) (paper: 8-12)
    :param cohesion: (low, high) (paper: 3-7)
    :param fear: (low, high) (paper: 8-12)
    :param std_fraction: standard deviation as a fraction of the range width
    """

    separation: tuple[float, float] = (0.5, 1.5)
    alignment: tuple[float, float] = (8.0, 12.0)
    cohesion: tuple[float, float] = (3.0, 7.0)
    fear: tuple[float, float] = (8.0, 12.0)
    std_fraction: float = 0.25

    def __post_init__(self) -> None:
        for name in RANDOMISED_COEFFICIENTS:
            low, high = getattr(self, name)
            if not (math.isfinite(low) and math.isfinite(high) and 0 <= low <= high):
                raise ParamsError(
                    "params.yaml", f"env.randomization.{name}", "expected [low, high] with 0 <= low <= high"
                )
        if self.std_fraction < 0:
            raise ParamsError("params.yaml", "env.randomization.std_fraction", "must be >= 0")

    def draw(self, base: Coefficients, rng: np.random.Generator) -> Coefficients:
        """``base`` with the randomised coefficients drawn from ``rng`` (fixed order)."""
        values = {}
        for name in RANDOMISED_COEFFICIENTS:
            low, high = getattr(self, name)
            mean, std = 0.5 * (low + high), self.std_fraction * (high - low)
            values[name] = float(np.clip(rng.normal(mean, std), low, high)) if std > 0 else mean
        return dataclasses.replace(base, **values)


@dataclass(frozen=True)
class EnvParams:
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

    frame_skip: int = 5
    frame_stack: int = 4
    n_sheep: tuple[int, int] = (5, 6)
    observation: ObservationParams = ObservationParams()
    action: ActionParams = ActionParams()
    reward: RewardParams = RewardParams()
    randomization: RandomizationParams = RandomizationParams()
    render_px_per_m: float = 10.0
    parallel_threshold: int = 64
    sim: SimParams = field(default_factory=SimParams)
    coefficients: Coefficients = field(default_factory=Coefficients)

    def __post_init__(self) -> None:
        if self.frame_skip < 1:
            raise ParamsError("params.yaml", "env.frame_skip", "must be >= 1")
        if self.frame_stack < 1:
            raise ParamsError("params.yaml", "env.frame_stack", "must be >= 1")
        low, high = self.n_sheep
        if not 1 <= low <= high:
            raise ParamsError("params.yaml", "env.n_sheep", "expected [low, high] with 1 <= low <= high")
        if self.render_px_per_m <= 0:
            raise ParamsError("params.yaml", "env.render_px_per_m", "must be positive")
        if self.parallel_threshold < 1:
            raise ParamsError("params.yaml", "env.parallel_threshold", "must be >= 1")


# ---------------------------------------------------------------------------------------
# reading params.yaml


def _mapping(data: Any, source: str, where: str) -> dict:
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ParamsError(source, where, "expected a mapping")
    return data


def _pair(value: Any, source: str, where: str, kind: type) -> tuple:
    if isinstance(value, (int, float)) and not isinstance(value, bool) and kind is int:
        value = [value, value]
    if (
        not isinstance(value, (list, tuple))
        or len(value) != 2
        or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value)
    ):
        raise ParamsError(source, where, f"expected [low, high], got {value!r}")
    if kind is int and any(float(v) != int(v) for v in value):
        raise ParamsError(source, where, f"expected integers, got {value!r}")
    return tuple(kind(v) for v in value)


def observation_params_from_dict(
    data: Any, px_per_m: float, source: str = "params.yaml", where: str = "env.observation"
) -> ObservationParams:
    """An :class:`ObservationParams` from its section (``values`` nested)."""
    data = dict(_mapping(data, source, where))
    if "px_per_m" in data:
        raise ParamsError(source, f"{where}.px_per_m", "the pixel scale is world.px_per_m (one scale for all pictures)")
    values = PixelValues()
    if "values" in data:
        values = dataclass_from_section(PixelValues, data.pop("values"), source, f"{where}.values")
    base = dataclass_from_section(ObservationParams, data, source, where)
    return dataclasses.replace(base, px_per_m=float(px_per_m), values=values)


def randomization_from_dict(
    data: Any, source: str = "params.yaml", where: str = "env.randomization"
) -> RandomizationParams:
    """A :class:`RandomizationParams` from its section."""
    data = _mapping(data, source, where)
    check_keys(data, {f.name for f in dataclasses.fields(RandomizationParams)}, source, where)
    kwargs: dict[str, Any] = {}
    for name in RANDOMISED_COEFFICIENTS:
        if name in data:
            kwargs[name] = _pair(data[name], source, f"{where}.{name}", float)
    if "std_fraction" in data:
        kwargs["std_fraction"] = dataclass_from_section(
            RandomizationParams, {"std_fraction": data["std_fraction"]}, source, where
        ).std_fraction
    return RandomizationParams(**kwargs)


def env_params_from_params(params: Mapping, source: str = "params.yaml") -> EnvParams:
    """Build :class:`EnvParams` from the whole params mapping (sections ``env``, ``world``,
    ``sim``, ``behaviour``; a missing section keeps the defaults).

    :raises ParamsError: naming the key at fault
    """
    env = _mapping(params.get(SECTION), source, SECTION)
    nested = {"observation", "action", "reward", "randomization"}
    flat = {"frame_skip", "frame_stack", "n_sheep", "render_px_per_m", "parallel_threshold"}
    check_keys(env, nested | flat, source, SECTION)
    world = _mapping(params.get("world"), source, "world")
    px_per_m = world.get("px_per_m", ObservationParams.px_per_m)
    if isinstance(px_per_m, bool) or not isinstance(px_per_m, (int, float)) or not px_per_m > 0:
        raise ParamsError(source, "world.px_per_m", f"expected a positive number, got {px_per_m!r}")
    kwargs: dict[str, Any] = {}
    scalars = {k: env[k] for k in ("frame_skip", "frame_stack", "render_px_per_m", "parallel_threshold") if k in env}
    if scalars:
        kwargs.update(dataclasses.asdict(dataclass_from_section(_EnvScalars, scalars, source, SECTION)))
        kwargs = {k: v for k, v in kwargs.items() if k in scalars}
    if "n_sheep" in env:
        kwargs["n_sheep"] = _pair(env["n_sheep"], source, f"{SECTION}.n_sheep", int)
    kwargs["observation"] = observation_params_from_dict(env.get("observation"), float(px_per_m), source)
    kwargs["action"] = dataclass_from_section(ActionParams, env.get("action"), source, f"{SECTION}.action")
    kwargs["reward"] = dataclass_from_section(RewardParams, env.get("reward"), source, f"{SECTION}.reward")
    kwargs["randomization"] = randomization_from_dict(env.get("randomization"), source)
    if "sim" in params:
        kwargs["sim"] = SimParams.from_dict(_mapping(params["sim"], source, "sim"), source)
    if "behaviour" in params:
        kwargs["coefficients"] = dataclass_from_section(Coefficients, params["behaviour"], source, "behaviour")
    return EnvParams(**kwargs)


@dataclass(frozen=True)
class _EnvScalars:
    """The flat keys of ``env`` (typed through :func:`dataclass_from_section`)."""

    frame_skip: int = 5
    frame_stack: int = 4
    render_px_per_m: float = 10.0
    parallel_threshold: int = 64
