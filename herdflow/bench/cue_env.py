"""A tiny image task for testing and benchmarking the learner (not part of the herding model).

Each step shows one bright square in one of ``n_actions`` cells of a frame-stacked uint8
image; the reward is 1 when the action names that cell, else 0. The next cue is drawn at
random, so a random policy earns 1/n_actions per step and a learner that reads the cue
earns up to 1. Episodes are cut after ``episode_length`` steps (a time-out, ``truncated``),
which exercises the replay buffer's time-out handling too.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

# Pixel value of the cue; the background is 0.
CUE_VALUE = 255


class CueEnv(gym.Env):
    """Contextual bandit on images: act on where the cue is.

    :param size: image side in pixels (≥ 36 for the Nature conv stack)
    :param n_actions: number of cells (a 2 × n/2 grid) and of actions; even
    :param frames: channels of the observation (the cue is drawn in all of them)
    :param episode_length: steps before the time-out
    :param cue_px: side of the cue square in pixels, placed at random inside its cell
        (default: the whole cell)
    :param noise: background pixels are uniform in [0, noise] (default 0: a clean image)
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        size: int = 36,
        n_actions: int = 4,
        frames: int = 4,
        episode_length: int = 8,
        cue_px: int | None = None,
        noise: int = 0,
    ) -> None:
        assert n_actions % 2 == 0, "the cells form a 2 x n/2 grid"
        assert 0 <= noise < CUE_VALUE, "the cue must stay brighter than the background"
        self.size = size
        self.cue_px = cue_px
        self.noise = noise
        self.n_actions = n_actions
        self.episode_length = episode_length
        self.observation_space = spaces.Box(0, 255, shape=(frames, size, size), dtype=np.uint8)
        self.action_space = spaces.Discrete(n_actions)
        self._cue = 0
        self._t = 0

    def _observation(self) -> np.ndarray:
        rows, cols = 2, self.n_actions // 2
        h, w = self.size // rows, self.size // cols
        r, c = divmod(self._cue, cols)
        shape = self.observation_space.shape
        if self.noise:
            obs = self.np_random.integers(0, self.noise, size=shape, endpoint=True, dtype=np.uint8)
        else:
            obs = np.zeros(shape, dtype=np.uint8)
        top, left, ch, cw = r * h, c * w, h, w
        if self.cue_px is not None:
            ch = cw = self.cue_px
            top += int(self.np_random.integers(h - ch + 1))
            left += int(self.np_random.integers(w - cw + 1))
        obs[:, top : top + ch, left : left + cw] = CUE_VALUE
        return obs

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self._t = 0
        self._cue = int(self.np_random.integers(self.n_actions))
        return self._observation(), {}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        reward = float(int(action) == self._cue)
        self._t += 1
        self._cue = int(self.np_random.integers(self.n_actions))
        return self._observation(), reward, False, self._t >= self.episode_length, {}
