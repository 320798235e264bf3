"""The herding task for E episodes on one batched simulator: the engine of both envs.

:class:`HerdBatch` owns the simulator state of E slots, each slot's map data, the
renderer and the frame stacker. :class:`herdflow.env.herd_env.HerdEnv` is one slot;
:class:`herdflow.env.vec_env.HerdVecEnv` is E slots. Every random draw of a slot comes
from that slot's own generator, in a fixed order, and the simulator's noise depends only
on the episode's seed, so a slot of a batch and a single env seeded alike produce the
same observations and rewards bit for bit.

Per slot reset, in this order from the slot's generator: the map (source), the sheep
count, the behaviour coefficients (when randomised), the simulator seed. Per agent step:
one angle-noise draw.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping

import numba as nb
import numpy as np

from herdflow.env.config import EnvParams
from herdflow.env.maps import MapData, ScenarioSource, advance_start, build_map_data, load_scenario_spec
from herdflow.env.observation import FrameInputs, ObservationRenderer
from herdflow.env.reward import REWARD_TERMS, RewardOutcome, evaluate_reward, flock_goal_distance, projection_terms
from herdflow.env.stack import FrameStacker
from herdflow.env.state import LatestState, state_observation, state_size
from herdflow.errors import HerdflowError, OptionsError
from herdflow.field.potential import FieldParams
from herdflow.loader import check_keys
from herdflow.scenario.schema import Scenario
from herdflow.sim import RUNNING, SUCCESS, TIMEOUT, FlockSimulator, FlockState
from herdflow.sim.kernel import flock_center_radius
from herdflow.sim.simulator import ObstacleArrays

# Simulator seeds are drawn below this bound (any int64 would do; this keeps them readable).
SIM_SEED_BOUND = 2**31 - 1
# Reset options a caller may pass (``reset(options=...)``) for one episode.
RESET_OPTIONS = ("scenario", "n_sheep", "flock_advance_m", "flock_back_m", "max_steps")


@nb.njit(cache=True)
def _flock_summary(
    positions,
    velocities,
    alive,
    shepherd,
    targets,
    grid_shape,
    cell,
    center,
    radius,
    mean_velocity,
    distance,
    field_target,
):
    """Per episode: flock centre, radius (farthest live sheep), mean velocity, the
    shepherd's distance to the centre and the field line's target at the centre's cell."""
    E, N = alive.shape
    for e in range(E):
        cx, cy, flock_radius, n = flock_center_radius(positions, alive, e)
        vx = 0.0
        vy = 0.0
        for i in range(N):
            if alive[e, i]:
                vx += velocities[e, i, 0]
                vy += velocities[e, i, 1]
        if n > 0:
            vx /= n
            vy /= n
        center[e, 0] = cx
        center[e, 1] = cy
        radius[e] = flock_radius
        mean_velocity[e, 0] = vx
        mean_velocity[e, 1] = vy
        distance[e] = math.sqrt((shepherd[e, 0] - cx) ** 2 + (shepherd[e, 1] - cy) ** 2)
        r = min(max(int(math.floor(cy / cell)), 0), grid_shape[e, 0] - 1)
        c = min(max(int(math.floor(cx / cell)), 0), grid_shape[e, 1] - 1)
        field_target[e, 0] = targets[e, r, c, 0]
        field_target[e, 1] = targets[e, r, c, 1]


def _empty_state(n_slots: int, n_sheep: int) -> FlockState:
    """A batch of E slots that are all over (TIMEOUT) until their first reset."""
    E, N = n_slots, n_sheep
    return FlockState(
        positions=np.zeros((E, N, 2)),
        velocities=np.zeros((E, N, 2)),
        alive=np.zeros((E, N), dtype=bool),
        shepherd_position=np.zeros((E, 2)),
        shepherd_velocity=np.zeros((E, 2)),
        step=np.zeros(E, dtype=np.int64),
        status=np.full(E, TIMEOUT, dtype=np.int64),
        coefficients=np.zeros((E, 5)),
        obstacles=ObstacleArrays(np.zeros((E, 1, 4)), np.full((E, 1), -1, dtype=np.int64), np.zeros(E, dtype=np.int64)),
        world=np.ones((E, 2)),
        goal_center=np.zeros((E, 2)),
        goal_radius=np.ones(E),
        max_steps=np.ones(E, dtype=np.int64),
        noise_seed=np.zeros(E, dtype=np.uint64),
        episode_seed=np.zeros(E, dtype=np.int64),
        scenarios=[None] * E,
    )


class HerdBatch:
    """E herding episodes stepped together.

    :param n_slots: E
    :param source: where each episode's map comes from
    :param params: environment parameters
    :param n_sheep: (low, high) sheep per episode, drawn uniformly
    :param randomize: draw the behaviour coefficients per episode (``params.randomization``), or
        a :class:`~herdflow.sim.params.CoefficientDistribution` to draw them from
    :param max_steps: episode limit in simulation steps for every episode (None: the map's)
    :param option_field_params: field parameters of a map given through ``reset(options=)``
    """

    def __init__(
        self,
        n_slots: int,
        source: ScenarioSource,
        params: EnvParams,
        n_sheep: tuple[int, int],
        randomize: Any,
        max_steps: int | None,
        option_field_params: FieldParams | None = None,
    ) -> None:
        if n_slots < 1:
            raise HerdflowError("a batch needs at least one slot")
        low, high = int(n_sheep[0]), int(n_sheep[1])
        if not 1 <= low <= high:
            raise HerdflowError(f"n_sheep: expected a count >= 1 or a range low <= high, got {n_sheep!r}")
        if max_steps is not None and int(max_steps) < 1:
            raise HerdflowError(f"max_steps: must be >= 1, got {max_steps!r}")
        self.n_slots = n_slots
        self.source = source
        self.params = params
        self.n_sheep = (low, high)
        self.randomize = randomize
        self.max_steps = None if max_steps is None else int(max_steps)
        self.option_field_params = option_field_params or FieldParams()
        self.sim = FlockSimulator(params.sim, parallel_threshold=params.parallel_threshold)
        obs = params.observation
        # The frames' renderer and stack, or the state observation's newest rows (env.observation.kind).
        self.renderer: ObservationRenderer | None = None
        self.stacker: FrameStacker | LatestState
        if obs.kind == "frames":
            self.renderer = ObservationRenderer(obs, n_slots)
            self.stacker = FrameStacker(n_slots, params.frame_stack, (obs.size_px, obs.size_px))
        else:
            self.stacker = LatestState(n_slots, state_size(obs.nearest_sheep, obs.obstacle_rays))
        self.state = _empty_state(n_slots, high)
        self.maps: list[MapData | None] = [None] * n_slots
        self._cache: dict[Any, MapData] = {}
        self._force_grids = np.zeros((n_slots, 1, 1, 2))
        self._targets = np.zeros((n_slots, 1, 1, 2))
        self._goal_distance_grids = np.zeros((n_slots, 1, 1))
        # The flock's mean goal distance after the last step (the progress term's "before").
        self._flock_goal_distance = np.zeros(n_slots)
        self._grid_shape = np.ones((n_slots, 2), dtype=np.int64)
        self._cell: float | None = None
        self.sim_seed = np.zeros(n_slots, dtype=np.int64)
        # Per-step summaries (filled by _summarise).
        self.flock_center = np.zeros((n_slots, 2))
        self.flock_radius = np.zeros(n_slots)
        self.mean_velocity = np.zeros((n_slots, 2))
        self.shepherd_distance = np.zeros(n_slots)
        self.field_target = np.zeros((n_slots, 2))
        self._forces = np.zeros((n_slots, 2))
        act = params.action
        self._direction_step = 2.0 * math.pi / act.directions
        self._noise_std = math.radians(act.angle_noise_std_deg)
        self._noise_max = math.radians(act.angle_noise_max_deg)
        self._all_slots = np.arange(n_slots, dtype=np.int64)

    # -- maps -----------------------------------------------------------------------------

    def map_data(self, key: Any, scenario: Scenario, field_params: FieldParams) -> MapData:
        """The (cached when ``key`` is not None) map data of a drawn map."""
        if key is not None and key in self._cache:
            return self._cache[key]
        data = build_map_data(scenario, field_params, self.params.observation)
        if key is not None:
            self._cache[key] = data
        return data

    def _install_map(self, e: int, data: MapData) -> None:
        self.maps[e] = data
        if self.renderer is not None:
            self.renderer.set_map(e, data.layer)
        field = data.field
        if self._cell is None:
            self._cell = field.cell
        elif abs(field.cell - self._cell) > 1e-12:
            raise HerdflowError("all maps of a batch need fields on the same cell size")
        rows, cols = field.shape
        if rows > self._force_grids.shape[1] or cols > self._force_grids.shape[2]:
            shape = (self.n_slots, max(rows, self._force_grids.shape[1]), max(cols, self._force_grids.shape[2]), 2)
            for name in ("_force_grids", "_targets", "_goal_distance_grids"):
                old = getattr(self, name)
                new = np.zeros(shape[: old.ndim])
                new[:, : old.shape[1], : old.shape[2]] = old
                setattr(self, name, new)
        self._force_grids[e, :rows, :cols] = field.force_grid
        self._targets[e, :rows, :cols] = data.field_target
        self._goal_distance_grids[e, :rows, :cols] = data.goal_distance_m
        self._grid_shape[e] = (rows, cols)

    # -- reset ----------------------------------------------------------------------------

    def reset_slot(self, e: int, rng: np.random.Generator, options: Mapping[str, Any] | None = None) -> dict:
        """Start a new episode in slot ``e`` from ``rng``; returns its reset info.

        :param options: ``scenario`` (a Scenario or file: this episode's map), ``n_sheep``
            (this episode's sheep count), ``flock_advance_m`` (a curriculum's head start:
            the flock starts up to that many metres along the map's field toward the goal,
            the shepherd behind it; :func:`herdflow.env.maps.advance_start`),
            ``flock_back_m`` (the same path counted back from the goal's edge: the flock
            starts about that many metres from winning; not with ``flock_advance_m``) and
            ``max_steps`` (this episode's step limit, at most the env's own)
        """
        options = dict(options or {})
        check_keys(options, RESET_OPTIONS, "reset", "options", error=OptionsError)
        # The source draws even when the options replace its map, so the stream stays put.
        key, scenario = self.source.draw(rng)
        field_params = self.source.field_params(key)
        if "scenario" in options:
            scenario = load_scenario_spec(options["scenario"])
            key, field_params = ("option", scenario), self.option_field_params
        n = int(rng.integers(self.n_sheep[0], self.n_sheep[1] + 1))
        if "n_sheep" in options:
            n = int(options["n_sheep"])
            if n < 1:
                raise HerdflowError(f"reset options: n_sheep must be >= 1, got {n}")
        coefficients = self.params.coefficients
        if isinstance(self.randomize, bool):
            if self.randomize:
                coefficients = self.params.randomization.draw(coefficients, rng)
        else:  # a CoefficientDistribution: some coefficients uniform in their ranges, as the evaluation's
            coefficients = self.randomize.draw(1, rng)[0]
        seed = int(rng.integers(SIM_SEED_BOUND))
        data = self.map_data(key, scenario, field_params)
        advance, back = options.get("flock_advance_m"), options.get("flock_back_m")
        if advance is not None and back is not None:
            raise HerdflowError("reset options: flock_advance_m and flock_back_m exclude each other")
        for name, value in (("flock_advance_m", advance), ("flock_back_m", back)):
            if value is not None and (isinstance(value, bool) or not isinstance(value, (int, float)) or not value >= 0):
                raise HerdflowError(f"reset options: {name} must be a number >= 0, got {value!r}")
        if advance is not None or back is not None:
            wanted = advance if advance is not None else back
            scenario, advanced = advance_start(scenario, data.field, float(wanted), from_goal=back is not None)
        limit = options.get("max_steps")
        if limit is not None and (isinstance(limit, bool) or not isinstance(limit, (int, np.integer)) or limit < 1):
            raise HerdflowError(f"reset options: max_steps must be an integer >= 1, got {limit!r}")
        one = self.sim.reset(scenario, seeds=[seed], n_sheep=n, coefficients=coefficients, max_steps=self.max_steps)
        if limit is not None:  # a shorter episode than the env's own, never a longer one
            one.max_steps[0] = min(int(one.max_steps[0]), int(limit))
        self._copy_episode(e, one)
        self._install_map(e, data)
        self.sim_seed[e] = seed
        slots = np.array([e], dtype=np.int64)
        self._summarise()
        self._flock_goal_distance[e] = self._goal_distances()[e]
        self.stacker.fill(e, self._observe_slots(slots)[e])
        info = {
            "scenario": scenario.name,
            "n_sheep": n,
            "coefficients": dataclasses.asdict(coefficients),
            "sim_seed": seed,
            "max_steps": int(self.state.max_steps[e]),
        }
        if advance is not None or back is not None:
            info["flock_advance_m"] = advanced
        return info

    def _copy_episode(self, e: int, one: FlockState) -> None:
        """Copy a fresh one-episode state into row ``e`` (growing the padding if needed)."""
        state = self.state
        n = int(one.alive[0].sum())
        if n > state.alive.shape[1]:
            self._grow_sheep(n)
        edges = int(one.obstacles.count[0])
        if edges > state.obstacles.segments.shape[1]:
            self._grow_edges(edges)
        state.positions[e] = one.positions[0, 0]  # padding sits on the first sheep (as sim.reset does)
        state.positions[e, :n] = one.positions[0, :n]
        state.velocities[e] = 0.0
        state.velocities[e, :n] = one.velocities[0, :n]
        state.alive[e] = False
        state.alive[e, :n] = True
        state.shepherd_position[e] = one.shepherd_position[0]
        state.shepherd_velocity[e] = one.shepherd_velocity[0]
        state.step[e] = 0
        state.status[e] = RUNNING
        state.coefficients[e] = one.coefficients[0]
        obstacles = state.obstacles
        obstacles.segments[e] = 0.0
        obstacles.segments[e, :edges] = one.obstacles.segments[0, :edges]
        obstacles.polygon_of[e] = -1
        obstacles.polygon_of[e, :edges] = one.obstacles.polygon_of[0, :edges]
        obstacles.count[e] = edges
        state.world[e] = one.world[0]
        state.goal_center[e] = one.goal_center[0]
        state.goal_radius[e] = one.goal_radius[0]
        state.max_steps[e] = one.max_steps[0]
        state.noise_seed[e] = one.noise_seed[0]
        state.episode_seed[e] = one.episode_seed[0]
        state.scenarios[e] = one.scenarios[0]

    def _grow_sheep(self, n: int) -> None:
        state = self.state
        E, N = state.alive.shape
        for name in ("positions", "velocities"):
            old = getattr(state, name)
            new = np.zeros((E, n, 2))
            new[:, :N] = old
            new[:, N:] = old[:, :1]
            setattr(state, name, new)
        alive = np.zeros((E, n), dtype=bool)
        alive[:, :N] = state.alive
        state.alive = alive

    def _grow_edges(self, edges: int) -> None:
        old = self.state.obstacles
        E, S = old.polygon_of.shape
        segments = np.zeros((E, edges, 4))
        segments[:, :S] = old.segments
        polygon_of = np.full((E, edges), -1, dtype=np.int64)
        polygon_of[:, :S] = old.polygon_of
        self.state.obstacles = ObstacleArrays(segments, polygon_of, old.count.copy())

    # -- step -----------------------------------------------------------------------------

    def action_forces(self, actions: np.ndarray, rngs: list[np.random.Generator]) -> np.ndarray:
        """(E, 2) shepherd forces: each slot's direction plus its clipped Gaussian angle noise
        (one draw from each slot's generator)."""
        values = np.asarray(actions).reshape(-1).tolist()
        if len(values) != self.n_slots:
            raise HerdflowError(f"expected {self.n_slots} actions, got {len(values)}")
        directions = self.params.action.directions
        n_actions = self.params.action.n_actions
        for a in values:
            if isinstance(a, bool) or a != int(a) or not 0 <= a < n_actions:
                raise HerdflowError(f"action must be an integer in 0..{n_actions - 1}, got {a!r}")
        std, limit, step = self._noise_std, self._noise_max, self._direction_step
        force = self.params.action.force
        out = self._forces
        for e, (a, rng) in enumerate(zip(values, rngs)):
            # Drawn for the stop action too, so a slot's noise stream does not depend on its actions.
            noise = min(max(std * rng.standard_normal(), -limit), limit) if std > 0 else 0.0
            if a >= directions:  # the stop action: no force
                out[e, 0] = out[e, 1] = 0.0
                continue
            angle = int(a) * step + noise
            out[e, 0] = force * math.cos(angle)
            out[e, 1] = force * math.sin(angle)
        return out

    def step(self, actions: np.ndarray, rngs: list[np.random.Generator]) -> RewardOutcome:
        """One agent step of every slot (``frame_skip`` simulation steps), then frames and rewards."""
        forces = self.action_forces(actions, rngs)
        state = self.state
        act = self.params.action
        if act.waypoint_m is None:
            self.sim.step(state, shepherd_force=forces, n_steps=self.params.frame_skip)
        else:
            # The rules' actuator: a fixed waypoint per decision, the pull re-aimed every step.
            waypoints = act.waypoints(state.shepherd_position, forces)
            for _ in range(self.params.frame_skip):
                self.sim.step(state, shepherd_force=act.waypoint_pull(waypoints, state.shepherd_position), n_steps=1)
        self._summarise()
        projection, pushed = projection_terms(
            state.positions,
            state.alive,
            state.shepherd_position,
            self._force_grids,
            self._grid_shape,
            self._cell or 1.0,
            self.params.sim.fear_range,
        )
        before, after = self._flock_goal_distance, self._goal_distances()
        self._flock_goal_distance = after
        outcome = evaluate_reward(
            self.params.reward,
            projection,
            pushed,
            self.flock_radius,
            self.shepherd_distance,
            state.status == SUCCESS,
            state.status == TIMEOUT,
            progress_m=before - after,
        )
        self._push_frames()
        return outcome

    def _goal_distances(self) -> np.ndarray:
        """(E,) every slot's flock mean distance to its goal along free cells, metres."""
        state = self.state
        return flock_goal_distance(
            state.positions, state.alive, self._goal_distance_grids, self._grid_shape, self._cell or 1.0
        )

    def _push_frames(self) -> None:
        """Observe every slot from the current summaries and push the frames (or state rows) onto the stacks."""
        self.stacker.push(self._observe_slots(self._all_slots))

    def _observe_slots(self, slots: np.ndarray) -> np.ndarray:
        """(E, ...) fresh frames of ``slots`` (the renderer's buffer; other rows stale), or
        every slot's state row (cheap enough to compute for all)."""
        if self.renderer is not None:
            return self.renderer.render(self._frame_inputs(), slots)
        obs = self.params.observation
        return state_observation(
            self.state,
            self.flock_center,
            self.flock_radius,
            self.mean_velocity,
            self.field_target,
            obs.nearest_sheep,
            obs.obstacle_rays,
            obs.ray_range_m,
        )

    # -- a batch stepped elsewhere ----------------------------------------------------------

    def attach(self, state: FlockState, maps: list[MapData]) -> None:
        """Observe a batch that another loop steps (the learned shepherd's rollout,
        :mod:`herdflow.rl.shepherd`): adopt ``state`` (kept by reference, so every
        later :meth:`observe` sees its current values) and each slot's map, and fill every
        stack with the current frame, as :meth:`reset_slot` does after a reset.

        :param state: the batch, with exactly ``n_slots`` episodes
        :param maps: each episode's map data (from :meth:`map_data`), in episode order
        """
        if state.n_episodes != self.n_slots or len(maps) != self.n_slots:
            raise HerdflowError(
                f"attach: expected {self.n_slots} episodes and maps, got {state.n_episodes} and {len(maps)}"
            )
        self.state = state
        for e, data in enumerate(maps):
            self._install_map(e, data)
        frames = self.current_frames()
        for e in range(self.n_slots):
            self.stacker.fill(e, frames[e])

    def observe(self) -> np.ndarray:
        """After the attached state advanced one agent step: push its frames (as :meth:`step`
        does) and return every slot's stacked observation (E, depth, H, W)."""
        self._summarise()
        self._push_frames()
        return self.stacker.observations()

    def step_infos(self, outcome: RewardOutcome) -> list[dict]:
        """Fresh info dicts of every slot after :meth:`step` (one list conversion per field)."""
        success = outcome.success.tolist()
        terms = list(zip(*(getattr(outcome, name).tolist() for name in REWARD_TERMS)))
        radius = self.flock_radius.tolist()
        distance = self.shepherd_distance.tolist()
        steps = self.state.step.tolist()
        return [
            {
                "is_success": success[e],
                "termination": outcome.cause[e],
                "reward_terms": dict(zip(REWARD_TERMS, terms[e])),
                "flock_radius_m": radius[e],
                "shepherd_distance_m": distance[e],
                "sim_step": steps[e],
            }
            for e in range(self.n_slots)
        ]

    def current_frames(self) -> np.ndarray:
        """(E, H, W) fresh frames of the current state, not pushed onto the stacks (for
        callers that edited the state, e.g. tests and pictures); (E, size) rows with the
        state observation."""
        self._summarise()
        return self._observe_slots(self._all_slots).copy()

    # -- summaries ------------------------------------------------------------------------

    def _summarise(self) -> None:
        s = self.state
        _flock_summary(
            s.positions,
            s.velocities,
            s.alive,
            s.shepherd_position,
            self._targets,
            self._grid_shape,
            self._cell or 1.0,
            self.flock_center,
            self.flock_radius,
            self.mean_velocity,
            self.shepherd_distance,
            self.field_target,
        )

    def _frame_inputs(self) -> FrameInputs:
        s = self.state
        return FrameInputs(
            shepherd=s.shepherd_position,
            positions=s.positions,
            alive=s.alive,
            flock_center=self.flock_center,
            flock_radius=self.flock_radius,
            mean_velocity=self.mean_velocity,
            field_target=self.field_target,
            goal=s.goal_center,
            goal_radius=s.goal_radius,
        )
