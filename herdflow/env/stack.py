"""Frame stacking (paper: the last 4 frames form the state), kept apart from the renderer.

The same stacker serves the single env (one slot) and the vectorised env (E slots), so the
two stack identically. Layout is channel-first, oldest frame first and newest last, as
Gymnasium's ``FrameStackObservation`` does; after a reset every position holds the first
frame (Gymnasium's ``padding_type="reset"``).
"""

from __future__ import annotations

import numpy as np


class FrameStacker:
    """The last ``depth`` frames of each slot, in a ring (no frame is moved on a push).

    :param n_slots: number of episodes stacked side by side
    :param depth: frames per observation (paper: 4)
    :param frame_shape: (H, W) of one frame
    """

    def __init__(self, n_slots: int, depth: int, frame_shape: tuple[int, int]) -> None:
        if depth < 1:
            raise ValueError("frame stack depth must be >= 1")
        self.depth = depth
        self._ring = np.zeros((n_slots, depth, *frame_shape), dtype=np.uint8)
        # Every slot shares one write position: a (re)started slot holds the same frame
        # everywhere, so its order does not matter until it has been pushed onto.
        self._newest = depth - 1
        # Ring positions from the oldest frame to the newest, for each newest position.
        self._orders = [(np.arange(1, depth + 1) + newest) % depth for newest in range(depth)]

    @property
    def observation_shape(self) -> tuple[int, ...]:
        return self._ring.shape[1:]

    def _order(self) -> np.ndarray:
        """Ring positions from the oldest frame to the newest."""
        return self._orders[self._newest]

    def fill(self, slot: int, frame: np.ndarray) -> None:
        """Start ``slot`` afresh: every position holds ``frame``."""
        self._ring[slot] = frame

    def push(self, frames: np.ndarray) -> None:
        """Append one frame to every slot, dropping each slot's oldest."""
        self._newest = (self._newest + 1) % self.depth
        self._ring[:, self._newest] = frames

    def observation(self, slot: int) -> np.ndarray:
        """A fresh copy of ``slot``'s stacked observation (depth, H, W), oldest first."""
        return self._ring[slot].take(self._order(), axis=0)

    def observations(self) -> np.ndarray:
        """A fresh copy of every slot's observation (slots, depth, H, W), oldest first."""
        return self._ring.take(self._order(), axis=1)


def newest_frames(observations: np.ndarray) -> np.ndarray | None:
    """(E, H, W) the newest frame of each stacked observation (E, depth, H, W), for the
    recordings' ``agent/observation``; None for the state observation's rows (E, columns),
    which are not a picture."""
    return observations[:, -1] if observations.ndim == 4 else None
