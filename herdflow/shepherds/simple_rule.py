"""The simple roadmap rule of the authors' simulator (the paper's reference [26]).

Every step, for every episode at once (one compiled call,
:func:`herdflow.shepherds.planning.plan_batch`):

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

from herdflow.shepherds.base import ShepherdCommand
from herdflow.shepherds.flock import FlockGroups
from herdflow.shepherds.params import ShepherdsParams
from herdflow.shepherds.planning import (
    P_CENTRE,
    P_FORCE,
    P_GROUP,
    P_MILESTONE,
    P_MODE,
    P_RADIUS,
    P_REGROUPING,
    P_STEER,
    P_STOP_TURN,
    P_STRENGTH,
    P_TARGET,
    obstacle_boxes,
    pack_rule_params,
    plan_batch,
)
from herdflow.shepherds.roadmap import RoadmapBatch
from herdflow.sim import FlockState

# Points checked along each way round the complex rule's safe circle (an arc is usable
# only if all are free).
ARC_SAMPLES = 12
ARC_FRACTIONS = np.linspace(0.0, 1.0, ARC_SAMPLES)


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
    :param force: (E, 2) the pull on the shepherd: ``strength`` toward ``target``, none
        within the dead zone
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
    stop_turn: np.ndarray
    force: np.ndarray


class SimpleRule:
    """The simple roadmap rule.

    :param params: all shepherd constants (this rule reads ``pull``, ``roadmap``, ``simple_rule``)
    """

    name = "simple-rule"
    # The command is a function of the current state alone (no memory between steps).
    memoryless = True
    MODES = ("straight", "roadmap")
    # The complex rule's stop-turn steering and safe-zone approach (off: the simple rule).
    complex_rule = False

    def __init__(self, params: ShepherdsParams | None = None) -> None:
        self.params = params or ShepherdsParams()
        self.roadmaps: RoadmapBatch | None = None
        self._planned: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._last_plan: SteeringPlan | None = None
        self._cache: dict = {}
        self._packed: np.ndarray | None = None
        self._obstacles: tuple[np.ndarray, np.ndarray] | None = None

    def reset(self, state: FlockState, seed: int = 0) -> None:
        """Build (or reuse) the roadmaps of the batch.

        With ``roadmap.per_episode`` every episode samples its own roadmap from its seed
        (``state.episode_seed``), as the authors' simulator samples a new one every run;
        otherwise one roadmap per map. Either way an episode's roadmap does not depend on
        its batch, so any episode replays alone with the same result.
        """
        seeds = state.episode_seed if self.params.roadmap.per_episode else 0
        self.roadmaps = RoadmapBatch.for_scenarios(state.scenarios, self.params.roadmap, seeds, self._cache)
        self._packed = pack_rule_params(self.params, self.milestone_distance())
        self._obstacles = obstacle_boxes(state.obstacles.segments, state.obstacles.polygon_of, state.obstacles.count)

    def act(self, state: FlockState) -> ShepherdCommand:
        self._planned = self._plan_arrays(state)
        self._last_plan = None
        return ShepherdCommand(np.ascontiguousarray(self._planned[2][:, P_FORCE : P_FORCE + 2]))

    @property
    def last_plan(self) -> SteeringPlan | None:
        """The plan of the last :meth:`act` (None before the first)."""
        if self._last_plan is None and self._planned is not None:
            self._last_plan = _steering_plan(*self._planned)
        return self._last_plan

    def milestone_distance(self) -> float:
        """M1 is the first path node farther than this from the flock centre, m."""
        return self.params.simple_rule.milestone_distance

    def plan(self, state: FlockState) -> SteeringPlan:
        """This step's decision for every running episode of ``state`` (finished ones get
        an all-zero plan and no force)."""
        return _steering_plan(*self._plan_arrays(state))

    def _plan_arrays(self, state: FlockState) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self.roadmaps is None:
            self.reset(state)
        return plan_batch(
            state.positions,
            state.velocities,
            state.alive,
            state.shepherd_position,
            state.status,
            state.world,
            state.obstacles.segments,
            *self._obstacles,
            *self.roadmaps.kernel_arrays,
            self._packed,
            self.complex_rule,
            ARC_FRACTIONS,
        )


def _steering_plan(group_ints: np.ndarray, group_floats: np.ndarray, plan: np.ndarray) -> SteeringPlan:
    """The plan from :func:`~herdflow.shepherds.planning.plan_batch`'s three arrays."""
    N = (group_ints.shape[1] - 1) // 3
    G = 2 * N
    groups = FlockGroups(
        group_ints[:, :N],
        group_ints[:, N : N + G],
        group_floats[:, :, 0:2],
        group_floats[:, :, 2],
        group_floats[:, :, 3:5],
        group_ints[:, N + G],
    )
    return SteeringPlan(
        groups,
        plan[:, P_GROUP].astype(np.int64),
        plan[:, P_CENTRE : P_CENTRE + 2],
        plan[:, P_RADIUS],
        plan[:, P_MILESTONE : P_MILESTONE + 2],
        plan[:, P_STEER : P_STEER + 2],
        plan[:, P_REGROUPING] > 0.5,
        plan[:, P_TARGET : P_TARGET + 2],
        plan[:, P_STRENGTH],
        plan[:, P_MODE].astype(np.int64),
        plan[:, P_STOP_TURN] > 0.5,
        plan[:, P_FORCE : P_FORCE + 2],
    )
