"""Per-step traces of a batch of episodes, collected while a rollout runs.

A rollout runner calls :meth:`TraceCollector.record` once after every simulation step
(and once right after ``reset``, for step 0) with the batch's :class:`FlockState`; the
collector copies what a recording shows for the episodes that are due a sample and
nothing else, so the cost per call is a few vectorised numpy operations over the batch.

Sampling: an episode is sampled when at least ``every`` simulation steps have passed
since its previous sample, and always at the step it ends (success or timeout), so a
trace's last row is the episode's final state. With a frame skip (the state advancing by
several steps per call) the spacing is the smallest multiple of the skip that is
``>= every``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from herdflow.errors import HerdflowError
from herdflow.sim import FlockState
from herdflow.sim.simulator import RUNNING, STATUS_NAMES, SUCCESS

# Positions are stored as float32: centimetre precision over a 50 m world is plenty for
# pictures, and it halves the memory and the .rrd size (Rerun stores 2D points as f32).
_POSITION_DTYPE = np.float32


@dataclass
class EpisodeTrace:
    """One episode's sampled trajectory (``T`` samples, ``N`` sheep slots).

    :param episode: index of the episode in its batch (names its entity subtree)
    :param seed: the episode's seed
    :param steps: (T,) simulation step of each sample, increasing; the last is the final step
    :param sheep: (T, N, 2) sheep positions, metres
    :param alive: (T, N) True for the sheep that exist (padding slots are False)
    :param shepherd: (T, 2) shepherd position, metres
    :param flock_center: (T, 2) mean position of the live sheep
    :param flock_radius: (T,) distance from the centre to the farthest live sheep, metres
    :param goal_distance: (T,) distance from the flock centre to the goal centre, metres
    :param success: whether every sheep reached the goal
    :param termination: why the episode ended (``success``, ``timeout``, or the runner's own cause)
    :param reward: (T,) the learner's reward at each sampled step, or None
    :param episode_return: (T,) sum of every reward up to each sample (sampled or not), or None
    :param observation: (T, H, W) uint8 learner input (84 x 84), or None
    """

    episode: int
    seed: int
    steps: np.ndarray
    sheep: np.ndarray
    alive: np.ndarray
    shepherd: np.ndarray
    flock_center: np.ndarray
    flock_radius: np.ndarray
    goal_distance: np.ndarray
    success: bool
    termination: str
    reward: np.ndarray | None = None
    episode_return: np.ndarray | None = None
    observation: np.ndarray | None = None

    def __len__(self) -> int:
        return int(len(self.steps))

    @property
    def final_step(self) -> int:
        """The simulation step at which the episode ended (or was last sampled)."""
        return int(self.steps[-1])

    def subsample(self, every: int) -> "EpisodeTrace":
        """A sparser trace: samples at least ``every`` steps apart, the final one always kept.

        :param every: minimum spacing in simulation steps (1 keeps everything)
        """
        if every < 1:
            raise HerdflowError(f"record every must be at least 1, got {every}")
        if every == 1 or len(self) <= 1:
            return self
        keep = np.zeros(len(self), dtype=bool)
        last = None
        for i, step in enumerate(self.steps):
            if last is None or step - last >= every:
                keep[i] = True
                last = step
        keep[-1] = True

        def pick(array: np.ndarray | None) -> np.ndarray | None:
            return None if array is None else array[keep]

        return EpisodeTrace(
            episode=self.episode,
            seed=self.seed,
            steps=self.steps[keep],
            sheep=self.sheep[keep],
            alive=self.alive[keep],
            shepherd=self.shepherd[keep],
            flock_center=self.flock_center[keep],
            flock_radius=self.flock_radius[keep],
            goal_distance=self.goal_distance[keep],
            success=self.success,
            termination=self.termination,
            reward=pick(self.reward),
            episode_return=pick(self.episode_return),
            observation=pick(self.observation),
        )


class TraceCollector:
    """Collects :class:`EpisodeTrace` samples for every episode of one simulator batch.

    Typical use inside a rollout loop::

        collector = TraceCollector(n_episodes=len(seeds), seeds=seeds, every=5)
        collector.record(state)                       # step 0
        while not state.done.all():
            simulator.step(state, force)
            collector.record(state)                   # reward=..., observation=... for learners
        traces = collector.traces(state)

    :param n_episodes: E, the batch size
    :param seeds: one seed per episode (stored in each trace; default 0..E-1)
    :param every: sample spacing in simulation steps (the final step is always kept)
    """

    def __init__(self, n_episodes: int, seeds: Sequence[int] | None = None, every: int = 1) -> None:
        if n_episodes < 1:
            raise HerdflowError(f"a trace collector needs at least one episode, got {n_episodes}")
        if every < 1:
            raise HerdflowError(f"record every must be at least 1, got {every}")
        self.n_episodes = int(n_episodes)
        self.seeds = [int(s) for s in (seeds if seeds is not None else range(n_episodes))]
        if len(self.seeds) != self.n_episodes:
            raise HerdflowError(f"got {len(self.seeds)} seeds for {n_episodes} episodes")
        self.every = int(every)
        # Step of each episode's latest sample; far in the past so step 0 is always taken.
        self._last_sampled = np.full(self.n_episodes, np.iinfo(np.int64).min // 2, dtype=np.int64)
        self._finished = np.zeros(self.n_episodes, dtype=bool)
        # Simulator status of each episode at the step it ended (its slot may be reused after).
        self._final_status = np.full(self.n_episodes, RUNNING, dtype=np.int64)
        self._return = np.zeros(self.n_episodes)
        self._rows: list[dict[str, np.ndarray]] = []

    def record(
        self,
        state: FlockState,
        reward: np.ndarray | None = None,
        observation: np.ndarray | None = None,
        done: np.ndarray | None = None,
    ) -> None:
        """Take this step's sample from every episode that is due one.

        An episode is traced until it ends and never after, so a vectorised env may reset
        the slot and go on stepping it: only the slot's first episode is recorded.

        :param state: the batch after the latest simulation step (or right after reset)
        :param reward: (E,) the reward of this step, for learners; summed into the return
            even on steps that are not sampled
        :param observation: (E, H, W) uint8 learner input of this step, or None
        :param done: (E,) episodes that end at this step, for runners whose episodes can
            end before the simulator says so (an env's failure causes); default ``state.done``
        """
        if state.n_episodes != self.n_episodes:
            raise HerdflowError(f"collector holds {self.n_episodes} episodes, state has {state.n_episodes}")
        if reward is not None:
            # Finished episodes no longer earn reward: the runner may keep passing zeros or stale values.
            self._return += np.where(self._finished, 0.0, np.asarray(reward, dtype=float))
        step = state.step
        done = state.done if done is None else (np.asarray(done, dtype=bool) | state.done)
        due = ~self._finished & ((step - self._last_sampled >= self.every) | done) & (step != self._last_sampled)
        # An episode that ended on a step already sampled still counts as finished.
        ending = done & ~self._finished
        self._final_status[ending] = state.status[ending]
        self._finished |= done
        if not due.any():
            return
        idx = np.flatnonzero(due)
        self._last_sampled[idx] = step[idx]
        positions = state.positions[idx]
        alive = state.alive[idx]
        weight = alive[..., None]
        center = (positions * weight).sum(axis=1) / np.maximum(weight.sum(axis=1), 1)
        spread = np.linalg.norm(positions - center[:, None, :], axis=-1)
        row = {
            "episode": idx,
            "step": step[idx].copy(),
            "sheep": positions.astype(_POSITION_DTYPE),
            "alive": alive.copy(),
            "shepherd": state.shepherd_position[idx].astype(_POSITION_DTYPE),
            "center": center.astype(_POSITION_DTYPE),
            "radius": np.where(alive, spread, 0.0).max(axis=1).astype(np.float32),
            "goal_distance": np.linalg.norm(center - state.goal_center[idx], axis=-1).astype(np.float32),
        }
        if reward is not None:
            row["reward"] = np.asarray(reward, dtype=np.float32)[idx]
            row["return"] = self._return[idx].astype(np.float32)
        if observation is not None:
            row["observation"] = np.asarray(observation, dtype=np.uint8)[idx]
        self._rows.append(row)

    def traces(self, state: FlockState | None = None, termination: Sequence[str] | None = None) -> list[EpisodeTrace]:
        """One trace per episode, in batch order.

        Success and the simulator's cause are those of the step each episode ended at;
        episodes that have not ended take them from ``state`` (``running`` without one).

        :param state: the batch at the end of the rollout, or None
        :param termination: per-episode termination causes overriding the simulator's
            (``success`` / ``timeout``), for runners with causes of their own
        """
        if not self._rows:
            raise HerdflowError("no samples recorded: call record(state) at least once")
        if termination is not None and len(termination) != self.n_episodes:
            raise HerdflowError(f"got {len(termination)} termination causes for {self.n_episodes} episodes")
        for row in self._rows[1:]:
            if row.keys() != self._rows[0].keys():
                raise HerdflowError("reward/observation must be passed on every record() call or on none")
        columns = {key: np.concatenate([r[key] for r in self._rows]) for key in self._rows[0]}
        # Stable sort keeps each episode's samples in time order.
        order = np.argsort(columns["episode"], kind="stable")
        columns = {key: value[order] for key, value in columns.items()}
        bounds = np.searchsorted(columns["episode"], np.arange(self.n_episodes + 1))
        out = []
        for e in range(self.n_episodes):
            lo, hi = bounds[e], bounds[e + 1]
            if hi == lo:
                raise HerdflowError(f"episode {e} has no samples")
            status = int(self._final_status[e] if self._finished[e] or state is None else state.status[e])
            cause = termination[e] if termination is not None else STATUS_NAMES.get(status, "running")
            out.append(
                EpisodeTrace(
                    episode=e,
                    seed=self.seeds[e],
                    steps=columns["step"][lo:hi],
                    sheep=columns["sheep"][lo:hi],
                    alive=columns["alive"][lo:hi],
                    shepherd=columns["shepherd"][lo:hi],
                    flock_center=columns["center"][lo:hi],
                    flock_radius=columns["radius"][lo:hi],
                    goal_distance=columns["goal_distance"][lo:hi],
                    success=status == SUCCESS,
                    termination=cause,
                    reward=columns["reward"][lo:hi] if "reward" in columns else None,
                    episode_return=columns["return"][lo:hi] if "return" in columns else None,
                    observation=columns["observation"][lo:hi] if "observation" in columns else None,
                )
            )
        return out
