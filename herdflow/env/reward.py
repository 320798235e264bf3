"""The surrogate reward (docs/env.md, the paper's Sec. IV-B.4), batched over episodes.

Per agent step, from the state at the end of its frame skip:

- **force projection**: for every sheep, the fear force ``f`` the shepherd puts on it (the
  simulator's fear shape ``(1 - d/r_f) * unit(p - s)`` with a unit coefficient: the
  learner never knows the sheep's coefficients) projected on the field force ``a`` at the
  sheep, ``r = (f.a / |a|^2) a``; its signed length ``f.a / |a|`` (sign of ``f.a``, size
  ``|r|``) averaged over the flock lies in [-1, 1], times ``projection_scale`` (2) gives
  the paper's [-2, +2];
- **no push**: ``no_push_penalty`` when no sheep is within the fear range;
- **radius**: ``radius_penalty`` when the flock radius exceeds ``radius_penalty_m``
  (paper: 30 px = 6 m); beyond ``radius_terminate_m`` (40 px = 8 m) the episode ends in
  failure;
- **distance**: ``distance_penalty`` when the shepherd is farther than
  ``distance_penalty_m`` (60 px = 12 m) from the flock centre; beyond
  ``distance_terminate_m`` (80 px = 16 m) the episode ends in failure;
- **end**: ``success_reward`` (+20) when every sheep is in the goal, ``failure_reward``
  (-20) on a failure termination or a time-out;
- **progress** (ours, not the paper's; off by default): ``progress_scale`` per metre by
  which the flock's mean distance to the goal, along the map's free cells, shrank during
  the agent step (negative when the flock fell back). The paper's terms reward pushing
  along the field at every sheep, wherever the flock is; this one rewards getting nearer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from herdflow.errors import InvalidValue
from herdflow.ranges import RangeChecked, non_negative, non_positive, positive

# Why an episode ended (info["termination"]); "running" while it goes on.
RUNNING = "running"
SUCCESS = "success"
TIMEOUT = "timeout"
RADIUS = "radius"
DISTANCE = "distance"
CAUSES = (RUNNING, SUCCESS, RADIUS, DISTANCE, TIMEOUT)
_RUNNING, _SUCCESS, _RADIUS, _DISTANCE, _TIMEOUT = range(len(CAUSES))
# The terms a step's reward is the sum of (info["reward_terms"]).
REWARD_TERMS = ("projection", "no_push", "radius", "distance", "terminal", "progress")


@dataclass(frozen=True)
class RewardParams(RangeChecked):
    """Reward constants (``params.yaml: env.reward``); thresholds in metres.

    :param projection_scale: the flock-mean signed projection (in [-1, 1]) is multiplied
        by this (paper: rewards in [-2, +2])
    :param no_push_penalty: reward of a step that leaves every sheep outside the fear range
    :param radius_penalty_m: flock radius above which ``radius_penalty`` applies (paper: 30 px
        = 6 m; our default 12 m, the thresholds follow the authors' wider flock)
    :param radius_penalty: reward added while the radius is too large (paper: "large negative")
    :param radius_terminate_m: flock radius above which the episode fails (paper: 40 px = 8 m,
        ours 25 m: at 8 m the complex rule itself fails most training episodes)
    :param distance_penalty_m: shepherd-to-flock-centre distance above which
        ``distance_penalty`` applies (paper: 60 px = 12 m, ours 20 m)
    :param distance_penalty: reward added while the shepherd is too far
    :param distance_terminate_m: distance above which the episode fails (paper: 80 px = 16 m,
        ours 35 m)
    :param success_reward: reward when the flock reaches the goal (paper: +20)
    :param failure_reward: reward on a failure or a time-out (paper: -20)
    :param progress_scale: reward per metre the flock's mean distance to the goal along
        free cells shrank during the agent step (not in the paper; 0: the term is off)
    """

    projection_scale: float = non_negative(2.0, "0: no projection reward")
    # Penalties only take away (0: none); the terminal rewards keep their sign.
    no_push_penalty: float = non_positive(-0.1, "0: none")
    radius_penalty_m: float = positive(12.0)
    radius_penalty: float = non_positive(-2.0, "0: none")
    radius_terminate_m: float = positive(25.0)
    distance_penalty_m: float = positive(20.0)
    distance_penalty: float = non_positive(-1.0, "0: none")
    distance_terminate_m: float = positive(35.0)
    success_reward: float = non_negative(20.0)
    failure_reward: float = non_positive(-20.0)
    progress_scale: float = non_negative(0.0, "0: off")

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.radius_penalty_m <= self.radius_terminate_m:
            raise InvalidValue("radius_penalty_m", "must not exceed radius_terminate_m")
        if not self.distance_penalty_m <= self.distance_terminate_m:
            raise InvalidValue("distance_penalty_m", "must not exceed distance_terminate_m")

    def pack(self) -> np.ndarray:
        """The constants in the order the compiled combiner reads them."""
        return np.array(
            [
                self.projection_scale,
                self.no_push_penalty,
                self.radius_penalty_m,
                self.radius_penalty,
                self.radius_terminate_m,
                self.distance_penalty_m,
                self.distance_penalty,
                self.distance_terminate_m,
                self.success_reward,
                self.failure_reward,
                self.progress_scale,
            ]
        )


@nb.njit(cache=True)
def _projection(positions, alive, shepherd, force_grids, grid_shape, cell, fear_range, projection, pushed):
    """Flock-mean signed projection of the (unit) fear force on the field force, and the
    number of sheep within the fear range, per episode."""
    E, N = alive.shape
    for e in range(E):
        total = 0.0
        count = 0
        near = 0
        rows = grid_shape[e, 0]
        cols = grid_shape[e, 1]
        for i in range(N):
            if not alive[e, i]:
                continue
            count += 1
            dx = positions[e, i, 0] - shepherd[e, 0]
            dy = positions[e, i, 1] - shepherd[e, 1]
            d = math.sqrt(dx * dx + dy * dy)
            if d >= fear_range or d <= 1e-12:
                continue
            near += 1
            scale = (1.0 - d / fear_range) / d
            fx = scale * dx
            fy = scale * dy
            c = min(max(int(math.floor(positions[e, i, 0] / cell)), 0), cols - 1)
            r = min(max(int(math.floor(positions[e, i, 1] / cell)), 0), rows - 1)
            ax = force_grids[e, r, c, 0]
            ay = force_grids[e, r, c, 1]
            norm = math.sqrt(ax * ax + ay * ay)
            if norm > 1e-12:
                total += (fx * ax + fy * ay) / norm
        projection[e] = total / count if count > 0 else 0.0
        pushed[e] = near


def projection_terms(
    positions: np.ndarray,
    alive: np.ndarray,
    shepherd: np.ndarray,
    force_grids: np.ndarray,
    grid_shape: np.ndarray,
    cell: float,
    fear_range: float,
) -> tuple[np.ndarray, np.ndarray]:
    """The flock-mean signed projection in [-1, 1] (E,) and the sheep pushed (E,).

    :param positions: (E, N, 2) sheep positions, metres
    :param alive: (E, N) live-sheep mask
    :param shepherd: (E, 2) shepherd positions
    :param force_grids: (E, rows, cols, 2) each episode's field force grid (padded)
    :param grid_shape: (E, 2) each episode's (rows, cols)
    :param cell: grid cell size, metres
    :param fear_range: the fear range r_f, metres
    """
    E = alive.shape[0]
    projection = np.zeros(E)
    pushed = np.zeros(E, dtype=np.int64)
    _projection(
        np.ascontiguousarray(positions, dtype=np.float64),
        alive,
        np.ascontiguousarray(shepherd, dtype=np.float64),
        force_grids,
        grid_shape,
        float(cell),
        float(fear_range),
        projection,
        pushed,
    )
    return projection, pushed


@nb.njit(cache=True)
def _flock_goal_distance(positions, alive, grids, grid_shape, cell, out):
    """Mean over the live sheep of the goal distance at each sheep's cell, per episode."""
    E, N = alive.shape
    for e in range(E):
        rows = grid_shape[e, 0]
        cols = grid_shape[e, 1]
        total = 0.0
        count = 0
        for i in range(N):
            if not alive[e, i]:
                continue
            c = min(max(int(math.floor(positions[e, i, 0] / cell)), 0), cols - 1)
            r = min(max(int(math.floor(positions[e, i, 1] / cell)), 0), rows - 1)
            total += grids[e, r, c]
            count += 1
        out[e] = total / count if count > 0 else 0.0


def flock_goal_distance(
    positions: np.ndarray, alive: np.ndarray, distance_grids: np.ndarray, grid_shape: np.ndarray, cell: float
) -> np.ndarray:
    """(E,) the flock's mean distance to the goal, metres: each live sheep's cell looked up
    in its episode's grid (:attr:`herdflow.env.maps.MapData.goal_distance_m`), averaged.

    :param positions: (E, N, 2) sheep positions, metres
    :param alive: (E, N) live-sheep mask
    :param distance_grids: (E, rows, cols) each episode's goal-distance grid (padded)
    :param grid_shape: (E, 2) each episode's (rows, cols)
    :param cell: grid cell size, metres
    """
    out = np.zeros(alive.shape[0])
    _flock_goal_distance(
        np.ascontiguousarray(positions, dtype=np.float64), alive, distance_grids, grid_shape, float(cell), out
    )
    return out


@dataclass
class RewardOutcome:
    """One agent step's rewards and episode ends, per episode (arrays over E).

    :param total: the reward
    :param projection: the force-projection term
    :param no_push: the no-push term
    :param radius: the radius-violation term
    :param distance: the distance-violation term
    :param terminal: the success / failure / time-out term
    :param progress: the progress term (0 while ``progress_scale`` is 0)
    :param terminated: success or failure (the MDP ended)
    :param truncated: time-out only
    :param success: every sheep in the goal
    :param cause: why each episode ended (or "running")
    """

    total: np.ndarray
    projection: np.ndarray
    no_push: np.ndarray
    radius: np.ndarray
    distance: np.ndarray
    terminal: np.ndarray
    progress: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    success: np.ndarray
    cause: list[str]

    def terms(self, e: int) -> dict[str, float]:
        """Episode ``e``'s terms as a fresh dict (for its info)."""
        return {name: float(getattr(self, name)[e]) for name in REWARD_TERMS}


@nb.njit(cache=True)
def _combine(
    projection,
    pushed,
    flock_radius,
    shepherd_distance,
    success,
    timed_out,
    progress_m,
    c,
    total,
    projection_term,
    no_push,
    radius,
    distance,
    terminal,
    progress,
    terminated,
    truncated,
    cause,
):
    """The reward terms per episode (``c`` is :meth:`RewardParams.pack`)."""
    for e in range(projection.shape[0]):
        projection_term[e] = c[0] * projection[e]
        no_push[e] = c[1] if pushed[e] == 0 else 0.0
        radius[e] = c[3] if flock_radius[e] > c[2] else 0.0
        distance[e] = c[6] if shepherd_distance[e] > c[5] else 0.0
        radius_fail = flock_radius[e] > c[4]
        distance_fail = shepherd_distance[e] > c[7]
        code = _RUNNING
        if success[e]:
            code = _SUCCESS
        elif radius_fail:
            code = _RADIUS
        elif distance_fail:
            code = _DISTANCE
        elif timed_out[e]:
            code = _TIMEOUT
        terminal[e] = c[8] if code == _SUCCESS else (c[9] if code != _RUNNING else 0.0)
        terminated[e] = code == _SUCCESS or code == _RADIUS or code == _DISTANCE
        truncated[e] = code == _TIMEOUT
        cause[e] = code
        progress[e] = c[10] * progress_m[e]
        total[e] = projection_term[e] + no_push[e] + radius[e] + distance[e] + terminal[e] + progress[e]


def evaluate_reward(
    params: RewardParams,
    projection: np.ndarray,
    pushed: np.ndarray,
    flock_radius: np.ndarray,
    shepherd_distance: np.ndarray,
    success: np.ndarray,
    timed_out: np.ndarray,
    progress_m: np.ndarray | None = None,
) -> RewardOutcome:
    """Combine the reward terms for a batch of episodes.

    Success wins over everything; then a radius failure, a distance failure, a time-out.

    :param params: the constants
    :param projection: (E,) flock-mean signed projection in [-1, 1]
    :param pushed: (E,) sheep within the fear range
    :param flock_radius: (E,) metres
    :param shepherd_distance: (E,) shepherd to flock centre, metres
    :param success: (E,) the simulator reports every sheep in the goal
    :param timed_out: (E,) the simulator reports the step limit reached
    :param progress_m: (E,) metres by which the flock's mean goal distance shrank during
        the step (:func:`flock_goal_distance` before minus after; None: not measured, 0)
    """
    E = len(projection)
    out = {name: np.zeros(E) for name in ("total", *REWARD_TERMS)}
    progress_m = np.zeros(E) if progress_m is None else np.asarray(progress_m, dtype=np.float64)
    terminated = np.zeros(E, dtype=bool)
    truncated = np.zeros(E, dtype=bool)
    cause = np.zeros(E, dtype=np.int64)
    _combine(
        np.asarray(projection, dtype=np.float64),
        np.asarray(pushed, dtype=np.int64),
        np.asarray(flock_radius, dtype=np.float64),
        np.asarray(shepherd_distance, dtype=np.float64),
        np.asarray(success, dtype=np.bool_),
        np.asarray(timed_out, dtype=np.bool_),
        progress_m,
        params.pack(),
        out["total"],
        out["projection"],
        out["no_push"],
        out["radius"],
        out["distance"],
        out["terminal"],
        out["progress"],
        terminated,
        truncated,
        cause,
    )
    return RewardOutcome(
        **out,
        terminated=terminated,
        truncated=truncated,
        success=cause == _SUCCESS,
        cause=[CAUSES[k] for k in cause.tolist()],
    )
