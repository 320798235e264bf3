"""Per-episode metrics (docs/method.md, evaluation), accumulated batched while a rollout runs, and aggregates.

Per episode: success, completion steps, shepherd path length (m), maximum group radius
over the episode (m), energy per unit time (path length / elapsed time, m/s) and the
termination cause. Aggregates: the success rate with its 95 % Wilson score interval, and
mean ± standard deviation of the other metrics over the successful episodes only.

Flock statistics, per episode, each a mean over the episode's own simulation steps (the
state after each step it took): the speed of the flock centre (|c(t) − c(t−1)| / dt, m/s),
the flock radius (m) and the distance from the shepherd to its nearest sheep (m), all over
the live sheep. Their aggregates are means over *all* episodes, successes and failures
alike: they describe how the flock moved, which a failed episode shows as well.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from herdflow.sim import SUCCESS, TIMEOUT, FlockState
from herdflow.sim.kernel import flock_center_radius

# Two-sided 95 % standard-normal quantile (Φ⁻¹(0.975)).
Z_95 = 1.959963984540054

TERMINATION_NAMES = {SUCCESS: "success", TIMEOUT: "timeout"}


@dataclass(frozen=True)
class EpisodeMetrics:
    """The outcome of one episode.

    :param seed: the episode's seed
    :param success: every sheep was in the goal at one step
    :param steps: simulation steps taken (the completion step when successful)
    :param path_length_m: distance the shepherd travelled, m
    :param max_radius_m: largest flock radius (centre to farthest sheep) seen, m
    :param energy_per_s: path length per second of episode time, m/s
    :param termination: why the episode ended (``success``, ``timeout``)
    :param mean_flock_speed_mps: mean speed of the flock centre over the episode's steps, m/s
    :param mean_flock_radius_m: mean flock radius (centre to farthest sheep) over its steps, m
    :param mean_shepherd_nearest_sheep_m: mean distance from the shepherd to its nearest
        sheep over its steps, m
    """

    seed: int
    success: bool
    steps: int
    path_length_m: float
    max_radius_m: float
    energy_per_s: float
    termination: str
    mean_flock_speed_mps: float
    mean_flock_radius_m: float
    mean_shepherd_nearest_sheep_m: float

    def as_json(self) -> dict:
        """A run record of the ``rollout --json`` document, plus the flock statistics."""
        return {
            "seed": self.seed,
            "success": self.success,
            "steps": self.steps,
            "path_length_m": self.path_length_m,
            "max_radius_m": self.max_radius_m,
            "energy_per_s": self.energy_per_s,
            "termination": self.termination,
            "mean_flock_speed_mps": self.mean_flock_speed_mps,
            "mean_flock_radius_m": self.mean_flock_radius_m,
            "mean_shepherd_nearest_sheep_m": self.mean_shepherd_nearest_sheep_m,
        }


class MetricsAccumulator:
    """Batched running totals; call :meth:`update` after every simulation step.

    The flock statistics are kept as sums over the steps each episode took
    (:attr:`flock_speed_sum`, :attr:`flock_radius_sum`, :attr:`nearest_sheep_sum`) and the
    number of those steps (:attr:`counted_steps`); :meth:`episodes` divides.

    :param state: the batch right after reset
    :param dt: simulation step, seconds (for energy per unit time and the centre speed)
    """

    def __init__(self, state: FlockState, dt: float) -> None:
        self.dt = dt
        self.path_length = np.zeros(state.n_episodes)
        self.max_radius = state.flock_radius().copy()
        self.flock_speed_sum = np.zeros(state.n_episodes)
        self.flock_radius_sum = np.zeros(state.n_episodes)
        self.nearest_sheep_sum = np.zeros(state.n_episodes)
        self.counted_steps = np.zeros(state.n_episodes, dtype=np.int64)
        self._shepherd = state.shepherd_position.copy()
        self._center = state.flock_center().copy()
        self._running = ~state.done

    def update(self, state: FlockState) -> None:
        """Add the step just taken by the episodes that were still running before it."""
        _accumulate_step(
            state.positions,
            state.alive,
            state.shepherd_position,
            self._running,
            self.dt,
            self._shepherd,
            self._center,
            self.path_length,
            self.max_radius,
            self.flock_speed_sum,
            self.flock_radius_sum,
            self.nearest_sheep_sum,
            self.counted_steps,
        )
        self._running = ~state.done

    def _per_step(self, total: np.ndarray) -> np.ndarray:
        """(E,) ``total`` over each episode's counted steps; 0 for an episode that took none
        (as energy per unit time is 0 without elapsed time)."""
        return np.where(self.counted_steps > 0, total / np.maximum(self.counted_steps, 1), 0.0)

    def episodes(self, state: FlockState, seeds) -> list[EpisodeMetrics]:
        """One record per episode (finished or not: unfinished count as their status says)."""
        speed = self._per_step(self.flock_speed_sum)
        radius = self._per_step(self.flock_radius_sum)
        nearest = self._per_step(self.nearest_sheep_sum)
        out = []
        for e, seed in enumerate(seeds):
            steps = int(state.step[e])
            elapsed = steps * self.dt
            path = float(self.path_length[e])
            status = int(state.status[e])
            out.append(
                EpisodeMetrics(
                    seed=int(seed),
                    success=status == SUCCESS,
                    steps=steps,
                    path_length_m=path,
                    max_radius_m=float(self.max_radius[e]),
                    energy_per_s=path / elapsed if elapsed > 0 else 0.0,
                    termination=TERMINATION_NAMES.get(status, "running"),
                    mean_flock_speed_mps=float(speed[e]),
                    mean_flock_radius_m=float(radius[e]),
                    mean_shepherd_nearest_sheep_m=float(nearest[e]),
                )
            )
        return out


@nb.njit(cache=True)
def _accumulate_step(
    positions,
    alive,
    shepherd,
    running,
    dt,
    last_shepherd,
    last_centre,
    path_length,
    max_radius,
    speed_sum,
    radius_sum,
    nearest_sum,
    counted_steps,
):
    """One step of every episode into the sums (in place); the episodes that were not
    running add nothing, but their last shepherd position and flock centre move on."""
    for e in range(positions.shape[0]):
        cx, cy, radius, _count = flock_center_radius(positions, alive, e)
        if running[e]:
            path_length[e] += math.sqrt(
                (shepherd[e, 0] - last_shepherd[e, 0]) ** 2 + (shepherd[e, 1] - last_shepherd[e, 1]) ** 2
            )
            max_radius[e] = max(max_radius[e], radius)
            speed_sum[e] += math.sqrt((cx - last_centre[e, 0]) ** 2 + (cy - last_centre[e, 1]) ** 2) / dt
            radius_sum[e] += radius
            nearest = np.inf
            for i in range(alive.shape[1]):
                if alive[e, i]:
                    d = math.sqrt(
                        (positions[e, i, 0] - shepherd[e, 0]) ** 2 + (positions[e, i, 1] - shepherd[e, 1]) ** 2
                    )
                    nearest = min(nearest, d)
            nearest_sum[e] += nearest
            counted_steps[e] += 1
        last_shepherd[e, 0] = shepherd[e, 0]
        last_shepherd[e, 1] = shepherd[e, 1]
        last_centre[e, 0] = cx
        last_centre[e, 1] = cy


def nearest_sheep_distance(state: FlockState) -> np.ndarray:
    """(E,) distance from each episode's shepherd to its nearest live sheep, m.

    :param state: the batch (padding slots, ``alive`` False, are left out)
    """
    d = np.linalg.norm(state.positions - state.shepherd_position[:, None, :], axis=-1)
    return np.where(state.alive, d, np.inf).min(axis=1)


def wilson_interval(successes: int, trials: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % by default).

    centre = (p̂ + z²/2n) / (1 + z²/n), half-width = z·√(p̂(1−p̂)/n + z²/4n²) / (1 + z²/n).
    ``(0.0, 1.0)`` for zero trials.
    """
    if trials <= 0:
        return 0.0, 1.0
    p = successes / trials
    z2 = z * z
    denominator = 1.0 + z2 / trials
    centre = (p + z2 / (2 * trials)) / denominator
    half = z * math.sqrt(p * (1 - p) / trials + z2 / (4 * trials * trials)) / denominator
    # The interval always holds p̂; clamping keeps round-off from excluding it at k = 0 or n.
    return max(0.0, min(p, centre - half)), min(1.0, max(p, centre + half))


@dataclass(frozen=True)
class Aggregate:
    """Summary of a set of episodes; means and standard deviations over successes only
    (None when nothing succeeded), except the flock statistics.

    :param episodes: number of episodes
    :param successes: number of successful ones
    :param success_rate: successes / episodes
    :param success_ci95: 95 % Wilson interval of the success rate
    :param mean_flock_speed_mps: mean over *all* episodes of their mean flock-centre speed
        (None for no episodes); likewise the next two
    :param mean_flock_radius_m: mean over all episodes of their mean flock radius
    :param mean_shepherd_nearest_sheep_m: mean over all episodes of their mean
        shepherd-to-nearest-sheep distance
    """

    episodes: int
    successes: int
    success_rate: float
    success_ci95: tuple[float, float]
    mean_completion_steps: float | None
    std_completion_steps: float | None
    mean_path_length_m: float | None
    std_path_length_m: float | None
    mean_max_radius_m: float | None
    std_max_radius_m: float | None
    mean_energy_per_s: float | None
    std_energy_per_s: float | None
    mean_flock_speed_mps: float | None
    mean_flock_radius_m: float | None
    mean_shepherd_nearest_sheep_m: float | None


def _mean_std(values: list[float]) -> tuple[float | None, float | None]:
    if not values:
        return None, None
    array = np.asarray(values, dtype=float)
    return float(array.mean()), float(array.std())


def aggregate(episodes: list[EpisodeMetrics]) -> Aggregate:
    """Success rate with Wilson interval; mean/std (population) of the rest over successes,
    but the flock statistics' means over every episode."""
    won = [ep for ep in episodes if ep.success]
    n = len(episodes)
    steps = _mean_std([ep.steps for ep in won])
    path = _mean_std([ep.path_length_m for ep in won])
    radius = _mean_std([ep.max_radius_m for ep in won])
    energy = _mean_std([ep.energy_per_s for ep in won])
    speed = _mean_std([ep.mean_flock_speed_mps for ep in episodes])
    flock_radius = _mean_std([ep.mean_flock_radius_m for ep in episodes])
    nearest = _mean_std([ep.mean_shepherd_nearest_sheep_m for ep in episodes])
    return Aggregate(
        episodes=n,
        successes=len(won),
        success_rate=len(won) / n if n else 0.0,
        success_ci95=wilson_interval(len(won), n),
        mean_completion_steps=steps[0],
        std_completion_steps=steps[1],
        mean_path_length_m=path[0],
        std_path_length_m=path[1],
        mean_max_radius_m=radius[0],
        std_max_radius_m=radius[1],
        mean_energy_per_s=energy[0],
        std_energy_per_s=energy[1],
        mean_flock_speed_mps=speed[0],
        mean_flock_radius_m=flock_radius[0],
        mean_shepherd_nearest_sheep_m=nearest[0],
    )
