"""Demonstrations for HerdDQN: a rule shepherd driving the learning environment itself.

A rule (the complex rule by default) plays whole episodes of the training environment
(:class:`~herdflow.env.vec_env.HerdVecEnv`, the same maps, sheep, rewards and failures as
the learner's), and every decision is recorded as a transition of the learner's own MDP:

- **action**: the rule pulls with 15 N toward its target every simulation step, as the
  env's actions do, but an env action is held for ``frame_skip`` steps (3.75 m at full
  speed). The demonstration takes the action that brings the shepherd nearest to the
  rule's target at the end of the decision (:func:`rule_actions`): the target's direction
  while it is far, and the stop action (``env.action.stop``) once a whole decision would
  overshoot it. (Rounding the rule's command to the nearest direction instead makes the
  shepherd overshoot and turn back at nearly every decision.) The env's angle noise then
  applies to it as to the learner's actions.
- **the rule re-plans every decision** (every ``frame_skip`` simulation steps), on the state
  the learner observes.

Only the episodes the rule finishes with success are kept (``successful_only``): DQfD
learns from an expert, and a failed episode is not expert play.

Storage keeps each *frame* once (a quarter of stacking them): ``frames`` holds every
single frame of every episode, ``stacks`` the frames of each stacked observation (oldest
first, as the env stacks them: an episode's first observation repeats its first frame),
and transition t goes from observation ``obs_index[t]`` to ``obs_index[t] + 1``. A file
(``.npz``) written by :func:`save` is read back by :func:`load`.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

from herdflow.atomic import atomic_path
from herdflow.errors import HerdflowError
from herdflow.words import counted

if TYPE_CHECKING:
    from herdflow.env.config import ActionParams
    from herdflow.sim import SimParams

# The info key under which :class:`RuleLabels` hands the rule's action to the replay buffer.
EXPERT_ACTION = "expert_action"

# Keys of a demonstrations file (``save``/``load``).
FILE_KEYS = ("frames", "stacks", "obs_index", "actions", "rewards", "dones", "episode", "episode_success")


@dataclass
class Demonstrations:
    """Recorded transitions of the learning environment, each frame stored once.

    :param frames: (F, H, W) uint8 single frames
    :param stacks: (O, C) int64: the frames of each stacked observation, oldest first
    :param obs_index: (T,) observation of each transition (its next observation is +1)
    :param actions: (T,) int64 discrete actions
    :param rewards: (T,) float32 rewards
    :param dones: (T,) bool: the transition ended its episode by termination (not time-out)
    :param episode: (T,) episode number of each transition
    :param episode_success: (n_episodes,) bool, whether each kept episode succeeded
    """

    frames: np.ndarray
    stacks: np.ndarray
    obs_index: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    dones: np.ndarray
    episode: np.ndarray
    episode_success: np.ndarray

    def __len__(self) -> int:
        return int(len(self.actions))

    @property
    def observation_shape(self) -> tuple[int, ...]:
        return (int(self.stacks.shape[1]), *self.frames.shape[1:])

    def stacked(self, observations: np.ndarray) -> np.ndarray:
        """(len, C, H, W) the stacked observations number ``observations`` (a gathered copy)."""
        return self.frames[self.stacks[observations]]

    def observation(self, transitions: np.ndarray) -> np.ndarray:
        """(len, C, H, W) the observations of ``transitions``."""
        return self.stacked(self.obs_index[transitions])

    def next_observation(self, transitions: np.ndarray) -> np.ndarray:
        """(len, C, H, W) the next observations of ``transitions``."""
        return self.stacked(self.obs_index[transitions] + 1)

    @property
    def n_episodes(self) -> int:
        return int(len(self.episode_success))

    def returns(self) -> np.ndarray:
        """(n_episodes,) undiscounted return of each episode."""
        return np.bincount(self.episode, weights=self.rewards, minlength=self.n_episodes)

    def take_episodes(self, count: int) -> "Demonstrations":
        """The first ``count`` episodes (same frames layout)."""
        keep = self.episode < count
        if keep.all():
            return self
        last_obs = int(self.obs_index[keep].max()) + 2 if keep.any() else 0
        last_frame = int(self.stacks[:last_obs].max()) + 1 if last_obs else 0
        return Demonstrations(
            self.frames[:last_frame],
            self.stacks[:last_obs],
            self.obs_index[keep],
            self.actions[keep],
            self.rewards[keep],
            self.dones[keep],
            self.episode[keep],
            self.episode_success[:count],
        )


def action_forces(action: "ActionParams") -> np.ndarray:
    """(n_actions, 2) the noise-free force of every discrete action (the stop action: zero)."""
    angles = np.arange(action.directions) * (2.0 * math.pi / action.directions)
    forces = action.force * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    return np.concatenate([forces, np.zeros((1, 2))]) if action.stop else forces


def predicted_positions(
    position: np.ndarray,
    velocity: np.ndarray,
    forces: np.ndarray,
    sim: "SimParams",
    steps: int,
    action: "ActionParams | None" = None,
) -> np.ndarray:
    """(E, A, 2) where each shepherd would be after ``steps`` simulation steps under each action.

    The simulator's shepherd update (damped point mass, capped speed, explicit Euler) in free
    space: walls and obstacles are ignored. ``forces`` are the actions' noise-free forces;
    with ``action.waypoint_m`` they aim the waypoints and the pull is re-aimed every step, as
    the env does.
    """
    p = np.repeat(position[:, None, :], len(forces), axis=1).astype(float)
    v = np.repeat(velocity[:, None, :], len(forces), axis=1).astype(float)
    waypoints = None
    if action is not None and action.waypoint_m is not None:
        waypoints = action.waypoints(p, forces[None])
    pull = np.broadcast_to(forces[None], p.shape)
    for _ in range(steps):
        if waypoints is not None:
            pull = action.waypoint_pull(waypoints, p)
        v = v + sim.dt * (pull - sim.shepherd_damping * v) / sim.shepherd_mass
        speed = np.linalg.norm(v, axis=-1, keepdims=True)
        v = np.where(speed > sim.shepherd_max_speed, v * (sim.shepherd_max_speed / np.maximum(speed, 1e-12)), v)
        p = p + sim.dt * v
    return p


def rule_actions(
    target: np.ndarray,
    position: np.ndarray,
    velocity: np.ndarray,
    action: "ActionParams",
    sim: "SimParams",
    steps: int,
    momentum: bool = True,
) -> np.ndarray:
    """(E,) the discrete action that brings each shepherd nearest to its rule's target.

    The rule steers toward ``target`` every simulation step; an action is held for
    ``steps`` (the frame skip), so the demonstration takes the action whose predicted
    position after them (:func:`predicted_positions`) is nearest the target: the direction
    of the target while it is far, the stop action (when there is one) once a whole
    decision would overshoot it.

    :param target: (E, 2) the rule's targets
    :param position: (E, 2) the shepherds' positions
    :param velocity: (E, 2) the shepherds' velocities
    :param action: the env's action settings
    :param sim: the simulator's settings (the shepherd's mass, damping, speed cap, dt)
    :param steps: simulation steps an action is held
    :param momentum: predict from the shepherd's velocity (True) or from rest (False: the
        label then depends on positions only, which the newest frame shows)
    """
    velocity = velocity if momentum else np.zeros_like(velocity)
    ends = predicted_positions(position, velocity, action_forces(action), sim, steps, action)
    return np.argmin(np.linalg.norm(ends - target[:, None, :], axis=-1), axis=1).astype(np.int64)


def rule_labels(rule, env, momentum: bool = True) -> np.ndarray:
    """(E,) the action ``rule`` takes in every episode of ``env`` now (it plans here).

    :param rule: a memoryless rule shepherd, reset on ``env``'s state
    :param env: a :class:`~herdflow.env.vec_env.HerdVecEnv`
    :param momentum: how the rule's plan becomes an action (:func:`rule_actions`)
    """
    state, settings = env.state, env.params
    rule.act(state)
    return rule_actions(
        rule.last_plan.target,
        state.shepherd_position,
        state.shepherd_velocity,
        settings.action,
        settings.sim,
        settings.frame_skip,
        momentum,
    )


def collect(
    env,
    rule,
    episodes: int,
    *,
    successful_only: bool = True,
    max_attempts: int | None = None,
    momentum: bool = True,
) -> Demonstrations:
    """Let ``rule`` play ``env`` until ``episodes`` episodes are kept.

    :param env: a seeded :class:`~herdflow.env.vec_env.HerdVecEnv` (it is reset here)
    :param rule: a memoryless rule shepherd (``reset(state)``, ``act(state)``, ``last_plan``)
    :param episodes: episodes to keep
    :param successful_only: keep only the episodes the rule wins
    :param max_attempts: give up after this many finished episodes (default 4 × ``episodes``)
    :param momentum: how the rule's plan becomes an action (:func:`rule_actions`)
    :raises HerdflowError: when the rule wins too few episodes
    """
    max_attempts = 4 * episodes if max_attempts is None else max_attempts
    labelled = RuleLabels(env, rule, momentum)  # the rule plans on every state; its label is the action taken
    observations = labelled.reset()
    E = env.num_envs
    running: list[dict[str, list]] = [_new_episode(observations[e]) for e in range(E)]
    kept: list[tuple[dict[str, list], bool]] = []
    finished = 0
    while len(kept) < episodes:
        actions = labelled.labels.copy()
        observations, rewards, dones, infos = labelled.step(actions)
        for e in range(E):
            episode = running[e]
            episode["actions"].append(int(actions[e]))
            episode["rewards"].append(float(rewards[e]))
            terminated = bool(dones[e]) and not infos[e].get("TimeLimit.truncated", False)
            episode["dones"].append(terminated)
            if dones[e]:
                episode["frames"].append(infos[e]["terminal_observation"][-1])
                success = bool(infos[e].get("is_success", False))
                finished += 1
                if success or not successful_only:
                    kept.append((episode, success))
                running[e] = _new_episode(observations[e])
            else:
                episode["frames"].append(observations[e][-1].copy())
        if finished >= max_attempts and len(kept) < episodes:
            raise HerdflowError(
                f"demonstrations: {rule.name} won only {len(kept)} of {counted(finished, 'episode')} "
                f"(wanted {episodes})"
            )
    return _pack([episode for episode, _ in kept[:episodes]], [s for _, s in kept[:episodes]])


def _new_episode(first_observation: np.ndarray) -> dict[str, list]:
    # Frames, not stacks: the first observation's frame (all its channels are equal after a
    # reset), then each step's newest frame.
    return {
        "frames": [first_observation[-1].copy()],
        "depth": first_observation.shape[0],
        "actions": [],
        "rewards": [],
        "dones": [],
    }


def _forget_finished_maps(rule, state) -> None:
    """Drop cached roadmaps of maps no running episode uses (every perturbed episode has its
    own map: the cache would otherwise grow with every episode)."""
    cache = getattr(rule, "_cache", None)
    if not cache:
        return
    live = set(map(id, state.scenarios))
    for key in [k for k in cache if id(k[0]) not in live]:
        del cache[key]


def _pack(episodes: list[dict[str, list]], success: list[bool]) -> Demonstrations:
    frames, stacks, obs_index, episode_of = [], [], [], []
    n_frames = n_obs = 0
    for k, episode in enumerate(episodes):
        length = len(episode["actions"])
        depth = episode["depth"]
        frames.extend(frame[None] for frame in episode["frames"])  # L + 1 frames
        newest = n_frames + np.arange(length + 1)
        stacks.append(np.maximum(newest[:, None] - np.arange(depth - 1, -1, -1)[None, :], n_frames))
        obs_index.append(n_obs + np.arange(length))
        episode_of.append(np.full(length, k))
        n_frames += length + 1
        n_obs += length + 1

    def concat(parts, dtype):
        return np.concatenate(parts).astype(dtype) if parts else np.zeros(0, dtype)

    return Demonstrations(
        frames=np.concatenate(frames).astype(np.uint8) if frames else np.zeros((0, 1, 1), np.uint8),
        stacks=np.concatenate(stacks).astype(np.int64) if stacks else np.zeros((0, 1), np.int64),
        obs_index=concat(obs_index, np.int64),
        actions=concat([np.asarray(e["actions"]) for e in episodes], np.int64),
        rewards=concat([np.asarray(e["rewards"]) for e in episodes], np.float32),
        dones=concat([np.asarray(e["dones"]) for e in episodes], bool),
        episode=concat(episode_of, np.int64),
        episode_success=np.asarray(success, dtype=bool),
    )


def save(demos: Demonstrations, path: str | os.PathLike) -> None:
    """Write ``demos`` as an uncompressed ``.npz`` (written aside, then renamed into place)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, suffix=".npz") as tmp:  # np.savez would append .npz to any other name
        np.savez(tmp, **{key: getattr(demos, key) for key in FILE_KEYS})


def load(path: str | os.PathLike, observation_shape: tuple[int, ...] | None = None) -> Demonstrations:
    """Read a demonstrations file written by :func:`save`.

    :param observation_shape: the learner's observation shape, checked against the file's
    :raises HerdflowError: when the file is missing, not a demonstrations file, or recorded
        with another observation shape
    """
    path = Path(path)
    if not path.is_file():
        raise HerdflowError(f"{path}: demonstrations file not found")
    try:
        with np.load(path, allow_pickle=False) as data:  # a demonstrations file is arrays only
            missing = [key for key in FILE_KEYS if key not in data]
            if missing:
                raise HerdflowError(f"{path}: not a demonstrations file (missing {', '.join(missing)})")
            fields: dict[str, Any] = {key: data[key] for key in FILE_KEYS}
    except (OSError, ValueError) as exc:
        raise HerdflowError(f"{path}: cannot read demonstrations: {exc}") from exc
    demos = Demonstrations(**fields)
    if observation_shape is not None and demos.observation_shape != tuple(observation_shape):
        raise HerdflowError(
            f"{path}: demonstrations observe {demos.observation_shape}, the learner observes {tuple(observation_shape)}"
        )
    return demos


class RuleLabels(VecEnvWrapper):
    """Labels every transition the learner makes with the action a rule would have taken.

    Wraps a :class:`~herdflow.env.vec_env.HerdVecEnv`: before each step the rule plans on
    the current state (the learner's, wherever its own actions led) and
    :func:`rule_actions` turns the plan into an env action; the step's infos carry it as
    ``info["expert_action"]``, and :class:`~herdflow.rl.buffers.DemoPrioritizedReplayBuffer`
    keeps it with the transition. The learner acts as it likes; the label only enters its
    loss (the large-margin term). Labelling the learner's own states, not only the rule's,
    is what DAgger (Ross et al. 2011) does against the drift of a cloned policy.

    :param venv: the training env (a ``HerdVecEnv``, possibly wrapped)
    :param rule: a memoryless rule shepherd
    :param momentum: how the rule's plan becomes an action (:func:`rule_actions`)
    """

    def __init__(self, venv, rule, momentum: bool = True) -> None:
        super().__init__(venv)
        self.rule = rule
        self.momentum = momentum
        self.base = venv.unwrapped
        self.labels = np.zeros(self.num_envs, dtype=np.int64)

    def _label(self) -> None:
        self.labels = rule_labels(self.rule, self.base, self.momentum)

    def reset(self) -> VecEnvObs:
        observations = self.venv.reset()
        self.rule.reset(self.base.state)
        self._label()
        return observations

    def step_wait(self) -> VecEnvStepReturn:
        observations, rewards, dones, infos = self.venv.step_wait()
        for e, info in enumerate(infos):
            info[EXPERT_ACTION] = int(self.labels[e])
        if dones.any():  # new episodes, new maps: plan their roadmaps
            _forget_finished_maps(self.rule, self.base.state)
            self.rule.reset(self.base.state)
        self._label()
        return observations, rewards, dones, infos
