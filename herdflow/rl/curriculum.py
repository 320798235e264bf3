"""Curricula for the learner: training episodes that start with the flock part of the way to the goal.

Early in training an episode's flock starts up to ``max_advance_m`` metres along the map's
field toward the goal (the shepherd behind it, :func:`herdflow.env.maps.advance_start`), so
the learner meets the end of the task, and its success reward, long before it could herd
the whole way. The largest head start falls linearly to zero over ``anneal_steps`` agent
steps; each episode draws its own uniformly below that bound. From then on every episode
is the full task, as are the held-out evaluations throughout.

Typical use::

    curriculum = FlockAdvanceCurriculum(60.0, 100_000, seed=0)
    curriculum.attach(venv)  # a HerdVecEnv: every reset asks the curriculum
    model.learn(..., callback=CurriculumCallback(curriculum))

:class:`GoalEdgeCurriculum` works the other way round, as a reverse curriculum (Florensa
et al. 2017): episodes start near the goal's edge, and farther back only as the learner
wins where it starts now. Its callback is :class:`GoalEdgeCallback`.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

# The reset options the curricula set (herdflow.env.core.RESET_OPTIONS).
ADVANCE_OPTION = "flock_advance_m"
BACK_OPTION = "flock_back_m"
LIMIT_OPTION = "max_steps"
# The model attribute that carries a GoalEdgeCurriculum's reach into checkpoints (SB3 saves
# a model's attributes), so that a resumed run goes on from where it stood.
REACH_ATTRIBUTE = "goal_curriculum_reach_m"


class FlockAdvanceCurriculum:
    """Per-episode head starts along the field, shrinking linearly with the agent steps.

    After t agent steps the bound is ``max_advance_m · max(0, 1 − t / anneal_steps)`` and a
    reset draws its head start uniformly in [0, bound] from the curriculum's own generator
    (so the draws depend only on ``seed`` and the order of the resets). At bound 0 no draw is
    made and the reset gets no options.

    :param max_advance_m: the largest head start, at the first agent step (metres along the
        field's path; 0: no curriculum)
    :param anneal_steps: agent steps over which the bound falls to 0, > 0
    :param seed: seed of the draws
    """

    def __init__(self, max_advance_m: float, anneal_steps: int, seed: int = 0) -> None:
        if not max_advance_m >= 0:
            raise ValueError(f"max_advance_m must be >= 0, got {max_advance_m!r}")
        if not anneal_steps > 0:
            raise ValueError(f"anneal_steps must be > 0, got {anneal_steps!r}")
        self.max_advance_m = float(max_advance_m)
        self.anneal_steps = int(anneal_steps)
        self.rng = np.random.default_rng(seed)
        #: Agent steps so far (set by :class:`CurriculumCallback`).
        self.agent_steps = 0

    def bound(self) -> float:
        """The largest head start a reset may draw now, metres."""
        return self.max_advance_m * max(0.0, 1.0 - self.agent_steps / self.anneal_steps)

    def __call__(self, slot: int) -> dict[str, Any] | None:
        """The reset options of the next episode of ``slot`` (None once the bound is 0)."""
        bound = self.bound()
        if bound <= 0.0:
            return None
        return {ADVANCE_OPTION: float(self.rng.uniform(0.0, bound))}

    def attach(self, venv) -> None:
        """Make every reset of ``venv`` (a :class:`~herdflow.env.vec_env.HerdVecEnv`) ask the curriculum."""
        venv.reset_options = self


class CurriculumCallback(BaseCallback):
    """Keeps a :class:`FlockAdvanceCurriculum` at the model's agent-step count, and logs its bound.

    :param curriculum: the curriculum attached to the training env
    """

    def __init__(self, curriculum: FlockAdvanceCurriculum) -> None:
        super().__init__()
        self.curriculum = curriculum

    def _on_step(self) -> bool:
        self.curriculum.agent_steps = int(self.num_timesteps)
        self.logger.record("train/curriculum_advance_bound_m", self.curriculum.bound())
        return True


class GoalEdgeCurriculum:
    """A reverse curriculum: episodes start near the goal's edge, and farther back as the learner wins.

    Each reset draws the flock's distance ``b`` back from the goal's edge, along the
    field's path (:func:`herdflow.env.maps.advance_start` with ``from_goal``), uniformly
    in [0, reach], and limits the episode to ``steps_per_m · (b + grow_m)`` simulation
    steps (never more than the env's own limit), so that an episode near the goal that
    goes nowhere ends soon. The reach starts at ``start_m`` and grows by ``grow_m``
    whenever the last ``window`` finished training episodes (:meth:`record`) won at least
    ``promote_at`` of the time; the window then starts afresh. Once the reach passes a
    map's whole path, the draws beyond it start at the map's own start: the full task, a
    share that keeps growing with the reach. The held-out evaluations are never touched.

    :param start_m: the first reach, metres back from the goal's edge, > 0
    :param grow_m: metres added to the reach at each promotion, > 0
    :param promote_at: the success rate over the window that earns a promotion, in (0, 1]
    :param window: finished episodes judged together, >= 1
    :param steps_per_m: the step limit's simulation steps per metre of the start's
        distance, > 0
    :param seed: seed of the draws
    """

    def __init__(
        self,
        start_m: float,
        grow_m: float,
        promote_at: float,
        window: int,
        steps_per_m: float,
        seed: int = 0,
    ) -> None:
        for name, value in (("start_m", start_m), ("grow_m", grow_m), ("steps_per_m", steps_per_m)):
            if not value > 0:
                raise ValueError(f"{name} must be > 0, got {value!r}")
        if not 0 < promote_at <= 1:
            raise ValueError(f"promote_at must be in (0, 1], got {promote_at!r}")
        if not window >= 1:
            raise ValueError(f"window must be >= 1, got {window!r}")
        self.grow_m = float(grow_m)
        self.promote_at = float(promote_at)
        self.steps_per_m = float(steps_per_m)
        self.rng = np.random.default_rng(seed)
        #: How far back from the goal's edge a reset may start now, metres.
        self.reach_m = float(start_m)
        self.outcomes: deque[bool] = deque(maxlen=int(window))

    def __call__(self, slot: int) -> dict[str, Any]:
        """The reset options of the next episode of ``slot``: its distance back and its step limit."""
        back = float(self.rng.uniform(0.0, self.reach_m))
        return {BACK_OPTION: back, LIMIT_OPTION: int(math.ceil(self.steps_per_m * (back + self.grow_m)))}

    def record(self, success: bool) -> bool:
        """Count one finished training episode; returns whether the reach grew."""
        self.outcomes.append(bool(success))
        if len(self.outcomes) < self.outcomes.maxlen or np.mean(self.outcomes) < self.promote_at:
            return False
        self.reach_m += self.grow_m
        self.outcomes.clear()
        return True

    def attach(self, venv) -> None:
        """Make every reset of ``venv`` (a :class:`~herdflow.env.vec_env.HerdVecEnv`) ask the curriculum."""
        venv.reset_options = self


class GoalEdgeCallback(BaseCallback):
    """Feeds a :class:`GoalEdgeCurriculum` the training episodes' outcomes, and logs its reach.

    The reach is also kept on the model (attribute ``goal_curriculum_reach_m``), so that a
    checkpoint carries it and ``--resume`` continues from it.

    :param curriculum: the curriculum attached to the training env
    """

    def __init__(self, curriculum: GoalEdgeCurriculum) -> None:
        super().__init__()
        self.curriculum = curriculum

    def _on_step(self) -> bool:
        infos = self.locals["infos"]
        for e in np.flatnonzero(self.locals["dones"]):
            self.curriculum.record(bool(infos[e].get("is_success", False)))
        setattr(self.model, REACH_ATTRIBUTE, self.curriculum.reach_m)
        self.logger.record("train/goal_curriculum_reach_m", self.curriculum.reach_m)
        return True
