"""A ``VecEnvWrapper`` that traces the episodes of a :class:`HerdVecEnv` for a Rerun recording.

After every ``reset()`` it traces the first episode of each slot, from the reset to the
step it ends (success, failure or time-out), sampled as :class:`herdflow.record.TraceCollector`
does: the sheep, shepherd and flock every ``every`` simulation steps, the reward and the
return, and the newest frame of the learner's observation (``agent/observation`` in the
recording). Later episodes of a slot (after its automatic reset) are not traced, which is
exactly the set SB3's ``evaluate_policy`` counts when ``n_eval_episodes == num_envs``.

Typical use (what the train stage does for its periodic evaluations)::

    eval_env = RecordingVecEnv(HerdVecEnv.from_options(4, **options), every=5)
    evaluate_policy(model, eval_env, n_eval_episodes=4)
    eval_env.write("eval-5000.rrd", RecordParams())
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn, VecEnvWrapper

from herdflow.env.reward import RewardOutcome
from herdflow.env.stack import newest_frames
from herdflow.env.vec_env import HerdVecEnv
from herdflow.errors import HerdflowError
from herdflow.record import TraceCollector, write_recording
from herdflow.sim import FlockState


class RecordingVecEnv(VecEnvWrapper):
    """Traces the first episode of every slot after each ``reset()``.

    :param venv: the environment (a :class:`HerdVecEnv`, not wrapped: the wrapper hooks
        into its step before the automatic reset)
    :param every: sample spacing in simulation steps (the final step is always kept)
    """

    def __init__(self, venv: HerdVecEnv, every: int = 1) -> None:
        if not isinstance(venv, HerdVecEnv):
            raise HerdflowError(f"RecordingVecEnv wraps a HerdVecEnv directly, got {type(venv).__name__}")
        if every < 1:
            raise HerdflowError(f"record every must be at least 1, got {every}")
        super().__init__(venv)
        self.every = int(every)
        self._collector = None
        self._scenarios: list = []
        self._causes: list[str] = []
        self._ended = np.zeros(venv.num_envs, dtype=bool)
        venv.on_step = self._on_step

    def reset(self) -> VecEnvObs:
        observations = self.venv.reset()
        state = self.venv.state
        self._collector = TraceCollector(self.num_envs, seeds=[int(s) for s in state.noise_seed], every=self.every)
        # A slot's map changes at its automatic reset: keep the one each traced episode ran on.
        self._scenarios = list(state.scenarios)
        self._causes = ["running"] * self.num_envs
        self._ended[:] = False
        self._collector.record(state, reward=np.zeros(self.num_envs), observation=newest_frames(observations))
        return observations

    def step_wait(self) -> VecEnvStepReturn:
        return self.venv.step_wait()

    def _on_step(self, state: FlockState, outcome: RewardOutcome, observations: np.ndarray) -> None:
        if self._collector is None:
            return
        ended = outcome.terminated | outcome.truncated
        for e in np.flatnonzero(ended & ~self._ended):
            self._causes[e] = outcome.cause[e]
        self._ended |= ended
        self._collector.record(state, reward=outcome.total, observation=newest_frames(observations), done=ended)

    @property
    def all_ended(self) -> bool:
        """Whether every traced episode has ended."""
        return self._collector is not None and bool(self._ended.all())

    def traces(self) -> list:
        """One :class:`~herdflow.record.EpisodeTrace` per slot (episodes still running end
        at their latest sample, termination ``running``).

        :raises HerdflowError: before the first ``reset()``
        """
        if self._collector is None:
            raise HerdflowError("RecordingVecEnv: nothing traced yet (call reset() first)")
        return self._collector.traces(termination=self._causes)

    def write(self, path: str | Path, params=None) -> Path:
        """Write the traced episodes as one ``.rrd`` (one subtree per slot, each on its own map).

        :param path: the file (replaced)
        :param params: a :class:`~herdflow.record.RecordParams` (default: its defaults)
        """
        first = self._scenarios[0]
        # One shared map when every episode ran on the same one; else a map per episode subtree.
        own_maps = None if all(s == first for s in self._scenarios) else self._scenarios
        return write_recording(path, first, self.traces(), params=params, episode_scenarios=own_maps)
