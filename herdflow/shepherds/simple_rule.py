"""The simple roadmap rule of the authors' simulator (DESIGN §7, reference [26]).

Every step, for every episode at once:

1. group the sheep (:func:`~herdflow.shepherds.flock.find_groups`);
2. one group: push it along the roadmap — milestone M1 is the first node of its goal path
   more than ``milestone_distance`` from its centre C; several groups (regrouping): push
   the group nearest the shepherd toward the biggest one (M1 = the roadmap waypoint from
   that group toward the biggest);
3. steering point P = C + R · unit(C − M1), R = max(enclosing radius + offset, minimum),
   clamped into the world (a flock against a wall would put it beyond the wall);
4. head for P in a straight line, or along roadmap waypoints where that line crosses an
   obstacle, with force ``pull · unit(target − p)`` (none within the dead zone).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from herdflow.shepherds.base import ShepherdCommand, pull_towards, unit
from herdflow.shepherds.flock import FlockGroups, find_groups
from herdflow.shepherds.params import ShepherdsParams
from herdflow.shepherds.roadmap import RoadmapBatch
from herdflow.shepherds.visibility import segments_blocked
from herdflow.sim import FlockState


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


class SimpleRule:
    """The simple roadmap rule.

    :param params: all shepherd constants (this rule reads ``pull``, ``roadmap``, ``simple_rule``)
    """

    name = "simple-rule"
    # The command is a function of the current state alone (no memory between steps).
    memoryless = True
    MODES = ("straight", "roadmap")

    def __init__(self, params: ShepherdsParams | None = None) -> None:
        self.params = params or ShepherdsParams()
        self.roadmaps: RoadmapBatch | None = None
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
        self.roadmaps = RoadmapBatch.for_scenarios(state.scenarios, self.params.roadmap, seeds, self._cache)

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
        return SteeringPlan(groups, group, centre, radius, milestone, steer_point, regrouping,
                            target=steer_point.copy(), strength=np.full(E, self.params.pull.force),
                            mode=np.zeros(E, dtype=np.int64), stop_turn=np.zeros(E, dtype=bool))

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
        blocked = segments_blocked(state.shepherd_position, target, state.obstacles.segments,
                                   state.obstacles.count)
        if not blocked.any():
            return target, blocked
        waypoint = self.roadmaps.waypoint(state.shepherd_position, target, self.params.simple_rule.waypoint_reached)
        return np.where(blocked[:, None], waypoint, target), blocked

    def plan(self, state: FlockState) -> SteeringPlan:
        plan = self.choose_group(state)
        plan.target, via_roadmap = self.route(state, plan.steer_point)
        plan.mode = via_roadmap.astype(np.int64)
        return plan
