"""Policy distillation (Rusu et al. 2016): a frames learner fitted to a state model's Q-values.

The state model (``env.observation.kind: state``) herds from 44 numbers of the flock's
geometry; the paper's learner sees four stacked 84 × 84 pixel-blob frames. Distillation
trains a frames :class:`~herdflow.rl.HerdDQN` (the *student*) to give the Q-values the
state model (the *teacher*) gives on the same states, DAgger-style (Ross et al. 2011):

- the student acts in the frames env (its own noisy policy), so its replay holds the
  states its own play reaches, where a cloned policy drifts;
- before every step :class:`TeacherQValues` computes the teacher's observation of that
  same state (:func:`herdflow.env.state.state_observation` on the env's batch: one
  simulator, two views of it) and the teacher's noise-free Q-values, and the step's infos
  carry them (``info["teacher_q"]``) to :class:`~herdflow.rl.buffers.TeacherReplayBuffer`;
- optionally the teacher drives a share of the episodes (``drive_fraction``, falling
  linearly to 0 over ``drive_steps`` agent steps: DAgger's β), so that early on the replay
  also holds states of a flock being herded well, deep into the map; the executed action is
  what the buffer keeps (``info["executed_action"]``);
- :meth:`HerdDQN.train <herdflow.rl.dqn.HerdDQN.train>` adds :func:`distillation_loss`,
  the KL divergence from the teacher's softmax at temperature τ to the student's softmax,
  on every sample (``distill_loss_weight``); with ``td_loss_weight`` 0 this is distillation
  alone (no target network passes at all), with both it is distillation with TD fine-tuning
  on the env's reward.

The student is a plain HerdDQN with the paper's network and noisy layers: it saves, loads
and plays (``rollout --method dqn``, ``evaluate``) like any model, and needs no teacher then.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn
from torch.nn import functional as F

from herdflow.env.observation import ObservationParams
from herdflow.env.state import state_observation, state_size
from herdflow.errors import ModelError
from herdflow.rl.noisy import noise_disabled

# The step info keys the wrapper fills and the buffer reads.
TEACHER_Q = "teacher_q"
EXECUTED_ACTION = "executed_action"


def distillation_loss(student_q: th.Tensor, teacher_q: th.Tensor, temperature: float) -> th.Tensor:
    """(batch,) KL(softmax(q_T / τ) ‖ softmax(q_S)) per sample (Rusu et al. 2016, their best loss).

    A small τ sharpens the teacher's Q-values into its greedy action while keeping which
    actions it nearly ties; the student's Q-values are not scaled, so it only has to rank
    the actions as the teacher does.

    :param student_q: (batch, n_actions) the student's Q-values
    :param teacher_q: (batch, n_actions) the teacher's Q-values
    :param temperature: τ > 0
    """
    target = F.softmax(teacher_q.float() / temperature, dim=1)
    log_student = F.log_softmax(student_q.float(), dim=1)
    # xlogy: 0·log 0 = 0 where the sharpened target underflows to zero.
    return (th.special.xlogy(target, target) - target * log_student).sum(dim=1)


class TeacherQValues(VecEnvWrapper):
    """Adds the teacher's Q-values of every state the student meets to the step infos.

    Wraps a :class:`~herdflow.env.vec_env.HerdVecEnv` (possibly wrapped) on the frames
    observation. The teacher is a state-observation model; its rows are computed from the
    env's own batch after every step and reset, with ``observation``'s state settings
    (``nearest_sheep``, ``obstacle_rays``, ``ray_range_m``: the ones it was trained with).

    :param venv: the student's training env
    :param teacher: a loaded HerdDQN on the state observation
    :param observation: the teacher's observation settings (``env.observation`` of its params)
    :param drive_fraction: share of episodes the teacher drives at the start (0: none)
    :param drive_steps: agent steps over which that share falls linearly to 0
    :param seed: seed of the draw of which episodes the teacher drives
    :raises ModelError: when the teacher does not observe the state rows of ``observation``,
        or does not act in the env's action space
    """

    def __init__(
        self,
        venv: VecEnv,
        teacher: Any,
        observation: ObservationParams,
        drive_fraction: float = 0.0,
        drive_steps: int = 0,
        seed: int = 0,
    ) -> None:
        super().__init__(venv)
        expected = (state_size(observation.nearest_sheep, observation.obstacle_rays),)
        shape = tuple(getattr(teacher.observation_space, "shape", ()) or ())
        if shape != expected:
            raise ModelError(
                f"teacher observes {shape}, but a state model of env.observation gives {expected} "
                "(nearest_sheep, obstacle_rays): distil a model trained on env.observation.kind state"
            )
        if getattr(teacher.action_space, "n", None) != getattr(venv.action_space, "n", None):
            raise ModelError(
                f"teacher has {getattr(teacher.action_space, 'n', None)} actions, "
                f"the env {getattr(venv.action_space, 'n', None)}"
            )
        self.teacher = teacher
        self.observation = observation
        self.drive_fraction = float(drive_fraction)
        self.drive_steps = int(drive_steps)
        self.base = venv.unwrapped
        self.rng = np.random.default_rng([int(seed), 0xD157])
        self.steps = 0
        self.q_values = np.zeros((self.num_envs, int(venv.action_space.n)), np.float32)
        self.driven = np.zeros(self.num_envs, dtype=bool)
        self._actions: np.ndarray | None = None

    def teacher_rows(self) -> np.ndarray:
        """(E, state_size) the teacher's observation of every episode's current state."""
        batch = self.base.batch
        obs = self.observation
        return state_observation(
            batch.state,
            batch.flock_center,
            batch.flock_radius,
            batch.mean_velocity,
            batch.field_target,
            obs.nearest_sheep,
            obs.obstacle_rays,
            obs.ray_range_m,
        )

    def teacher_q_values(self) -> np.ndarray:
        """(E, n_actions) the teacher's noise-free Q-values of every episode's current state."""
        policy = self.teacher.policy
        rows = th.as_tensor(self.teacher_rows(), device=policy.device)
        with th.no_grad(), noise_disabled(policy.q_net):
            return policy.q_net(rows).float().cpu().numpy()

    def drive_share(self) -> float:
        """The share of new episodes the teacher drives now."""
        if self.drive_fraction <= 0:
            return 0.0
        if self.drive_steps <= 0:
            return self.drive_fraction
        return self.drive_fraction * max(0.0, 1.0 - self.steps / self.drive_steps)

    def _draw_drivers(self, slots: np.ndarray) -> None:
        # One draw per slot always, so the stream does not depend on the share.
        draws = self.rng.random(len(slots))
        self.driven[slots] = draws < self.drive_share()

    def reset(self) -> VecEnvObs:
        observations = self.venv.reset()
        self._draw_drivers(np.arange(self.num_envs))
        self.q_values = self.teacher_q_values()
        return observations

    def step_async(self, actions: np.ndarray) -> None:
        actions = np.asarray(actions).copy()
        if self.driven.any():
            actions[self.driven] = self.q_values[self.driven].argmax(axis=1)
        self._actions = actions
        self.venv.step_async(actions)

    def step_wait(self) -> VecEnvStepReturn:
        observations, rewards, dones, infos = self.venv.step_wait()
        assert self._actions is not None, "step_wait before step_async"
        for e, info in enumerate(infos):
            info[TEACHER_Q] = self.q_values[e]
            info[EXECUTED_ACTION] = int(self._actions[e])
        self.steps += self.num_envs
        if dones.any():
            self._draw_drivers(np.flatnonzero(dones))
        self.q_values = self.teacher_q_values()
        self._actions = None
        return observations, rewards, dones, infos
