"""The rule shepherds' planning as it was in numpy, kept as the reference the compiled
planning (:mod:`herdflow.shepherds.planning`) is tested against.

This is the numpy code of the simple and complex rules from before planning was compiled
(herdflow 2b77f89), changed only where it called kernels that are gone: the roadmap's
lookup grid is read whole (``Roadmap.sees``), sheep links and line-of-sight tests call the
one-pair kernel per episode. It is slow and for tests only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from herdflow.shepherds.base import ShepherdCommand, inside_world, pull_towards, unit
from herdflow.shepherds.flock import FlockGroups
from herdflow.shepherds.params import ShepherdsParams
from herdflow.shepherds.roadmap import RoadmapBatch
from herdflow.shepherds.visibility import segment_blocked, visibility_matrix
from herdflow.sim import FlockSimulator, FlockState

DIRECT, ROADMAP, ESCAPE, TANGENT = 0, 1, 2, 3
ARC_SAMPLES = 12


def segments_blocked(p, q, segments, count):
    """(E,) True where p→q (E, 2) crosses an obstacle edge of its episode."""
    return np.array(
        [segment_blocked(p[e, 0], p[e, 1], q[e, 0], q[e, 1], segments[e], count[e], 0.0) for e in range(len(p))]
    )


def sheep_links(pos, alive, link_distance, segs, count):
    """(E, N, N) True where two live sheep are within ``link_distance`` and see each other."""
    E, N = alive.shape
    out = np.zeros((E, N, N), dtype=bool)
    for e in range(E):
        seen = visibility_matrix(pos[e], pos[e], segs[e], count[e], 0.0)
        near = np.linalg.norm(pos[e][:, None] - pos[e][None], axis=-1) ** 2 <= link_distance**2
        both = alive[e][:, None] & alive[e][None, :]
        upper = np.triu(seen & near & both, 1)
        out[e] = upper | upper.T
        out[e][np.arange(N), np.arange(N)] = alive[e]
    return out


def _group_stats(labels: np.ndarray, positions: np.ndarray, velocities: np.ndarray, n_groups: int):
    member = labels[:, None, :] == np.arange(n_groups)[None, :, None]  # (E, G, N)
    size = member.sum(axis=2)
    weight = member / np.maximum(size, 1)[:, :, None]
    centre = np.einsum("egn,end->egd", weight, positions)
    velocity = np.einsum("egn,end->egd", weight, velocities)
    gap = np.linalg.norm(positions[:, None, :, :] - centre[:, :, None, :], axis=-1)
    radius = np.where(member, gap, 0.0).max(axis=2)
    return size, centre, radius, velocity


def find_groups(state: FlockState, link_distance: float, compact_factor: float) -> FlockGroups:
    """The groups of every episode of ``state`` (see the module docstring)."""
    E, N = state.alive.shape
    links = sheep_links(
        state.positions, state.alive, float(link_distance), state.obstacles.segments, state.obstacles.count
    )
    unassigned = 2 * N
    labels = np.where(state.alive, np.arange(N)[None, :], unassigned)
    for _round in range(N):
        spread = np.where(links, labels[:, None, :], unassigned).min(axis=2)
        spread = np.where(state.alive, np.minimum(spread, labels), unassigned)
        if np.array_equal(spread, labels):
            break
        labels = spread
    n_groups = 2 * N
    component_size, centre, _radius, _vel = _group_stats(labels, state.positions, state.velocities, n_groups)
    own = np.minimum(labels, n_groups - 1)
    own_centre = np.take_along_axis(centre, own[:, :, None], axis=1)
    compact_radius = compact_factor * np.sqrt(2.0 * np.take_along_axis(component_size, own, axis=1))
    stray = state.alive & (np.linalg.norm(state.positions - own_centre, axis=-1) > compact_radius)
    labels = np.where(stray, N + np.arange(N)[None, :], labels)
    size, centre, radius, velocity = _group_stats(labels, state.positions, state.velocities, n_groups)
    main = np.argmax(size, axis=1)
    return FlockGroups(np.where(state.alive, labels, -1), size, centre, radius, velocity, main)


def heading_error(velocity: np.ndarray, desired: np.ndarray) -> np.ndarray:
    """(E,) angle in radians between velocities (E, 2) and desired directions (E, 2)."""
    cosine = np.sum(unit(velocity) * unit(desired), axis=-1)
    return np.arccos(np.clip(cosine, -1.0, 1.0))


class NumpyRoadmapQueries:
    """The numpy queries over a :class:`RoadmapBatch`, its lookup grids read whole."""

    def __init__(self, batch: RoadmapBatch) -> None:
        U, M = batch.nodes.shape[:2]
        self.map_of, self.goal_nodes, self.nodes, self.distance = (
            batch.map_of,
            batch.goal_nodes,
            batch.nodes,
            batch.distance,
        )
        self.chains = batch.chains
        cells = max(r.sees.shape[0] for r in batch.roadmaps)
        self.sees = np.zeros((U, cells, M), dtype=bool)
        for u, r in enumerate(batch.roadmaps):
            self.sees[u, : r.sees.shape[0], : len(r.nodes)] = r.sees
        self.chain_positions = self.nodes[np.arange(U)[:, None, None], np.maximum(self.chains, 0)]
        shapes = np.array([r.shape for r in batch.roadmaps], dtype=np.int64)
        self._rows = shapes[self.map_of, 0]
        self._cols = shapes[self.map_of, 1]
        self._cell = np.array([r.cell for r in batch.roadmaps])[self.map_of]

    def _visible(self, points: np.ndarray) -> np.ndarray:
        """(E, M) which nodes each episode's point sees (looked up by its grid cell)."""
        col = np.clip((points[:, 0] / self._cell).astype(np.int64), 0, self._cols - 1)
        row = np.clip((points[:, 1] / self._cell).astype(np.int64), 0, self._rows - 1)
        return self.sees[self.map_of, row * self._cols + col]

    def entry_nodes(self, points: np.ndarray, targets: np.ndarray) -> np.ndarray:
        """(E,) the visible node minimising straight distance + roadmap distance to ``targets``.

        :param points: (E, 2) query points
        :param targets: (E,) target node index per episode
        """
        E = len(points)
        visible = self._visible(points)
        nodes = self.nodes[self.map_of]
        straight = np.linalg.norm(nodes - points[:, None, :], axis=-1)
        onward = self.distance[self.map_of[:, None], np.arange(nodes.shape[1])[None, :], targets[:, None]]
        cost = np.where(visible, straight + onward, np.inf)
        # Where nothing is visible (inside an obstacle, say) take the nearest node.
        fallback = np.where(np.isfinite(onward), straight, np.inf)
        cost = np.where(np.isfinite(cost).any(axis=1, keepdims=True), cost, fallback)
        return np.argmin(cost, axis=1).reshape(E)

    def goal_milestone(self, points: np.ndarray, min_distance: float) -> np.ndarray:
        """(E, 2) the first node of the goal path farther than ``min_distance`` from the point.

        The path is the point's entry node then the shortest roadmap path to the goal;
        where every node of it is nearer, the goal centre itself.
        """
        E = len(points)
        entry = self.entry_nodes(points, self.goal_nodes)
        chain = self.chains[self.map_of, entry]  # (E, L)
        positions = self.chain_positions[self.map_of, entry]  # (E, L, 2)
        far = (np.linalg.norm(positions - points[:, None, :], axis=-1) > min_distance) & (chain >= 0)
        first = np.argmax(far, axis=1)
        goal = self.nodes[self.map_of, self.goal_nodes]
        chosen = positions[np.arange(E), first]
        return np.where(far.any(axis=1)[:, None], chosen, goal)

    def waypoint(self, points: np.ndarray, targets: np.ndarray, reached: float) -> np.ndarray:
        """(E, 2) where to head from ``points`` to reach ``targets`` around obstacles.

        The next roadmap node on the cheapest route point → visible node → roadmap →
        node visible from the target → target, ignoring nodes already within ``reached``.
        Where no route exists the target itself.
        """
        E = len(points)
        nodes = self.nodes[self.map_of]  # (E, M, 2)
        from_point = self._visible(points)
        from_target = self._visible(targets)
        near = np.linalg.norm(nodes - points[:, None, :], axis=-1)
        first_leg = np.where(from_point & (near > reached), near, np.inf)
        last_leg = np.where(from_target, np.linalg.norm(nodes - targets[:, None, :], axis=-1), np.inf)
        best = best_first_node(first_leg, last_leg, self.distance, self.map_of)
        ok = best >= 0
        return np.where(ok[:, None], nodes[np.arange(E), np.maximum(best, 0)], targets)


def best_first_node(first_leg, last_leg, distance, map_of):
    """(E,) the node n minimising first_leg[n] + distance[n, m] + last_leg[m] (−1: no route)."""
    finish = np.min(distance[map_of] + last_leg[:, None, :], axis=2)
    total = first_leg + finish
    best = np.argmin(total, axis=1)
    return np.where(np.isfinite(total[np.arange(len(total)), best]), best, -1)


@dataclass
class SteeringPlan:
    """One step's decision for every episode (kept for tests and recordings).

    :param groups: the flock's groups
    :param group: (E,) the group being pushed
    :param centre: (E, 2) its centre C
    :param radius: (E,) its enclosing radius
    :param milestone: (E, 2) where it should go next (M1)
    :param steer_point: (E, 2) where the shepherd wants to be (P)
    :param regrouping: (E,) True where a straggler group is pushed toward the biggest
    :param target: (E, 2) where the shepherd heads this step
    :param strength: (E,) the pull strength this step, newtons
    :param mode: (E,) how the shepherd heads for its target (names in the controller's ``MODES``)
    :param stop_turn: (E,) True where the complex rule's stop-turn steering is active
    """

    groups: FlockGroups
    group: np.ndarray
    centre: np.ndarray
    radius: np.ndarray
    milestone: np.ndarray
    steer_point: np.ndarray
    regrouping: np.ndarray
    target: np.ndarray
    strength: np.ndarray
    mode: np.ndarray
    stop_turn: np.ndarray | None = None


class NumpySimpleRule:
    """The simple roadmap rule.

    :param params: all shepherd constants (this rule reads ``pull``, ``roadmap``, ``simple_rule``)
    """

    name = "simple-rule"
    # The command is a function of the current state alone (no memory between steps).
    memoryless = True
    MODES = ("straight", "roadmap")

    def __init__(self, params: ShepherdsParams | None = None) -> None:
        self.params = params or ShepherdsParams()
        self.roadmaps: NumpyRoadmapQueries | None = None
        self.last_plan: SteeringPlan | None = None
        self._cache: dict = {}

    def reset(self, state: FlockState, seed: int = 0) -> None:
        """Build (or reuse) the roadmaps of the batch.

        With ``roadmap.per_episode`` every episode samples its own roadmap from its seed
        (``state.episode_seed``), as the authors' simulator samples a new one every run;
        otherwise one roadmap per map. Either way an episode's roadmap does not depend on
        its batch, so any episode replays alone with the same result.
        """
        seeds = state.episode_seed if self.params.roadmap.per_episode else 0
        self.roadmaps = NumpyRoadmapQueries(
            RoadmapBatch.for_scenarios(state.scenarios, self.params.roadmap, seeds, self._cache)
        )

    def act(self, state: FlockState) -> ShepherdCommand:
        plan = self.plan(state)
        self.last_plan = plan
        force = pull_towards(state.shepherd_position, plan.target, plan.strength, self.params.pull.dead_zone)
        return ShepherdCommand(force)

    # --- the steps shared with the complex rule
    def choose_group(self, state: FlockState) -> SteeringPlan:
        """Steps 1–3: which group, where it should go, the steering point behind it."""
        if self.roadmaps is None:
            self.reset(state)
        rule = self.params.simple_rule
        groups = find_groups(state, rule.link_distance, rule.compact_factor)
        E = state.n_episodes
        shepherd = state.shepherd_position
        regrouping = groups.count > 1
        # Nearest straggler group to the shepherd (the biggest group excluded).
        gap = np.linalg.norm(groups.centre - shepherd[:, None, :], axis=-1)
        gap = np.where(groups.size > 0, gap, np.inf)
        gap[np.arange(E), groups.main] = np.inf
        straggler = np.argmin(gap, axis=1)
        group = np.where(regrouping, straggler, groups.main)
        centre = groups.pick(groups.centre, group)
        radius = groups.pick(groups.radius, group)
        main_centre = groups.pick(groups.centre, groups.main)
        to_goal = self.roadmaps.goal_milestone(centre, self.milestone_distance())
        to_main = self.roadmaps.waypoint(centre, main_centre, rule.waypoint_reached)
        milestone = np.where(regrouping[:, None], to_main, to_goal)
        reach = np.maximum(radius + rule.steer_offset, rule.min_steer_radius)
        steer_point = self.reachable(state, centre + reach[:, None] * unit(centre - milestone))
        return SteeringPlan(
            groups,
            group,
            centre,
            radius,
            milestone,
            steer_point,
            regrouping,
            target=steer_point.copy(),
            strength=np.full(E, self.params.pull.force),
            mode=np.zeros(E, dtype=np.int64),
            stop_turn=np.zeros(E, dtype=bool),
        )

    def milestone_distance(self) -> float:
        """M1 is the first path node farther than this from the flock centre, m."""
        return self.params.simple_rule.milestone_distance

    def reachable(self, state: FlockState, points: np.ndarray) -> np.ndarray:
        """Points (E, 2) clamped into the world, ``wall_clearance`` from the walls.

        A flock against a wall puts its steering point beyond it; the nearest point the
        shepherd can stand on still pushes the flock off the wall.
        """
        margin = self.params.simple_rule.wall_clearance
        return np.clip(points, margin, state.world - margin)

    def route(self, state: FlockState, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Where to head for ``target``: straight, or the roadmap waypoint where blocked.

        :returns: the heading point (E, 2) and whether the roadmap was used (E,)
        """
        blocked = segments_blocked(state.shepherd_position, target, state.obstacles.segments, state.obstacles.count)
        if not blocked.any():
            return target, blocked
        waypoint = self.roadmaps.waypoint(state.shepherd_position, target, self.params.simple_rule.waypoint_reached)
        return np.where(blocked[:, None], waypoint, target), blocked

    def plan(self, state: FlockState) -> SteeringPlan:
        plan = self.choose_group(state)
        plan.target, via_roadmap = self.route(state, plan.steer_point)
        plan.mode = via_roadmap.astype(np.int64)
        return plan


def _wrap(angle: np.ndarray) -> np.ndarray:
    """Angles wrapped to (−π, π]."""
    return np.pi - np.mod(np.pi - angle, 2.0 * np.pi)


class NumpyComplexRule(NumpySimpleRule):
    """Simple rule + safe-zone approach + stop-turn steering.

    :param params: all shepherd constants (reads ``pull``, ``roadmap``, ``simple_rule``,
        ``complex_rule``)
    """

    name = "complex-rule"
    MODES = ("direct", "roadmap", "escape", "tangent")

    def milestone_distance(self) -> float:
        """The complex rule's own, nearer milestone (its stop-turn keeps the flock on it)."""
        return self.params.complex_rule.milestone_distance

    def plan(self, state: FlockState) -> SteeringPlan:
        plan = self.choose_group(state)
        rule = self.params.complex_rule
        # Stop-turn: a compact flock heading well off course is headed off from the front.
        velocity = plan.groups.pick(plan.groups.velocity, plan.group)
        speed = np.linalg.norm(velocity, axis=-1)
        off_course = heading_error(velocity, plan.milestone - plan.centre) > np.deg2rad(rule.stop_turn_angle_deg)
        stop_turn = (
            ~plan.regrouping
            & (plan.radius <= rule.stop_turn_max_radius)
            & (speed >= rule.min_heading_speed)
            & off_course
        )
        front = self.reachable(state, plan.centre + unit(velocity) * (plan.radius + rule.safe_margin)[:, None])
        plan.steer_point = np.where(stop_turn[:, None], front, plan.steer_point)
        plan.strength = np.where(stop_turn, rule.stop_turn_force, plan.strength)
        plan.stop_turn = stop_turn
        plan.target, plan.mode = self.approach(state, plan.steer_point, plan.centre, plan.radius + rule.safe_margin)
        return plan

    def approach(
        self, state: FlockState, goal_point: np.ndarray, centre: np.ndarray, safe_radius: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Where to head for ``goal_point`` without crossing the safe circle (centre, radius).

        :returns: the heading point (E, 2) and the mode (E,) (DIRECT, ROADMAP, ESCAPE, TANGENT)
        """
        rule = self.params.complex_rule
        shepherd = state.shepherd_position
        rel = shepherd - centre
        distance = np.linalg.norm(rel, axis=-1)
        own_angle = np.arctan2(rel[:, 1], rel[:, 0])
        goal_rel = goal_point - centre
        goal_angle = np.arctan2(goal_rel[:, 1], goal_rel[:, 0])
        turn = _wrap(goal_angle - own_angle)
        outside = distance >= safe_radius
        # Half-angle (seen from C) of the part of the circle the shepherd sees directly.
        visible_half = np.arccos(np.clip(safe_radius / np.maximum(distance, 1e-9), -1.0, 1.0))
        direct = (np.linalg.norm(goal_point - shepherd, axis=-1) < distance) | (
            outside & (np.abs(turn) <= visible_half)
        )
        escape = ~outside & ~direct

        # Escape: straight away from C (toward P's side if the shepherd sits on C).
        away = unit(rel)
        away = np.where(distance[:, None] > 1e-9, away, unit(goal_rel))
        escape_point = shepherd + away * (safe_radius - distance + rule.tangent_lookahead)[:, None]

        # Tangent: the tangent point, led on along the circle, on the nearer side first.
        lead = visible_half + rule.tangent_lookahead / np.maximum(safe_radius, 1e-9)
        side = np.where(turn >= 0.0, 1.0, -1.0)
        step = np.minimum(lead, np.abs(turn))

        def on_circle(angle: np.ndarray) -> np.ndarray:
            return centre + safe_radius[:, None] * np.stack([np.cos(angle), np.sin(angle)], axis=-1)

        near_side = on_circle(own_angle + side * step)
        far_side = on_circle(own_angle - side * lead)
        segs, count = state.obstacles.segments, state.obstacles.count

        def arc_free(direction: np.ndarray, arc: np.ndarray) -> np.ndarray:
            """Whether the safe circle is free (world, obstacles) from here round to P's side."""
            fractions = np.linspace(0.0, 1.0, ARC_SAMPLES)[None, :]
            angles = own_angle[:, None] + direction[:, None] * arc[:, None] * fractions
            points = centre[:, None, :] + safe_radius[:, None, None] * np.stack([np.cos(angles), np.sin(angles)], -1)
            in_world = np.all(
                (points >= rule.wall_margin) & (points <= state.world[:, None, :] - rule.wall_margin), axis=(1, 2)
            )
            return in_world & ~FlockSimulator.inside_obstacles(state, points).any(axis=1)

        def usable(point: np.ndarray) -> np.ndarray:
            return ~segments_blocked(shepherd, point, segs, count) & inside_world(point, state.world, rule.wall_margin)

        near_ok = usable(near_side) & arc_free(side, np.abs(turn))
        far_ok = usable(far_side) & arc_free(-side, 2.0 * np.pi - np.abs(turn))
        tangent_point = np.where(near_ok[:, None], near_side, far_side)
        tangent_ok = near_ok | far_ok

        routed, via_roadmap = self.route(state, goal_point)
        target = np.where(direct[:, None], routed, tangent_point)
        target = np.where(escape[:, None], escape_point, target)
        mode = np.where(direct, np.where(via_roadmap, ROADMAP, DIRECT), np.where(escape, ESCAPE, TANGENT))
        # No collision-free tangent either way (a flock pressed against a wall or a fence
        # leaves no room to pass): head for the steering point as the simple rule would.
        stuck = ~direct & ~escape & ~tangent_ok
        target = np.where(stuck[:, None], routed, target)
        mode = np.where(stuck, np.where(via_roadmap, ROADMAP, DIRECT), mode)
        return target, mode
