"""``herdflow/Herd-v0``: the learning environment as a ``gymnasium.Env``.

Typical use::

    import gymnasium, herdflow                       # importing herdflow registers the id
    env = gymnasium.make("herdflow/Herd-v0", scenario="map.yaml", n_sheep=7)
    obs, info = env.reset(seed=0)                    # obs: uint8 (4, 84, 84)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())

or, without the registry, through a named constructor::

    env = HerdEnv.from_scenario("map.yaml", n_sheep=7)
    env = HerdEnv.from_family("three-layer", perturb=True, randomize_coefficients=True)

:class:`HerdEnv` documents the MDP (``docs/env.md`` has the full specification). The
keyword options of ``gymnasium.make`` are resolved by :func:`env_settings` into one typed
:class:`EnvSettings`; the env classes take its typed fields. The vectorised twin,
:class:`herdflow.env.vec_env.HerdVecEnv`, resolves its options through the same function.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import gymnasium
import numpy as np
from gymnasium import spaces

from herdflow.env.config import EnvParams, RandomizationParams, env_params_from_params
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
from herdflow.env.state import state_size
from herdflow.env.world_view import WorldView
from herdflow.errors import HerdflowError, OptionsError
from herdflow.field.potential import FieldParams
from herdflow.loader import check_sections, dataclass_from_section, load_params
from herdflow.scenario.config import scenarios_config_from_params
from herdflow.scenario.layouts import SHORT_FENCES_FOR_GAPS, LayoutGeometry, MaxSteps, PerturbationBounds
from herdflow.sim import Coefficients, SimParams

# The evaluation's draw of coefficients, not a second one.
from herdflow.sim.params import CoefficientDistribution

# Without a scenario or family: the fixed six-fence three-layer map (3 gaps) of the
# paper's robustness experiments (ours: any map would do; this one needs every skill).
DEFAULT_FAMILY = "three-layer"
DEFAULT_VARIANTS = (3,)
RENDER_MODES = ("rgb_array",)

# The forms the keyword options take (resolved by env_settings).
ParamsSpec = EnvParams | Mapping[str, Any] | str | os.PathLike | None
SheepSpec = int | Sequence[int] | None
# True, ranges replacing env.randomization's, or a herdflow.sim.params.CoefficientDistribution.
RandomizeSpec = bool | Mapping[str, Sequence[float]] | Any
CoefficientsSpec = Coefficients | Mapping[str, float] | None
RewardSpec = RewardParams | Mapping[str, float] | None


@dataclass(frozen=True)
class EnvSettings:
    """What the episodes of an env are drawn from: the typed form of every option,
    shared by :class:`HerdEnv` and :class:`herdflow.env.vec_env.HerdVecEnv`.

    :param source: where each episode's map comes from (and its field parameters)
    :param params: environment parameters
    :param n_sheep: (low, high) sheep per episode, drawn uniformly; None: ``params.n_sheep``
    :param randomize_coefficients: draw the behaviour coefficients per episode from
        ``params.randomization`` (else ``params.coefficients`` every episode), or from a
        :class:`~herdflow.sim.params.CoefficientDistribution` (some uniformly in their
        ranges, as the evaluation's cells draw them)
    :param max_steps: episode limit in simulation steps for every episode (None: each map's own)
    :param reset_field: field parameters of a map given through ``reset(options={"scenario": ...})``
    :raises HerdflowError: on a bad sheep range
    """

    source: ScenarioSource
    params: EnvParams = EnvParams()
    n_sheep: tuple[int, int] | None = None
    randomize_coefficients: Any = False
    max_steps: int | None = None
    reset_field: FieldParams = FieldParams()

    def __post_init__(self) -> None:
        object.__setattr__(self, "n_sheep", _sheep_range(self.n_sheep, self.params.n_sheep))

    def keywords(self) -> dict:
        """Every setting but ``source`` and ``params``, as the keyword arguments of the envs."""
        return {
            "n_sheep": self.n_sheep,
            "randomize_coefficients": self.randomize_coefficients,
            "max_steps": self.max_steps,
            "reset_field": self.reset_field,
        }

    def make_batch(self, n_slots: int) -> HerdBatch:
        """The batched engine of ``n_slots`` episodes."""
        return HerdBatch(
            n_slots,
            self.source,
            self.params,
            self.n_sheep,
            self.randomize_coefficients,
            self.max_steps,
            option_field_params=self.reset_field,
        )


def check_seed(seed: int | None, source: str = "reset") -> None:
    """:raises OptionsError: unless ``seed`` is None or an integer >= 0 (numpy's seeding
    takes no negative numbers, and would say so in a traceback)"""
    if seed is not None and not (isinstance(seed, (int, np.integer)) and seed >= 0):
        raise OptionsError(source, "seed", f"must be an integer >= 0, got {seed!r}")


def check_render_mode(render_mode: str | None) -> None:
    """:raises HerdflowError: unless ``render_mode`` is None or ``"rgb_array"``"""
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise HerdflowError(f"render_mode: expected None or 'rgb_array', got {render_mode!r}")


def _params_mapping(params: ParamsSpec) -> tuple[EnvParams, Mapping]:
    """The env parameters and the raw params mapping (empty when given an EnvParams)."""
    if params is None:
        return EnvParams(), {}
    if isinstance(params, EnvParams):
        return params, {}
    if isinstance(params, (str, os.PathLike)):
        raw = load_params(params)
        return env_params_from_params(raw, os.path.basename(os.fspath(params))), raw
    if isinstance(params, Mapping):
        check_sections(params, "params.yaml")
        return env_params_from_params(params), params
    raise HerdflowError(
        f"params: expected EnvParams, a params mapping or a params.yaml path, got {type(params).__name__}"
    )


def _layout_settings(raw: Mapping) -> tuple[PerturbationBounds, LayoutGeometry, MaxSteps]:
    """Perturbation bounds, layout sizes and family limits from the ``scenarios`` section."""
    if "scenarios" not in raw:
        return PerturbationBounds(), LayoutGeometry(), MaxSteps()

    cfg = scenarios_config_from_params(dict(raw))
    return cfg.perturbation, cfg.geometry, cfg.max_steps


def _sheep_range(n_sheep: SheepSpec, default: tuple[int, int]) -> tuple[int, int]:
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
    n_sheep: SheepSpec = None,
    randomize_coefficients: RandomizeSpec = False,
    coefficients: CoefficientsSpec = None,
    field: FieldSpec | Sequence[FieldSpec] = None,
    max_steps: int | None = None,
    reward: RewardSpec = None,
    params: ParamsSpec = None,
) -> EnvSettings:
    """Resolve the keyword options of ``gymnasium.make("herdflow/Herd-v0", ...)`` (and of
    the named constructors) into :class:`EnvSettings`: the one place they are read.

    :param scenario: one map (a :class:`Scenario` or a scenario file) or a list of maps,
        one drawn uniformly per episode
    :param family: instead of ``scenario``: ``"lattice"``, ``"pachinko"`` or
        ``"three-layer"``; default (neither given) the six-fence three-layer map
    :param family_variants: goal numbers (lattice, pachinko) or gap counts (three-layer);
        default all
    :param perturb: three-layer only: a new perturbed map every episode (the paper's
        training maps; ``docs/env.md``)
    :param keep_gap_count: with ``perturb``: keep each variant's gap count (test maps)
        instead of letting short fences appear and vanish (training maps)
    :param n_sheep: a fixed count, or [low, high] drawn uniformly per episode; default
        ``params.n_sheep``
    :param randomize_coefficients: True draws the behaviour coefficients per episode from
        the clipped Gaussians of ``params.randomization``; a mapping such as
        ``{"alignment": [13, 17]}`` also replaces those ranges
        ; a :class:`~herdflow.sim.params.CoefficientDistribution` draws its ranges
        uniformly over its base (the evaluation's draw, which then also gives the fixed
        coefficients)
    :param coefficients: the fixed behaviour coefficients (default: params ``behaviour``)
    :param field: field parameters: a :class:`FieldParams`, a mapping of some of its keys,
        or the path of a ``field`` stage ``field.json``; a list gives one per map of a
        ``scenario`` list; default: params ``field.potential`` if present, else defaults
    :param max_steps: episode limit in simulation steps (default: each map's own)
    :param reward: reward constants replacing ``params.reward`` (a :class:`RewardParams`
        or a mapping of some of its keys, e.g. ``{"radius_terminate_m": 10.0}``)
    :param params: an :class:`EnvParams`, a parsed params mapping, or a params.yaml path
        (a mapping or file also gives the ``field.potential`` defaults and the
        ``scenarios`` layout sizes, perturbation bounds and family step limits)
    :raises HerdflowError: on a bad option (a :class:`~herdflow.errors.ParamsError`
        naming the key for a bad params value)
    """
    env_params, raw = _params_mapping(params)
    base_field = FieldParams()
    field_section = raw.get("field") if isinstance(raw.get("field"), Mapping) else None
    if field_section and isinstance(field_section.get("potential"), Mapping):
        base_field = dataclass_from_section(FieldParams, dict(field_section["potential"]), "params", "field.potential")
    if coefficients is not None:
        if isinstance(coefficients, Mapping):
            coefficients = dataclass_from_section(Coefficients, dict(coefficients), "coefficients", "coefficients")
        if not isinstance(coefficients, Coefficients):
            raise HerdflowError("coefficients: expected Coefficients or a mapping of them")
        env_params = dataclasses.replace(env_params, coefficients=coefficients)
    randomize: Any = bool(randomize_coefficients)
    if isinstance(randomize_coefficients, Mapping):
        ranges = dataclasses.asdict(env_params.randomization)
        ranges.update({k: list(v) if isinstance(v, (list, tuple)) else v for k, v in randomize_coefficients.items()})
        randomization = dataclass_from_section(
            RandomizationParams, ranges, "randomize_coefficients", "randomize_coefficients"
        )
        env_params = dataclasses.replace(env_params, randomization=randomization)
    elif randomize_coefficients is not None and not isinstance(randomize_coefficients, bool):
        if not isinstance(randomize_coefficients, CoefficientDistribution):
            raise HerdflowError(
                "randomize_coefficients: expected true/false, a mapping of ranges or a CoefficientDistribution"
            )
        env_params = dataclasses.replace(env_params, coefficients=randomize_coefficients.base)
        randomize = randomize_coefficients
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
        source = PerturbedThreeLayer(
            gaps, field_params_from(field, base_field), bounds, geometry, limits.three_layer, keep_gap_count
        )
    else:
        if scenario is None:
            maps = family_scenarios(
                family or DEFAULT_FAMILY, family_variants or (None if family else DEFAULT_VARIANTS), geometry, limits
            )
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
    return EnvSettings(
        source=source,
        params=env_params,
        n_sheep=_sheep_range(n_sheep, env_params.n_sheep),
        randomize_coefficients=randomize,
        max_steps=max_steps,
        reset_field=base_field,
    )


def observation_space(params: EnvParams) -> spaces.Box:
    """uint8 (frame_stack, size, size), channel-first; float32 (size,) rows with the state
    observation (:mod:`herdflow.env.state`)."""
    obs = params.observation
    if obs.kind == "state":
        shape = (state_size(obs.nearest_sheep, obs.obstacle_rays),)
        return spaces.Box(low=-np.inf, high=np.inf, shape=shape, dtype=np.float32)
    size = obs.size_px
    return spaces.Box(low=0, high=255, shape=(params.frame_stack, size, size), dtype=np.uint8)


def action_space(params: EnvParams) -> spaces.Discrete:
    """One action per direction (plus the stop action when ``params.action.stop``)."""
    return spaces.Discrete(params.action.n_actions)


def render_world(batch: HerdBatch, view: WorldView, e: int) -> np.ndarray:
    """The ``rgb_array`` picture of slot ``e``."""
    data = batch.maps[e]
    if data is None:
        raise HerdflowError("render: call reset() first")
    state = batch.state
    alive = state.alive[e]
    return view.draw(
        data,
        state.positions[e][alive],
        state.shepherd_position[e],
        batch.flock_center[e],
        float(batch.flock_radius[e]),
        batch.field_target[e],
    )


class HerdEnv(gymnasium.Env):
    """Herd a flock of sheep through an obstacle field into a goal with one shepherd.

    ## Description

    The robotic shepherding task of Zhi & Lien, *Learning to Herd Amongst Obstacles from
    an Optimized Surrogate* (paper section IV-B). A flock of 5-6 simulated sheep
    (Reynolds boids: separation, alignment, cohesion, obstacle avoidance, and a fear force
    away from the shepherd within ``sim.fear_range`` = 6 m) stands in a walled world with
    polygonal obstacles. The agent is the shepherd: it picks the direction of a fixed force
    on itself and must drive the flock, which only flees from it, into the goal disc. A
    potential field over the map, optimised offline (the "surrogate"), shapes the reward
    and is drawn in the observation. The maps come from a scenario file, a list of them,
    or a family of the paper (``lattice``, ``pachinko``, ``three-layer``, optionally a new
    perturbed three-layer map every episode, the paper's training distribution). The
    full specification, with every constant, is ``docs/env.md``.

    ## Action Space

    ``Discrete(8)`` (``env.action.directions``); ``Discrete(9)`` with ``env.action.stop``.

    | Action     | Force on the shepherd                                         |
    |------------|---------------------------------------------------------------|
    | k in 0..7  | 15 N towards k * 45 degrees, counter-clockwise from +x (east) |
    | 8 (stop)   | none (only with ``env.action.stop``; the paper has none)      |

    Gaussian angle noise (std 11.25 degrees, clipped to +-22.5 degrees) is added to the
    direction, one draw per agent step, and the force is held for ``frame_skip`` = 5
    simulation steps of 0.05 s (one agent step = 0.25 s).

    ## Observation Space

    ``Box(0, 255, (4, 84, 84), uint8)``: the last ``frame_stack`` = 4 frames, channel-first,
    oldest first (after a reset every position holds the first frame). A frame is the
    84 x 84 crop of the world at 5 px/m (16.8 m across), centred on the shepherd, north up.
    Each kind of thing has its own value (``env.observation.values``):

    | Value        | Kind                                                              |
    |--------------|-------------------------------------------------------------------|
    | 0            | free space                                                        |
    | 20 k, k<=8   | group blob: 20 per sheep whose 1 m disc covers the pixel          |
    | 50           | field line: flock centre towards the lowest potential within 5 m, |
    |              | doubled, drawn outward from the bounding circle                   |
    | 110          | velocity line: the flock's mean velocity x 2 s, doubled, likewise |
    | 170          | bounding circle: flock radius + 1 m                               |
    | 190          | flock centre, on the border towards it (only when out of view)    |
    | 210          | goal centre (on the border towards it when out of view)           |
    | 230          | obstacles                                                         |
    | 240          | walls (everything outside the world)                              |
    | 255          | the shepherd, the 3 x 3 centre block                              |

    ## Rewards

    The sum of six terms (``info["reward_terms"]``), from the state at the end of the
    frame skip (defaults of ``env.reward``; the paper's thresholds in brackets):

    - ``projection``: the fear force the shepherd puts on each sheep, projected on the
      field force at the sheep, flock mean in [-1, 1], times 2: in [-2, +2];
    - ``no_push``: -0.1 when no sheep is within the fear range;
    - ``radius``: -2 while the flock radius exceeds 12 m (6 m);
    - ``distance``: -1 while the shepherd is over 20 m (12 m) from the flock centre;
    - ``terminal``: +20 on success, -20 on a failure or a time-out;
    - ``progress`` (not in the paper; 0 by default): ``progress_scale`` per metre by which
      the flock's mean distance to the goal along free cells shrank during the step.

    ## Starting State

    Each ``reset`` draws, in this order and from the episode's generator (``np_random``):
    the map (per the source), the sheep count (uniform in ``n_sheep``, default [5, 6]),
    the behaviour coefficients when ``randomize_coefficients`` (clipped Gaussians of
    ``env.randomization``, e.g. alignment in [8, 12]; else ``behaviour``), and the
    simulator's seed. The sheep are placed around the map's start centre (Gaussian, the
    start radius as standard deviation, each where its body fits and the centre sees it),
    with random headings at 1 m/s; the shepherd at rest, at the map's shepherd start when it
    gives one, else behind the flock, away from the goal.

    ## Episode End

    - Termination: success, every sheep inside the goal disc; or failure, the flock radius
      above 25 m (8 m) or the shepherd over 35 m (16 m) from the flock centre;
    - Truncation: the episode's step limit, counted in simulation steps (``max_steps``,
      else the map's own, else ``sim.default_max_steps``).

    ``info["termination"]`` says which (``"success"``, ``"radius"``, ``"distance"``,
    ``"timeout"``; ``"running"`` before the end) and ``info["is_success"]`` whether it
    succeeded. ``reset`` infos hold the map name, ``n_sheep``, ``coefficients``, ``sim_seed``
    and ``max_steps``; ``step`` infos the reward terms, ``flock_radius_m``,
    ``shepherd_distance_m`` and ``sim_step``. ``reset(options=...)`` takes ``scenario``,
    ``n_sheep``, ``flock_advance_m`` (a curriculum's head start along the map's
    field; the reset info then says how many metres the start moved), ``flock_back_m``
    (the same path, counted back from the goal's edge) and ``max_steps`` (a shorter step
    limit) for one episode.

    ## Arguments

    The constructor takes the resolved, typed settings; the named constructors build them
    for the usual cases, and ``gymnasium.make`` takes the keyword options of
    :func:`env_settings`::

        HerdEnv.from_scenario("map.yaml", n_sheep=7)               # one map, or a list
        HerdEnv.from_family("lattice", variants=[1, 5])            # the paper's maps
        HerdEnv.from_family("three-layer", perturb=True, randomize_coefficients=True,
                            params="params.yaml")                   # the training distribution
        gymnasium.make("herdflow/Herd-v0", family="pachinko", n_sheep=[5, 6])

    :param source: where each episode's map comes from (a
        :class:`~herdflow.env.maps.ScenarioSource`: ``FixedScenarios`` or ``PerturbedThreeLayer``)
    :param params: environment parameters (default: params.yaml's defaults)
    :param n_sheep: (low, high) sheep per episode, drawn uniformly; None: ``params.n_sheep``
    :param randomize_coefficients: draw the behaviour coefficients per episode from
        ``params.randomization``
    :param max_steps: episode limit in simulation steps (None: each map's own)
    :param reset_field: field parameters of a map given through ``reset(options=)``
        (default :class:`FieldParams` defaults)
    :param render_mode: None or ``"rgb_array"`` (a picture of the whole world, for people)

    ## Version History

    - v0: the paper's environment, with the reward thresholds widened for our flock
      (``params.yaml: env.reward``) and the lines drawn from the bounding circle
      (``env.observation.lines_from_circle``).
    """

    metadata = {"render_modes": list(RENDER_MODES), "render_fps": round(1.0 / (SimParams.dt * EnvParams.frame_skip))}

    def __init__(
        self,
        source: ScenarioSource,
        params: EnvParams = EnvParams(),
        *,
        n_sheep: tuple[int, int] | None = None,
        randomize_coefficients: Any = False,
        max_steps: int | None = None,
        reset_field: FieldParams = FieldParams(),
        render_mode: str | None = None,
    ) -> None:
        check_render_mode(render_mode)
        self.settings = EnvSettings(source, params, n_sheep, randomize_coefficients, max_steps, reset_field)
        self.params = self.settings.params
        self.batch = self.settings.make_batch(1)
        self.observation_space = observation_space(self.params)
        self.action_space = action_space(self.params)
        self.render_mode = render_mode
        self._view: WorldView | None = None

    # -- named constructors ---------------------------------------------------------------

    @classmethod
    def from_settings(cls, settings: EnvSettings, render_mode: str | None = None) -> HerdEnv:
        """The env of resolved :class:`EnvSettings`."""
        return cls(settings.source, settings.params, **settings.keywords(), render_mode=render_mode)

    @classmethod
    def from_scenario(
        cls,
        scenario: ScenarioSpec | Sequence[ScenarioSpec],
        *,
        field: FieldSpec | Sequence[FieldSpec] = None,
        n_sheep: SheepSpec = None,
        randomize_coefficients: RandomizeSpec = False,
        coefficients: CoefficientsSpec = None,
        reward: RewardSpec = None,
        max_steps: int | None = None,
        params: ParamsSpec = None,
        render_mode: str | None = None,
    ) -> HerdEnv:
        """Episodes on one map, or on a list of maps drawn uniformly per episode.

        :param scenario: a :class:`~herdflow.scenario.Scenario` or a scenario file, or a list
        :param field: one set of field parameters, or one per map of a list (a
            :class:`FieldParams`, a mapping of some of its keys, or a ``field.json``)
        :param n_sheep: a count, or (low, high) drawn per episode
        :param render_mode: None or ``"rgb_array"``

        The other keywords are those of :func:`env_settings`, with the same meaning.
        """
        settings = env_settings(
            scenario,
            field=field,
            n_sheep=n_sheep,
            randomize_coefficients=randomize_coefficients,
            coefficients=coefficients,
            reward=reward,
            max_steps=max_steps,
            params=params,
        )
        return cls.from_settings(settings, render_mode)

    @classmethod
    def from_family(
        cls,
        family: str,
        variants: Sequence[int] | None = None,
        *,
        perturb: bool = False,
        keep_gap_count: bool = False,
        field: FieldSpec | Sequence[FieldSpec] = None,
        n_sheep: SheepSpec = None,
        randomize_coefficients: RandomizeSpec = False,
        coefficients: CoefficientsSpec = None,
        reward: RewardSpec = None,
        max_steps: int | None = None,
        params: ParamsSpec = None,
        render_mode: str | None = None,
    ) -> HerdEnv:
        """Episodes on the maps of one of the paper's families, drawn uniformly per episode.

        :param family: ``"lattice"``, ``"pachinko"`` or ``"three-layer"``
        :param variants: goal numbers (lattice, pachinko) or gap counts (three-layer); default all
        :param perturb: three-layer only: a new perturbed map every episode (the training maps)
        :param keep_gap_count: with ``perturb``: keep each variant's gap count (the test maps)
        :param field: the field parameters of every map, or one per variant (not with ``perturb``)
        :param render_mode: None or ``"rgb_array"``

        The other keywords are those of :func:`env_settings`, with the same meaning (with
        ``params`` a params.yaml, its ``scenarios`` section sizes the maps).
        """
        settings = env_settings(
            family=family,
            family_variants=variants,
            perturb=perturb,
            keep_gap_count=keep_gap_count,
            field=field,
            n_sheep=n_sheep,
            randomize_coefficients=randomize_coefficients,
            coefficients=coefficients,
            reward=reward,
            max_steps=max_steps,
            params=params,
        )
        return cls.from_settings(settings, render_mode)

    @classmethod
    def from_options(cls, **options: Any) -> HerdEnv:
        """The env of ``gymnasium.make("herdflow/Herd-v0", **options)``: every keyword of
        :func:`env_settings`, and ``render_mode``."""
        options = dict(options)
        render_mode = options.pop("render_mode", None)
        return cls.from_settings(env_settings(**options), render_mode)

    # -- the Gymnasium API ----------------------------------------------------------------

    @property
    def state(self):
        """The simulator state (a one-episode :class:`herdflow.sim.FlockState`)."""
        return self.batch.state

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode: new map (per the source), flock, coefficients and seed.

        :param seed: seeds ``np_random``, the source of every draw of the episode
        :param options: ``scenario``, ``n_sheep``, ``flock_advance_m`` or ``flock_back_m``,
            and ``max_steps`` for this episode only
        :raises OptionsError: for a negative seed
        """
        check_seed(seed)
        super().reset(seed=seed)
        info = self.batch.reset_slot(0, self.np_random, options)
        return self.batch.stacker.observation(0), info

    def step(self, action):
        if self.batch.maps[0] is None:
            raise HerdflowError("step: call reset() first")
        outcome = self.batch.step(np.asarray([action]), [self.np_random])
        return (
            self.batch.stacker.observation(0),
            float(outcome.total[0]),
            bool(outcome.terminated[0]),
            bool(outcome.truncated[0]),
            self.batch.step_infos(outcome)[0],
        )

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._view is None:
            self._view = WorldView(self.params.render_px_per_m, self.params.observation)
        return render_world(self.batch, self._view, 0)


def make_herd_env(**options: Any) -> HerdEnv:
    """The registered entry point of ``herdflow/Herd-v0``: :meth:`HerdEnv.from_options`.

    Every keyword accepted by ``gymnasium.make("herdflow/Herd-v0", ...)`` is one of
    :func:`env_settings` (or ``render_mode``), with the same meaning as there.
    """
    return HerdEnv.from_options(**options)


# gymnasium.make reads the creator's metadata to handle render modes (as for a class).
make_herd_env.metadata = HerdEnv.metadata  # type: ignore[attr-defined]
