"""A curriculum for the learner: training episodes that start with the flock part of the way to the goal.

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
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

# The reset option the curriculum sets (herdflow.env.core.RESET_OPTIONS).
ADVANCE_OPTION = "flock_advance_m"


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
