"""The learned shepherd (``--method dqn``): a trained :class:`~herdflow.rl.HerdDQN` as a controller.

It sees exactly what the learner saw during training and acts exactly as the env's
actions act, batched over the E episodes of a rollout:

- **observation**: the env's own engine draws it. A :class:`~herdflow.env.core.HerdBatch`
  is attached to the rollout's :class:`~herdflow.sim.FlockState` (by reference), so the
  renderer, the field-line table, the flock summary and the frame stacker are the env's
  code, not a copy of it. The stacks are filled with the first frame at reset and one
  frame is pushed per decision, as ``HerdEnv.reset``/``step`` do.
- **decision**: one ``model.predict(observations, deterministic=True)`` for all episodes
  every ``env.frame_skip`` (5) simulation steps: noise-free, the noisy layers' μ only.
- **action**: ``HerdBatch.action_forces``, the env's conversion: direction k at
  k·360/n degrees, the fixed ``env.action.force`` and the clipped Gaussian angle noise,
  one draw per decision from each episode's own generator (seeded from the episode's
  simulator noise seed, so an episode's numbers do not depend on its batch).
  The force is held until the next decision; with ``env.action.waypoint_m`` the decision
  fixes a waypoint instead and every call re-aims the pull at it, as the env does (the
  control interval must then be 1).

The runner calls :meth:`LearnedShepherd.act` every ``control_interval`` simulation steps;
the shepherd holds each action internally for ``frame_skip`` steps, so any interval that
divides ``frame_skip`` (the default ``shepherds.control_interval: 1`` included) gives the
env's timing; any other is refused.

**Field line**: the field of every map is built from one set of field parameters, as the
env does with ``field=``: ``herdflow rollout --field FIELD.json`` (a field stage output),
else params.yaml ``field.potential`` (the env's default). The train stage trains with
``data/fields/three-layer-3gap/field.json``; ``herdflow evaluate`` gives each dqn cell the
field.json of its map family (the one field-flow uses).

Differences from the env that are on purpose: a rollout episode ends only on the
simulator's success or step limit (as for every method), not on the env's radius and
distance failures, and the sheep count and coefficients are the rollout's.
"""

from __future__ import annotations

import os
import pickle
from dataclasses import replace
from pathlib import Path

import numpy as np

from herdflow.env.config import EnvParams
from herdflow.env.core import HerdBatch
from herdflow.env.herd_env import observation_space
from herdflow.env.maps import FixedScenarios, MapData, build_map_data
from herdflow.errors import HerdflowError, ModelError
from herdflow.field.potential import FieldParams
from herdflow.scenario.schema import Scenario
from herdflow.shepherds.base import ShepherdCommand
from herdflow.sim import FlockState

# Mixed into each episode's simulator noise seed for its angle-noise generator, so the
# angle noise is a stream of its own (not a replay of the sheep's noise).
ANGLE_NOISE_STREAM = 0xA9CE


def load_model(path: str | os.PathLike, device: str = "cpu"):
    """A trained :class:`~herdflow.rl.HerdDQN` from its ``.zip``.

    The file is a zip of JSON settings and torch tensors; loading reads those and never runs
    code from the file (:mod:`herdflow.rl.model_file`).

    :param path: the model file (e.g. a train stage run's ``data/models/perturbed/seed-0/model.zip``)
    :param device: torch device to run it on (rollout batches are small: CPU by default)
    :raises ModelError: one line, when the file is missing or is not a loadable model
    """
    from herdflow.rl.dqn import HerdDQN

    path = Path(path)
    if not path.is_file():
        raise ModelError(f"{path}: no such file (a trained model.zip, as the train stage writes)")
    try:
        return HerdDQN.load(path, device=device)
    except HerdflowError as exc:  # a setting that cannot be rebuilt without unpickling, or not a model zip
        raise ModelError(str(exc)) from None
    except pickle.UnpicklingError:  # torch's weights-only reader met something else in a .pth entry
        raise ModelError(
            f"{path}: a .pth entry holds more than tensors, which herdflow never loads "
            "(a model file is JSON settings and torch tensors)"
        ) from None
    except Exception as exc:  # SB3 raises whatever zipfile or torch raise on a bad file
        detail = " ".join(str(exc).split())[:200]
        raise ModelError(f"{path}: not a loadable HerdDQN model ({type(exc).__name__}: {detail})") from None


def observed_params(env_params: EnvParams, shape: tuple[int, ...]) -> EnvParams:
    """``env_params`` with the observation kind a model of observation ``shape`` was trained on.

    A frames model (the distill stage's, or one trained with ``env.observation.kind: frames``)
    observes (frame_stack, size_px, size_px), a state model one row: the shape says which, so
    either plays with the pipeline's params. Any other shape leaves ``env_params`` as it is
    (the caller then refuses it).
    """
    for kind in ("frames", "state"):
        params = replace(env_params, observation=replace(env_params.observation, kind=kind))
        if observation_space(params).shape == shape:
            return params
    return env_params


class LearnedShepherd:
    """A trained model driving the shepherds of a batch (see the module docstring).

    :param model: a loaded model (anything with SB3's ``predict``, ``observation_space``
        and ``action_space``) or the path of its ``.zip``
    :param env_params: the env parameters it was trained with (observation, action,
        frame skip and stack; default: the defaults, equal to params.yaml's)
    :param field_params: the field parameters of the field line (default: the defaults)
    :param device: torch device when ``model`` is a path
    :raises ModelError: when the model file cannot be loaded, or the model does not fit the
        observation or action space
    """

    name = "dqn"
    # Frame stack, held actions and per-episode noise streams: it remembers between steps.
    memoryless = False

    def __init__(
        self, model, env_params: EnvParams | None = None, field_params: FieldParams | None = None, device: str = "cpu"
    ) -> None:
        self.model = load_model(model, device) if isinstance(model, (str, os.PathLike)) else model
        shape = tuple(getattr(self.model.observation_space, "shape", ()) or ())
        self.env_params = observed_params(env_params or EnvParams(), shape)
        self.field_params = field_params or FieldParams()
        expected = observation_space(self.env_params).shape
        if shape != expected:
            kind = self.env_params.observation.kind
            layout = "frame_stack, size_px, size_px" if kind == "frames" else "from nearest_sheep, obstacle_rays"
            raise ModelError(
                f"observes {shape}, but params env gives {expected} (env.observation.kind {kind}: {layout})"
            )
        directions = getattr(self.model.action_space, "n", None)
        if directions != self.env_params.action.n_actions:
            raise ModelError(
                f"has {directions} actions, but params env.action gives "
                f"{self.env_params.action.n_actions} (directions, plus stop)"
            )
        self._maps: dict[Scenario, MapData] = {}
        self._batch: HerdBatch | None = None
        self._rngs: list[np.random.Generator] = []
        self._forces = np.zeros((0, 2))
        self._waypoints = np.zeros((0, 2))
        self._last_decision: int | None = None
        self._last_call = 0
        #: the actions of the latest decision, (E,)
        self.actions = np.zeros(0, dtype=np.int64)

    def map_data(self, scenario: Scenario) -> MapData:
        """The env's per-map data (field, field-line table, static layer), built once per map."""
        if scenario not in self._maps:
            self._maps[scenario] = build_map_data(scenario, self.field_params, self.env_params.observation)
        return self._maps[scenario]

    def reset(self, state: FlockState, seed: int = 0) -> None:
        """Attach the env's engine to ``state`` and draw its first observations.

        :param seed: unused: each episode's angle noise is seeded from its own simulator
            noise seed (``state.noise_seed``), so episodes do not depend on their batch
        """
        E = state.n_episodes
        maps = [self.map_data(s) for s in state.scenarios]
        if self._batch is None or self._batch.n_slots != E:
            n = state.alive.shape[1]
            # The source is never drawn from (the rollout resets the simulator); it names the maps.
            source = FixedScenarios(list(dict.fromkeys(state.scenarios)), self.field_params)
            self._batch = HerdBatch(E, source, self.env_params, (n, n), randomize=False, max_steps=None)
        self._batch.attach(state, maps)
        self._rngs = [np.random.default_rng([int(s), ANGLE_NOISE_STREAM]) for s in state.noise_seed]
        self._forces = np.zeros((E, 2))
        self._last_decision = None

    @property
    def observations(self) -> np.ndarray:
        """(E, frame_stack, H, W) the stacked observations of the latest decision (after
        :meth:`reset`: the ones of the first decision); (E, columns) with the state observation."""
        if self._batch is None:
            raise HerdflowError("learned shepherd: call reset() first")
        return self._batch.stacker.observations()

    def act(self, state: FlockState) -> ShepherdCommand:
        """Every ``frame_skip`` simulation steps a new decision for all episodes; in between
        the held force."""
        if self._batch is None or self._batch.state is not state:
            self.reset(state)
        assert self._batch is not None
        # Every running episode has taken the same number of steps (finished ones stop
        # counting), so the largest count is the batch's clock.
        step = int(state.step.max())
        skip = self.env_params.frame_skip
        action = self.env_params.action
        if self._last_decision is None:
            observations = self._batch.stacker.observations()
        else:
            elapsed = step - self._last_decision
            since_call = step - self._last_call
            self._last_call = step
            if action.waypoint_m is not None and since_call > 1:
                raise HerdflowError(
                    "dqn with env.action.waypoint_m re-aims its pull every simulation step; "
                    f"the rollout's control interval must be 1 (got {since_call} steps between calls)"
                )
            if elapsed < skip:
                return self._command(state)
            if elapsed > skip:
                raise HerdflowError(
                    f"dqn acts every env.frame_skip = {skip} simulation steps; the rollout's "
                    f"control interval must divide it (got {elapsed} steps between calls)"
                )
            observations = self._batch.observe()
        # Only the running episodes are worth a forward pass (finished ones do not move).
        running = np.flatnonzero(~state.done)
        actions = (
            np.zeros(state.n_episodes, dtype=np.int64) if len(self.actions) != state.n_episodes else self.actions.copy()
        )
        if len(running):
            chosen, _ = self.model.predict(observations[running], deterministic=True)
            actions[running] = np.asarray(chosen, dtype=np.int64).reshape(-1)
        self.actions = actions
        # action_forces fills a buffer of the batch: copy, the force is held for frame_skip steps.
        self._forces = self._batch.action_forces(self.actions, self._rngs).copy()
        if action.waypoint_m is not None:
            self._waypoints = action.waypoints(state.shepherd_position, self._forces)
        self._last_decision = self._last_call = step
        return self._command(state)

    def _command(self, state: FlockState) -> ShepherdCommand:
        """The held force, or the pull toward the decision's waypoint from where the shepherd is now."""
        action = self.env_params.action
        if action.waypoint_m is None:
            return ShepherdCommand(self._forces)
        return ShepherdCommand(action.waypoint_pull(self._waypoints, state.shepherd_position))
