"""``herdflow/Herd-v0``: the learning environment of DESIGN §5 as a ``gymnasium.Env``.

Typical use::

    import gymnasium, herdflow                       # importing herdflow registers the id
    env = gymnasium.make("herdflow/Herd-v0", scenario="map.yaml", n_sheep=7)
    obs, info = env.reset(seed=0)                    # obs: uint8 (4, 84, 84)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

- **observation**: the last ``frame_stack`` (4) frames of :mod:`herdflow.env.observation`,
  channel-first uint8, stacked by :class:`herdflow.env.stack.FrameStacker`;
- **action**: ``Discrete(8)``: direction k * 45 degrees (counter-clockwise from +x), a fixed
  force plus clipped Gaussian angle noise, held for ``frame_skip`` (5) simulation steps;
- **reward**: :mod:`herdflow.env.reward`; ``terminated`` on success or a radius/distance
  failure, ``truncated`` on the episode's step limit (counted in simulation steps).

The keyword options (all optional) choose the maps, the flock and the field; see
:func:`env_settings`. The vectorised twin is :class:`herdflow.env.vec_env.HerdVecEnv`.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import gymnasium
import numpy as np
from gymnasium import spaces

from herdflow.env.config import EnvParams, env_params_from_params, randomization_from_dict
from herdflow.env.core import HerdBatch
from herdflow.env.maps import (
    FieldSpec,
    FixedScenarios,
    PerturbedThreeLayer,
    ScenarioSource,
    ScenarioSpec,
    family_scenarios,
    field_params_from,
    load_scenario_spec,
)
from herdflow.env.reward import RewardParams
from herdflow.env.world_view import WorldView
from herdflow.errors import HerdflowError
from herdflow.field.potential import FieldParams
from herdflow.params import dataclass_from_section, load_params
from herdflow.scenario.layouts import SHORT_FENCES_FOR_GAPS, LayoutGeometry, MaxSteps, PerturbationBounds
from herdflow.sim import Coefficients, SimParams

# Without a scenario or family: the fixed six-fence three-layer map (3 gaps) of the
# paper's robustness experiments (ours: any map would do; this one needs every skill).
DEFAULT_FAMILY = "three-layer"
DEFAULT_VARIANTS = (3,)


@dataclass
class EnvSettings:
    """Everything resolved from the keyword options, shared by the single and vec envs.

    :param source: where each episode's map comes from
    :param params: environment parameters
    :param n_sheep: (low, high) sheep per episode
    :param randomize: randomise the behaviour coefficients per episode
    :param max_steps: episode limit for all episodes (None: each map's own)
    :param base_field: field parameters used for maps given through ``reset(options=)``
    """

    source: ScenarioSource
    params: EnvParams
    n_sheep: tuple[int, int]
    randomize: bool
    max_steps: int | None
    base_field: FieldParams

    def make_batch(self, n_slots: int) -> HerdBatch:
        return HerdBatch(n_slots, self.source, self.params, self.n_sheep, self.randomize, self.max_steps,
                         option_field_params=self.base_field)


def _params_mapping(params: EnvParams | Mapping | str | os.PathLike | None) -> tuple[EnvParams, Mapping]:
    """The env parameters and the raw params mapping (empty when given an EnvParams)."""
    if params is None:
        return EnvParams(), {}
    if isinstance(params, EnvParams):
        return params, {}
    if isinstance(params, (str, os.PathLike)):
        raw = load_params(params)
        return env_params_from_params(raw, os.path.basename(os.fspath(params))), raw
    if isinstance(params, Mapping):
        return env_params_from_params(params), params
    raise HerdflowError("params: expected EnvParams, a params mapping or a params.yaml path, "
                        f"got {type(params).__name__}")


def _layout_settings(raw: Mapping) -> tuple[PerturbationBounds, LayoutGeometry, MaxSteps]:
    """Perturbation bounds, layout sizes and family limits from the ``scenarios`` section."""
    if "scenarios" not in raw:
        return PerturbationBounds(), LayoutGeometry(), MaxSteps()
    from herdflow.scenario.config import scenarios_config_from_params

    cfg = scenarios_config_from_params(dict(raw))
    return cfg.perturbation, cfg.geometry, cfg.max_steps


def _sheep_range(n_sheep: int | Sequence[int] | None, default: tuple[int, int]) -> tuple[int, int]:
    if n_sheep is None:
        return default
    if isinstance(n_sheep, (int, np.integer)) and not isinstance(n_sheep, bool):
        return int(n_sheep), int(n_sheep)
    values = list(n_sheep)
    if len(values) != 2 or any(isinstance(v, bool) or int(v) != v for v in values):
        raise HerdflowError(f"n_sheep: expected a count or [low, high], got {n_sheep!r}")
    low, high = int(values[0]), int(values[1])
    if not 1 <= low <= high:
        raise HerdflowError(f"n_sheep: expected 1 <= low <= high, got {n_sheep!r}")
    return low, high


def env_settings(
    scenario: ScenarioSpec | Sequence[ScenarioSpec] | None = None,
    *,
    family: str | None = None,
    family_variants: Sequence[int] | None = None,
    perturb: bool = False,
    keep_gap_count: bool = False,
    n_sheep: int | Sequence[int] | None = None,
    randomize_coefficients: bool | Mapping[str, Sequence[float]] = False,
    coefficients: Coefficients | Mapping[str, float] | None = None,
    field: FieldSpec | Sequence[FieldSpec] = None,
    max_steps: int | None = None,
    reward: RewardParams | Mapping[str, float] | None = None,
    params: EnvParams | Mapping | str | os.PathLike | None = None,
) -> EnvSettings:
    """Resolve the environment's keyword options.

    :param scenario: one map (a :class:`Scenario` or a scenario file) or a list of maps,
        one drawn uniformly per episode
    :param family: instead of ``scenario``: ``"lattice"``, ``"pachinko"`` or
        ``"three-layer"``; default (neither given) the six-fence three-layer map
    :param family_variants: goal numbers (lattice, pachinko) or gap counts (three-layer);
        default all
    :param perturb: three-layer only: a new perturbed map every episode (DESIGN §3)
    :param keep_gap_count: with ``perturb``: keep each variant's gap count (test maps)
        instead of letting short fences appear and vanish (training maps)
    :param n_sheep: a fixed count, or [low, high] drawn uniformly per episode; default
        ``params.n_sheep``
    :param randomize_coefficients: True draws the behaviour coefficients per episode from
        the clipped Gaussians of ``params.randomization``; a mapping such as
        ``{"alignment": [13, 17]}`` also replaces those ranges
    :param coefficients: the fixed behaviour coefficients (default: params ``behaviour``)
    :param field: field parameters: a :class:`FieldParams`, a mapping of some of its keys,
        or the path of a ``field`` stage ``field.json``; a list gives one per map of a
        ``scenario`` list; default: params ``field.potential`` if present, else defaults
    :param max_steps: episode limit in simulation steps (default: each map's own)
    :param reward: reward constants replacing ``params.reward`` (a :class:`RewardParams`
        or a mapping of some of its keys, e.g. ``{"radius_terminate_m": 10.0}``)
    :param params: an :class:`EnvParams`, a parsed params mapping, or a params.yaml path
    """
    env_params, raw = _params_mapping(params)
    base_field = FieldParams()
    field_section = raw.get("field") if isinstance(raw.get("field"), Mapping) else None
    if field_section and isinstance(field_section.get("potential"), Mapping):
        base_field = FieldParams.from_dict(dict(field_section["potential"]))
    if coefficients is not None:
        if isinstance(coefficients, Mapping):
            coefficients = dataclass_from_section(Coefficients, dict(coefficients), "coefficients", "coefficients")
        if not isinstance(coefficients, Coefficients):
            raise HerdflowError("coefficients: expected Coefficients or a mapping of them")
        env_params = dataclasses.replace(env_params, coefficients=coefficients)
    randomize = bool(randomize_coefficients)
    if isinstance(randomize_coefficients, Mapping):
        ranges = dataclasses.asdict(env_params.randomization)
        ranges.update({k: list(v) if isinstance(v, (list, tuple)) else v for k, v in randomize_coefficients.items()})
        randomization = randomization_from_dict(ranges, "randomize_coefficients", "randomize_coefficients")
        env_params = dataclasses.replace(env_params, randomization=randomization)
    if reward is not None:
        if isinstance(reward, Mapping):
            merged = {**dataclasses.asdict(env_params.reward), **reward}
            reward = dataclass_from_section(RewardParams, merged, "reward", "reward")
        if not isinstance(reward, RewardParams):
            raise HerdflowError("reward: expected RewardParams or a mapping of them")
        env_params = dataclasses.replace(env_params, reward=reward)
    bounds, geometry, limits = _layout_settings(raw)

    if scenario is not None and family is not None:
        raise HerdflowError("give either scenario= or family=, not both")
    field_is_list = isinstance(field, (list, tuple))
    source: ScenarioSource
    if perturb:
        if (family or DEFAULT_FAMILY) != "three-layer" or scenario is not None:
            raise HerdflowError("perturb: only the three-layer family has a perturbation")
        if field_is_list:
            raise HerdflowError("field: perturbed maps share one set of field parameters")
        gaps = family_variants or sorted(SHORT_FENCES_FOR_GAPS)
        source = PerturbedThreeLayer(gaps, field_params_from(field, base_field), bounds, geometry, limits.three_layer,
                                     keep_gap_count)
    else:
        if scenario is None:
            maps = family_scenarios(family or DEFAULT_FAMILY, family_variants or (None if family else DEFAULT_VARIANTS),
                                    geometry, limits)
        elif isinstance(scenario, (list, tuple)):
            maps = [load_scenario_spec(s) for s in scenario]
        else:
            maps = [load_scenario_spec(scenario)]
        if field_is_list:
            if len(field) != len(maps):
                raise HerdflowError(f"field: got {len(field)} entries for {len(maps)} maps")
            per_map = [field_params_from(f, base_field) for f in field]
        else:
            per_map = field_params_from(field, base_field)
        source = FixedScenarios(maps, per_map)
    return EnvSettings(source=source, params=env_params, n_sheep=_sheep_range(n_sheep, env_params.n_sheep),
                       randomize=randomize, max_steps=max_steps, base_field=base_field)


def observation_space(params: EnvParams) -> spaces.Box:
    """uint8 (frame_stack, size, size), channel-first."""
    size = params.observation.size_px
    return spaces.Box(low=0, high=255, shape=(params.frame_stack, size, size), dtype=np.uint8)


def action_space(params: EnvParams) -> spaces.Discrete:
    return spaces.Discrete(params.action.n_actions)


def render_world(batch: HerdBatch, view: WorldView, e: int) -> np.ndarray:
    """The ``rgb_array`` picture of slot ``e``."""
    data = batch.maps[e]
    if data is None:
        raise HerdflowError("render: call reset() first")
    state = batch.state
    alive = state.alive[e]
    return view.draw(data, state.positions[e][alive], state.shepherd_position[e], batch.flock_center[e],
                     float(batch.flock_radius[e]), batch.field_target[e])


class HerdEnv(gymnasium.Env):
    """Herding a flock to the goal with a fear-driven shepherd (DESIGN §5).

    :param scenario: the map(s); see :func:`env_settings` for every keyword option
    :param render_mode: None or ``"rgb_array"`` (the whole world, for people)
    """

    metadata = {"render_modes": ["rgb_array"],
                "render_fps": round(1.0 / (SimParams.dt * EnvParams.frame_skip))}

    def __init__(self, scenario: ScenarioSpec | Sequence[ScenarioSpec] | None = None, *,
                 render_mode: str | None = None, **options: Any) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise HerdflowError(f"render_mode: expected None or 'rgb_array', got {render_mode!r}")
        self.settings = env_settings(scenario, **options)
        self.params = self.settings.params
        self.batch = self.settings.make_batch(1)
        self.observation_space = observation_space(self.params)
        self.action_space = action_space(self.params)
        self.render_mode = render_mode
        self._view: WorldView | None = None

    @property
    def state(self):
        """The simulator state (a one-episode :class:`herdflow.sim.FlockState`)."""
        return self.batch.state

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode: new map (per the source), flock, coefficients and seed.

        :param seed: seeds ``np_random``, the source of every draw of the episode
        :param options: ``scenario`` and/or ``n_sheep`` for this episode only
        """
        super().reset(seed=seed)
        info = self.batch.reset_slot(0, self.np_random, options)
        return self.batch.stacker.observation(0), info

    def step(self, action):
        if self.batch.maps[0] is None:
            raise HerdflowError("step: call reset() first")
        outcome = self.batch.step(np.asarray([action]), [self.np_random])
        return (self.batch.stacker.observation(0), float(outcome.total[0]), bool(outcome.terminated[0]),
                bool(outcome.truncated[0]), self.batch.step_infos(outcome)[0])

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._view is None:
            self._view = WorldView(self.params.render_px_per_m, self.params.observation)
        return render_world(self.batch, self._view, 0)
