"""The learner's other observation (``env.observation.kind: state``): the flock's geometry as numbers.

The frames (:mod:`herdflow.env.observation`) are the paper's input: 4 x 84 x 84 pixels that a
Nature CNN must first learn to read, at about 40 agent steps a second on one CPU core
while learning. This observation gives a small MLP what a frame shows, already measured,
so that the learner sees hundreds of agent steps a second on the same core
(docs/learning.md measures both). One row per episode, float32, everything relative to
the shepherd:

====================  =========================================================
columns               value
====================  =========================================================
0-1                   flock centre minus shepherd, tens of metres
2                     flock radius, tens of metres
3-4                   the flock's mean velocity, m/s
5-6                   the shepherd's velocity, fifths of m/s
7-8                   the field line: the field's target point minus the flock
                      centre, metres (the frame's dark line, before doubling)
9-10                  goal centre minus shepherd, tens of metres
11                    distance from shepherd to flock centre, tens of metres
12 ..                 the ``nearest_sheep`` nearest living sheep, nearest first,
                      each (dx, dy) in tens of metres; zeros past the last sheep
then ``obstacle_rays`` the distance to the first obstacle edge or wall along each of
                      ``obstacle_rays`` evenly spaced directions from +x
                      counter-clockwise, capped at ``ray_range_m``, tens of metres
====================  =========================================================

There is no stacking: the velocities carry what the frame stack's motion carries.
"""

from __future__ import annotations

import numpy as np

from herdflow.sim import FlockState

# Positions and distances are given in tens of metres, the shepherd's speed in fifths of
# m/s: inputs of order one for the MLP on the paper's 60 x 60 m three-layer world.
POSITION_SCALE_M = 10.0
SHEPHERD_SPEED_SCALE = 5.0
# Columns before the nearest sheep (see the module docstring).
SUMMARY_COLUMNS = 12


def state_size(nearest_sheep: int, obstacle_rays: int) -> int:
    """Columns of one observation row."""
    return SUMMARY_COLUMNS + 2 * nearest_sheep + obstacle_rays


def obstacle_distances(state: FlockState, rays: int, range_m: float) -> np.ndarray:
    """(E, rays) distance from each shepherd to the first obstacle edge or world wall along
    ``rays`` evenly spaced directions, capped at ``range_m``, metres (all episodes at once)."""
    E = state.n_episodes
    angles = np.arange(rays) * (2 * np.pi / rays)
    directions = np.stack([np.cos(angles), np.sin(angles)], axis=1)  # (R, 2)
    width, height = state.world[:, 0], state.world[:, 1]
    zero = np.zeros(E)
    walls = np.stack(
        [
            np.stack([zero, zero, width, zero], axis=1),
            np.stack([width, zero, width, height], axis=1),
            np.stack([width, height, zero, height], axis=1),
            np.stack([zero, height, zero, zero], axis=1),
        ],
        axis=1,
    )  # (E, 4, 4)
    segments = state.obstacles.segments
    edges = np.concatenate([segments, walls], axis=1)  # (E, K, 4): edge k is a + u b, u in [0, 1]
    valid = np.concatenate(
        [np.arange(segments.shape[1])[None, :] < state.obstacles.count[:, None], np.ones((E, 4), bool)], axis=1
    )
    a, b = edges[..., :2], edges[..., 2:] - edges[..., :2]
    # p + t d = a + u b, solved for every episode, ray and edge at once: (E, R, K).
    cross = directions[None, :, None, 0] * b[:, None, :, 1] - directions[None, :, None, 1] * b[:, None, :, 0]
    offset = (a - state.shepherd_position[:, None, :])[:, None]  # (E, 1, K, 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (offset[..., 0] * b[:, None, :, 1] - offset[..., 1] * b[:, None, :, 0]) / cross
        u = (offset[..., 0] * directions[None, :, None, 1] - offset[..., 1] * directions[None, :, None, 0]) / cross
    hit = valid[:, None, :] & (np.abs(cross) > 1e-12) & (t >= 0) & (u >= 0) & (u <= 1)
    return np.minimum(np.where(hit, t, np.inf).min(axis=2), range_m)


def state_observation(
    state: FlockState,
    flock_center: np.ndarray,
    flock_radius: np.ndarray,
    mean_velocity: np.ndarray,
    field_target: np.ndarray,
    nearest_sheep: int,
    obstacle_rays: int,
    ray_range_m: float,
) -> np.ndarray:
    """(E, state_size) the observation row of every episode (columns: the module docstring).

    :param state: the batch
    :param flock_center: (E, 2) living sheep's centre
    :param flock_radius: (E,) the flock's radius
    :param mean_velocity: (E, 2) living sheep's mean velocity
    :param field_target: (E, 2) the field's lowest-potential point near the flock centre
    :param nearest_sheep: sheep listed per row
    :param obstacle_rays: obstacle distances per row (0: none)
    :param ray_range_m: longest obstacle distance reported
    """
    shepherd = state.shepherd_position
    E = len(shepherd)
    out = np.zeros((E, state_size(nearest_sheep, obstacle_rays)), np.float32)
    out[:, 0:2] = (flock_center - shepherd) / POSITION_SCALE_M
    out[:, 2] = flock_radius / POSITION_SCALE_M
    out[:, 3:5] = mean_velocity
    out[:, 5:7] = state.shepherd_velocity / SHEPHERD_SPEED_SCALE
    out[:, 7:9] = field_target - flock_center
    out[:, 9:11] = (state.goal_center - shepherd) / POSITION_SCALE_M
    out[:, 11] = np.linalg.norm(flock_center - shepherd, axis=1) / POSITION_SCALE_M
    if nearest_sheep:
        offsets = state.positions - shepherd[:, None, :]  # (E, N, 2)
        distance = np.where(state.alive, np.linalg.norm(offsets, axis=2), np.inf)
        order = np.argsort(distance, axis=1)[:, :nearest_sheep]
        picked = np.take_along_axis(offsets, order[..., None], axis=1)
        picked = np.where(np.take_along_axis(state.alive, order, axis=1)[..., None], picked, 0.0)
        listed = picked.shape[1]
        out[:, SUMMARY_COLUMNS : SUMMARY_COLUMNS + 2 * listed] = picked.reshape(E, -1) / POSITION_SCALE_M
    if obstacle_rays:
        rays = obstacle_distances(state, obstacle_rays, ray_range_m)
        out[:, SUMMARY_COLUMNS + 2 * nearest_sheep :] = rays / POSITION_SCALE_M
    return out


class LatestState:
    """The state observation's counterpart of :class:`herdflow.env.stack.FrameStacker`: each
    slot's newest row (no stacking), with the same methods, so the envs treat both alike.

    :param n_slots: number of episodes side by side
    :param size: columns of one row
    """

    def __init__(self, n_slots: int, size: int) -> None:
        self._rows = np.zeros((n_slots, size), np.float32)

    @property
    def observation_shape(self) -> tuple[int, ...]:
        return self._rows.shape[1:]

    def fill(self, slot: int, row: np.ndarray) -> None:
        """Start ``slot`` afresh with ``row``."""
        self._rows[slot] = row

    def push(self, rows: np.ndarray) -> None:
        """Every slot's new row."""
        self._rows[:] = rows

    def observation(self, slot: int) -> np.ndarray:
        """A fresh copy of ``slot``'s row."""
        return self._rows[slot].copy()

    def observations(self) -> np.ndarray:
        """A fresh copy of every slot's row (slots, size)."""
        return self._rows.copy()
