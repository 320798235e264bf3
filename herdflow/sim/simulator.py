"""The batched flock simulator (docs/method.md, the sheep): E episodes x N sheep per call.

Typical use::

    sim = FlockSimulator(SimParams())
    state = sim.reset([scenario] * 64, seeds=range(64), n_sheep=7)
    while not state.done.all():
        sim.step(state, shepherd_force)          # (E, 2) newtons
    state.success, state.completion_step

All arrays are numpy; the step itself is one call into the compiled kernel.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Iterable, Sequence

import numpy as np

from herdflow.errors import HerdflowError
from herdflow.geometry import polygon_edges
from herdflow.scenario.schema import Scenario
from herdflow.sim import kernel as K
from herdflow.sim.params import Coefficients, SimParams  # noqa: F401  (re-exported)

RUNNING, SUCCESS, TIMEOUT = K.RUNNING, K.SUCCESS, K.TIMEOUT
STATUS_NAMES = {RUNNING: "running", SUCCESS: "success", TIMEOUT: "timeout"}


@dataclass
class ObstacleArrays:
    """Per-episode obstacle edges, padded to the longest episode.

    :param segments: (E, S, 4) edges ``[x0, y0, x1, y1]``, edges of one polygon contiguous
    :param polygon_of: (E, S) polygon index of each edge
    :param count: (E,) number of valid edges per episode
    """

    segments: np.ndarray
    polygon_of: np.ndarray
    count: np.ndarray

    @classmethod
    def from_edges(cls, per_episode: Sequence[tuple[np.ndarray, np.ndarray]]) -> "ObstacleArrays":
        """Padded edge arrays from per-episode (edges (S, 4), polygon index (S,)) pairs."""
        width = max(1, max(len(s) for s, _ in per_episode))
        E = len(per_episode)
        segments = np.zeros((E, width, 4))
        polygon_of = np.full((E, width), -1, dtype=np.int64)
        count = np.zeros(E, dtype=np.int64)
        for e, (s, ids) in enumerate(per_episode):
            segments[e, : len(s)] = s
            polygon_of[e, : len(s)] = ids
            count[e] = len(s)
        return cls(segments, polygon_of, count)


@dataclass
class FlockState:
    """The whole mutable state of a batch of E episodes with up to N sheep.

    :param positions: (E, N, 2) sheep positions, metres
    :param velocities: (E, N, 2) sheep velocities, m/s
    :param alive: (E, N) padding mask; False slots are ignored everywhere
    :param shepherd_position: (E, 2)
    :param shepherd_velocity: (E, 2)
    :param step: (E,) simulation steps taken
    :param status: (E,) RUNNING, SUCCESS or TIMEOUT
    :param coefficients: (E, 5) behaviour coefficients (columns as :class:`Coefficients`)
    :param obstacles: per-episode obstacle edges
    :param world: (E, 2) world width and height
    :param goal_center: (E, 2)
    :param goal_radius: (E,)
    :param max_steps: (E,) episode limits in simulation steps
    :param noise_seed: (E,) seeds of the per-episode noise streams
    :param episode_seed: (E,) the seed each episode was reset with (controllers that draw
        something per episode, such as a roadmap, key it on this)
    :param scenarios: the scenario of each episode
    """

    positions: np.ndarray
    velocities: np.ndarray
    alive: np.ndarray
    shepherd_position: np.ndarray
    shepherd_velocity: np.ndarray
    step: np.ndarray
    status: np.ndarray
    coefficients: np.ndarray
    obstacles: ObstacleArrays
    world: np.ndarray
    goal_center: np.ndarray
    goal_radius: np.ndarray
    max_steps: np.ndarray
    noise_seed: np.ndarray
    episode_seed: np.ndarray
    scenarios: list[Scenario] = field(default_factory=list)

    @property
    def n_episodes(self) -> int:
        return self.positions.shape[0]

    @property
    def done(self) -> np.ndarray:
        """(E,) True once an episode succeeded or ran out of time."""
        return self.status != RUNNING

    @property
    def success(self) -> np.ndarray:
        return self.status == SUCCESS

    @property
    def completion_step(self) -> np.ndarray:
        """(E,) the first step with every sheep in the goal, -1 where not (yet) successful."""
        return np.where(self.status == SUCCESS, self.step, -1)

    def flock_center(self) -> np.ndarray:
        """(E, 2) mean position of the live sheep."""
        w = self.alive[..., None]
        return (self.positions * w).sum(axis=1) / np.maximum(w.sum(axis=1), 1)

    def flock_radius(self) -> np.ndarray:
        """(E,) distance from the flock centre to the farthest live sheep."""
        d = np.linalg.norm(self.positions - self.flock_center()[:, None, :], axis=-1)
        return np.where(self.alive, d, 0.0).max(axis=1)

    def take(self, episodes: np.ndarray) -> "FlockState":
        """A new batch of the chosen episodes (copies, in the order given).

        Writes to the result do not reach this batch: a controller can plan on the
        episodes still running (:func:`herdflow.evaluate.runner.run_rollout`).

        :param episodes: (K,) episode indices
        """
        episodes = np.asarray(episodes, dtype=np.int64)
        out = {
            f.name: getattr(self, f.name)[episodes] for f in fields(self) if f.name not in ("obstacles", "scenarios")
        }
        obstacles = ObstacleArrays(
            self.obstacles.segments[episodes], self.obstacles.polygon_of[episodes], self.obstacles.count[episodes]
        )
        scenarios = [self.scenarios[e] for e in episodes] if self.scenarios else []
        return FlockState(**out, obstacles=obstacles, scenarios=scenarios)

    def copy(self) -> "FlockState":
        """A deep copy of the mutable arrays (the static ones are shared)."""
        out = FlockState(**{f.name: getattr(self, f.name) for f in fields(self)})
        for name in ("positions", "velocities", "alive", "shepherd_position", "shepherd_velocity", "step", "status"):
            setattr(out, name, getattr(self, name).copy())
        return out


def episode_rng(seed: int) -> np.random.Generator:
    """The generator that places episode ``seed``'s flock and shepherd."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), 0x5EED]))


def _episode_edges(scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """Obstacle edges (S, 4) of one scenario, edges of one polygon contiguous, and their
    polygon index (S,)."""
    edges = [polygon_edges(o.vertices) for o in scenario.obstacles]
    if not edges:
        return np.zeros((0, 4)), np.zeros(0, dtype=np.int64)
    ids = np.concatenate([np.full(len(e), k, dtype=np.int64) for k, e in enumerate(edges)])
    return np.ascontiguousarray(np.concatenate(edges)), ids


def _free(points: np.ndarray, scenario: Scenario, edges: tuple[np.ndarray, np.ndarray], clearance: float) -> np.ndarray:
    segments, polygon_of = edges
    width, height = scenario.world
    return K.free_points(
        np.ascontiguousarray(points, dtype=np.float64),
        segments,
        polygon_of,
        len(segments),
        float(width),
        float(height),
        float(clearance),
    )


def _sample_spawn(
    scenario: Scenario,
    n: int,
    rng: np.random.Generator,
    clearance: float,
    edges: tuple[np.ndarray, np.ndarray] | None = None,
) -> np.ndarray:
    """Sheep positions drawn as the authors' simulator draws them: a Gaussian around the
    start centre whose standard deviation is the start radius, each draw kept when the
    body fits there (``clearance`` from every obstacle and wall) and the centre sees it
    (no obstacle in between, so a tail draw never lands behind a fence)."""
    edges = edges if edges is not None else _episode_edges(scenario)
    center, std = np.asarray(scenario.start.center, dtype=float), float(scenario.start.radius)
    segments = edges[0]
    chosen = np.zeros((0, 2))
    for _attempt in range(200):
        pts = center + std * rng.standard_normal((4 * n, 2))
        ok = _free(pts, scenario, edges, clearance)
        if len(segments):
            ok &= ~K.segments_block(np.ascontiguousarray(center), np.ascontiguousarray(pts), segments, len(segments))
        chosen = np.concatenate([chosen, pts[ok]])
        if len(chosen) >= n:
            return chosen[:n]
    raise HerdflowError(f"{scenario.name}: cannot place {n} sheep around the start")


def default_shepherd_start(
    scenario: Scenario, rng: np.random.Generator | None = None, edges: tuple[np.ndarray, np.ndarray] | None = None
) -> np.ndarray:
    """Behind the flock, away from the goal: on the far side of the start disc.

    Tries directions fanning out from straight behind until one lands in free space.
    """
    edges = edges if edges is not None else _episode_edges(scenario)
    start = np.asarray(scenario.start.center, dtype=float)
    goal = np.asarray(scenario.goal.center, dtype=float)
    away = start - goal
    base = np.arctan2(away[1], away[0]) if np.linalg.norm(away) > 1e-9 else 0.0
    distance = scenario.start.radius + 2.0
    deltas = np.deg2rad([0, 20, -20, 45, -45, 90, -90, 135, -135, 180])
    for dist in (distance, 0.5 * distance + 0.5, scenario.start.radius):
        candidates = start + dist * np.stack([np.cos(base + deltas), np.sin(base + deltas)], axis=1)
        ok = _free(candidates, scenario, edges, 0.5)
        if ok.any():
            return candidates[int(np.argmax(ok))]
    return start.copy()


# By default a batch steps on threads once it holds at least this many sheep slots
# (episodes x sheep). Below it one thread is faster: measured on 2 cores with 7 sheep on
# lattice goal 5, one step of E episodes took 68 vs 181 µs (E = 20), 151 vs 265 (50) and
# 304 vs 370 (100) on one thread vs two, and 708 vs 607 (200), 1200 vs 869 (400).
# Results do not depend on it.
PARALLEL_MIN_SHEEP = 1024


class FlockSimulator:
    """Batched Reynolds-boids flock with fear of a force-driven shepherd.

    :param params: physical constants shared by the batch
    :param parallel_threshold: batches of at least this many episodes run them on threads;
        None (the default): batches of at least :data:`PARALLEL_MIN_SHEEP` sheep slots
    """

    def __init__(self, params: SimParams | None = None, parallel_threshold: int | None = None) -> None:
        self.params = params or SimParams()
        self.parallel_threshold = parallel_threshold
        self._packed = self.params.pack()

    def reset(
        self,
        scenarios: Scenario | Sequence[Scenario],
        seeds: Iterable[int],
        n_sheep: int | Sequence[int],
        coefficients: Coefficients | Sequence[Coefficients] | None = None,
        max_steps: int | Sequence[int] | None = None,
    ) -> FlockState:
        """A fresh batch: one episode per seed.

        :param scenarios: one scenario for all episodes, or one per episode
        :param seeds: one integer >= 0 per episode; it fixes the spawn and the noise stream
        :param n_sheep: sheep per episode (one number, or one per episode; padded to the max)
        :param coefficients: behaviour coefficients (one set, one per episode, or defaults)
        :param max_steps: episode limits; default the scenario's, else ``params.default_max_steps``
        :raises HerdflowError: on an empty batch or a negative seed
        """
        seeds = [int(s) for s in seeds]
        E = len(seeds)
        if E == 0:
            raise HerdflowError("a batch needs at least one episode")
        if min(seeds) < 0:
            # numpy's SeedSequence takes no negative entropy.
            raise HerdflowError(f"seeds must be >= 0, got {min(seeds)}")
        if isinstance(scenarios, Scenario):
            scenarios = [scenarios] * E
        scenarios = list(scenarios)
        if len(scenarios) != E:
            raise HerdflowError(f"got {len(scenarios)} scenarios for {E} episodes")
        counts = np.broadcast_to(np.asarray(n_sheep, dtype=np.int64), (E,)).copy()
        if np.any(counts < 1):
            raise HerdflowError("every episode needs at least one sheep")
        N = int(counts.max())

        positions = np.zeros((E, N, 2))
        velocities = np.zeros((E, N, 2))
        alive = np.arange(N)[None, :] < counts[:, None]
        shepherd = np.zeros((E, 2))
        edges_of: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # one rasterisation per distinct map
        for sc in scenarios:
            if id(sc) not in edges_of:
                edges_of[id(sc)] = _episode_edges(sc)
        for e, (sc, seed) in enumerate(zip(scenarios, seeds)):
            rng = episode_rng(seed)
            edges = edges_of[id(sc)]
            positions[e, : counts[e]] = _sample_spawn(sc, int(counts[e]), rng, self.params.body_radius, edges)
            heading = rng.random(int(counts[e])) * 2.0 * np.pi
            velocities[e, : counts[e]] = self.params.spawn_speed * np.stack([np.cos(heading), np.sin(heading)], -1)
            # Padding slots sit on the first sheep so they never distort bounding boxes.
            positions[e, counts[e] :] = positions[e, 0]
            shepherd[e] = sc.shepherd if sc.shepherd is not None else default_shepherd_start(sc, rng, edges)

        if max_steps is None:
            limits = [sc.max_steps if sc.max_steps is not None else self.params.default_max_steps for sc in scenarios]
        else:
            limits = np.broadcast_to(np.asarray(max_steps), (E,))
        noise_seed = np.array(
            [np.random.SeedSequence([s, 0xF10C]).generate_state(1, np.uint64)[0] for s in seeds], dtype=np.uint64
        )
        return FlockState(
            positions=positions,
            velocities=velocities,
            alive=alive,
            shepherd_position=shepherd,
            shepherd_velocity=np.zeros((E, 2)),
            step=np.zeros(E, dtype=np.int64),
            status=np.zeros(E, dtype=np.int64),
            coefficients=Coefficients.stack(coefficients or Coefficients(), E),
            obstacles=ObstacleArrays.from_edges([edges_of[id(sc)] for sc in scenarios]),
            world=np.array([sc.world for sc in scenarios], dtype=float),
            goal_center=np.array([sc.goal.center for sc in scenarios], dtype=float),
            goal_radius=np.array([sc.goal.radius for sc in scenarios], dtype=float),
            max_steps=np.asarray(limits, dtype=np.int64).copy(),
            noise_seed=noise_seed,
            episode_seed=np.array(seeds, dtype=np.int64),
            scenarios=scenarios,
        )

    def step(
        self,
        state: FlockState,
        shepherd_force: np.ndarray | None = None,
        external_force: np.ndarray | None = None,
        n_steps: int = 1,
    ) -> None:
        """Advance every running episode by ``n_steps`` simulation steps, in place.

        :param state: the batch
        :param shepherd_force: (E, 2) command force on the shepherd, held for the n steps
        :param external_force: (E, N, 2) extra force on each sheep (e.g. the potential
            field), held for the n steps; None for none
        :param n_steps: steps to take (a learner's frame skip)
        """
        E, N = state.alive.shape
        if shepherd_force is None:
            shepherd_force = np.zeros((E, 2))
        shepherd_force = np.ascontiguousarray(shepherd_force, dtype=np.float64)
        if shepherd_force.shape != (E, 2):
            raise HerdflowError(f"shepherd_force must be {(E, 2)}, got {shepherd_force.shape}")
        use_ext = external_force is not None
        if use_ext:
            ext = np.ascontiguousarray(external_force, dtype=np.float64)
            if ext.shape != (E, N, 2):
                raise HerdflowError(f"external_force must be {(E, N, 2)}, got {ext.shape}")
        else:
            ext = _EMPTY_EXT
        force, acc = self._scratch(E, N)
        threads = E * N >= PARALLEL_MIN_SHEEP if self.parallel_threshold is None else E >= self.parallel_threshold
        advance = K.advance_parallel if threads else K.advance_serial
        advance(
            int(n_steps),
            state.positions,
            state.velocities,
            state.alive,
            state.shepherd_position,
            state.shepherd_velocity,
            shepherd_force,
            ext,
            use_ext,
            state.coefficients,
            state.obstacles.segments,
            state.obstacles.polygon_of,
            state.obstacles.count,
            state.world,
            state.goal_center,
            state.goal_radius,
            state.max_steps,
            state.step,
            state.status,
            state.noise_seed,
            self._packed,
            force,
            acc,
        )

    def _scratch(self, E: int, N: int) -> tuple[np.ndarray, np.ndarray]:
        """Per-call work arrays of the kernel, kept between calls of the same shape."""
        bufs = getattr(self, "_scratch_bufs", None)
        if bufs is None or bufs[0].shape != (E, N, 2):
            bufs = (np.empty((E, N, 2)), np.empty((E, N, K.A_SIZE)))
            self._scratch_bufs = bufs
        return bufs

    @staticmethod
    def inside_obstacles(state: FlockState, points: np.ndarray) -> np.ndarray:
        """(E, M) True where ``points`` (E, M, 2) lie inside their episode's obstacles."""
        return K.inside_obstacles(
            np.ascontiguousarray(points, dtype=np.float64),
            state.obstacles.segments,
            state.obstacles.polygon_of,
            state.obstacles.count,
        )


_EMPTY_EXT = np.zeros((1, 1, 2))
