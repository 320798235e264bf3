"""E herding episodes as one Stable-Baselines3 ``VecEnv``, on one batched simulator.

No process pool: one :class:`herdflow.env.core.HerdBatch` steps every episode with one
compiled simulator call per agent step. The contract is exactly SB3's ``DummyVecEnv``
around E :class:`herdflow.env.herd_env.HerdEnv`:

- ``seed(s)`` gives slot i the seed ``s + i`` at the next ``reset()``; each slot draws
  from its own generator, so slot i equals a ``HerdEnv`` reset with ``seed=s + i`` and
  fed the same actions (observations, rewards, ends), through automatic resets too;
- a slot that ends is reset at once (without a seed); its info carries
  ``terminal_observation`` and every info ``TimeLimit.truncated`` (a time-out that is not
  also a termination);
- rewards are float32, dones bool, observations uint8 (E, 4, 84, 84);
- ``reset_options``, when set, gives the options of every reset that has none of its
  own (a curriculum's start per episode);
- ``on_step``, when set, sees every step before finished slots are reset (the batch,
  the reward outcome and the observations), so a recorder can keep an episode's last
  state (:class:`herdflow.record.vec_env.RecordingVecEnv`).

Typical use::

    venv = HerdVecEnv.from_family(16, "three-layer", perturb=True, randomize_coefficients=True)
    venv.seed(0)
    obs = venv.reset()
    obs, rewards, dones, infos = venv.step(actions)
"""

from __future__ import annotations

from typing import Any, Callable, Mapping, Sequence

import numpy as np
from gymnasium.utils import seeding
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvObs, VecEnvStepReturn

from herdflow.env.config import EnvParams
from herdflow.env.herd_env import (
    EnvSettings,
    action_space,
    check_render_mode,
    check_seed,
    env_settings,
    observation_space,
    render_world,
)
from herdflow.env.maps import ScenarioSource, ScenarioSpec
from herdflow.env.reward import RewardOutcome
from herdflow.env.world_view import WorldView
from herdflow.errors import HerdflowError
from herdflow.field.potential import FieldParams
from herdflow.sim import FlockState


class HerdVecEnv(VecEnv):
    """E episodes of ``herdflow/Herd-v0`` in one process, one batched simulator.

    Takes the arguments of :class:`herdflow.env.herd_env.HerdEnv` after ``num_envs`` and
    has the same named constructors (``from_scenario``, ``from_family``, ``from_options``),
    resolved by the same :func:`herdflow.env.herd_env.env_settings`.

    :param num_envs: E
    :param source: where each episode's map comes from
    :param params: environment parameters
    :param n_sheep: (low, high) sheep per episode; None: ``params.n_sheep``
    :param randomize_coefficients: draw the behaviour coefficients per episode
    :param max_steps: episode limit in simulation steps (None: each map's own)
    :param reset_field: field parameters of a map given through reset options
    :param render_mode: None or ``"rgb_array"``
    """

    def __init__(
        self,
        num_envs: int,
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
        self.batch = self.settings.make_batch(int(num_envs))
        self.render_mode = render_mode
        self._rngs: list[np.random.Generator | None] = [None] * int(num_envs)
        self._actions: np.ndarray | None = None
        self._view: WorldView | None = None
        #: Called as ``on_step(state, outcome, observations)`` after every step, before the
        #: slots that ended are reset (their terminal state is still in ``state``).
        self.on_step: Callable[[FlockState, RewardOutcome, np.ndarray], None] | None = None
        #: Called as ``reset_options(slot)`` for the options of every reset that has none of
        #: its own (``set_options``), automatic resets included: a curriculum's hook
        #: (:class:`herdflow.rl.curriculum.FlockAdvanceCurriculum`). None: no options.
        self.reset_options: Callable[[int], Mapping[str, Any] | None] | None = None
        super().__init__(int(num_envs), observation_space(self.params), action_space(self.params))

    # -- named constructors (as HerdEnv's, with num_envs first) ---------------------------

    @classmethod
    def from_settings(cls, num_envs: int, settings: EnvSettings, render_mode: str | None = None) -> HerdVecEnv:
        """E episodes of resolved :class:`~herdflow.env.herd_env.EnvSettings`."""
        return cls(num_envs, settings.source, settings.params, **settings.keywords(), render_mode=render_mode)

    @classmethod
    def from_scenario(
        cls,
        num_envs: int,
        scenario: ScenarioSpec | Sequence[ScenarioSpec],
        *,
        render_mode: str | None = None,
        **options: Any,
    ) -> HerdVecEnv:
        """As :meth:`HerdEnv.from_scenario <herdflow.env.herd_env.HerdEnv.from_scenario>`."""
        return cls.from_settings(num_envs, env_settings(scenario, **options), render_mode)

    @classmethod
    def from_family(
        cls,
        num_envs: int,
        family: str,
        variants: Sequence[int] | None = None,
        *,
        perturb: bool = False,
        keep_gap_count: bool = False,
        render_mode: str | None = None,
        **options: Any,
    ) -> HerdVecEnv:
        """As :meth:`HerdEnv.from_family <herdflow.env.herd_env.HerdEnv.from_family>`."""
        return cls.from_settings(
            num_envs,
            env_settings(
                family=family, family_variants=variants, perturb=perturb, keep_gap_count=keep_gap_count, **options
            ),
            render_mode,
        )

    @classmethod
    def from_options(cls, num_envs: int, **options: Any) -> HerdVecEnv:
        """E episodes of the ``gymnasium.make("herdflow/Herd-v0", **options)`` keywords
        (those of :func:`~herdflow.env.herd_env.env_settings`, and ``render_mode``)."""
        options = dict(options)
        render_mode = options.pop("render_mode", None)
        return cls.from_settings(num_envs, env_settings(**options), render_mode)

    @property
    def state(self):
        """The batched simulator state (:class:`herdflow.sim.FlockState`)."""
        return self.batch.state

    def _rng(self, e: int, seed: int | None) -> np.random.Generator:
        # As gymnasium.Env.reset: a seed re-creates the generator, else the stream goes on.
        if seed is not None or self._rngs[e] is None:
            check_seed(seed, "seed")
            self._rngs[e] = seeding.np_random(seed)[0]
        return self._rngs[e]

    def _hook_options(self, e: int) -> Mapping[str, Any] | None:
        return self.reset_options(e) if self.reset_options is not None else None

    def reset(self) -> VecEnvObs:
        for e in range(self.num_envs):
            rng = self._rng(e, self._seeds[e])
            self.reset_infos[e] = self.batch.reset_slot(e, rng, self._options[e] or self._hook_options(e))
        self._reset_seeds()
        self._reset_options()
        return self.batch.stacker.observations()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise HerdflowError("step_wait: call step_async() first")
        if any(r is None for r in self._rngs):
            raise HerdflowError("step: call reset() first")
        outcome = self.batch.step(self._actions, self._rngs)
        self._actions = None
        observations = self.batch.stacker.observations()
        dones = outcome.terminated | outcome.truncated
        if self.on_step is not None:
            self.on_step(self.batch.state, outcome, observations)
        infos = self.batch.step_infos(outcome)
        time_limit = (outcome.truncated & ~outcome.terminated).tolist()
        for e, done in enumerate(dones.tolist()):
            infos[e]["TimeLimit.truncated"] = time_limit[e]
            if done:
                infos[e]["terminal_observation"] = observations[e].copy()
                self.reset_infos[e] = self.batch.reset_slot(e, self._rngs[e], self._hook_options(e))
                observations[e] = self.batch.stacker.observation(e)
        return observations, outcome.total.astype(np.float32), dones.astype(bool), infos

    def close(self) -> None:
        self._view = None

    # -- SB3 plumbing: the "sub-environments" are slots of this object ------------------------

    def get_images(self) -> Sequence[np.ndarray | None]:
        if self.render_mode != "rgb_array":
            return [None] * self.num_envs
        if self._view is None:
            self._view = WorldView(self.params.render_px_per_m, self.params.observation)
        return [render_world(self.batch, self._view, e) for e in range(self.num_envs)]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(self, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        if method_name == "render":
            images = self.get_images()
            return [images[i] for i in self._get_indices(indices)]
        method = getattr(self, method_name)
        return [method(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]
