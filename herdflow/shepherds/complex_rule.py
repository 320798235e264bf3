"""The complex roadmap rule (DESIGN §7, reference [26]): the simple rule plus

* **safe-zone approach** — the safe circle has radius R_f + ``safe_margin`` around the
  pushed group's centre C. The shepherd goes straight to its steering point P when it is
  nearer to P than to C (or when the straight line to P's side of the circle stays outside
  it); inside the safe zone on the wrong side it moves directly away from C; otherwise it
  travels along a collision-free tangent to the safe circle, round the side nearer to P
  (the other side when the way round is blocked by an obstacle or a wall; straight for P
  when both are, e.g. a flock pressed against a wall);
* **stop-turn steering** — when the flock is compact (R_f ≤ ``stop_turn_max_radius``) and
  its mean velocity is more than ``stop_turn_angle_deg`` off the desired direction
  (toward M1), the steering point becomes C + V̂·(R_f + ``safe_margin``), in front of the
  flock, to stop it, and the pull is ``stop_turn_force``.
"""

from __future__ import annotations

import numpy as np

from herdflow.shepherds.base import inside_world, unit
from herdflow.shepherds.flock import heading_error
from herdflow.shepherds.simple_rule import SimpleRule, SteeringPlan
from herdflow.shepherds.visibility import segments_blocked
from herdflow.sim import FlockSimulator, FlockState

DIRECT, ROADMAP, ESCAPE, TANGENT = 0, 1, 2, 3
# Points checked along each way round the safe circle (an arc is usable only if all are free).
ARC_SAMPLES = 12


def _wrap(angle: np.ndarray) -> np.ndarray:
    """Angles wrapped to (−π, π]."""
    return np.pi - np.mod(np.pi - angle, 2.0 * np.pi)


class ComplexRule(SimpleRule):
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
        stop_turn = (~plan.regrouping & (plan.radius <= rule.stop_turn_max_radius)
                     & (speed >= rule.min_heading_speed) & off_course)
        front = self.reachable(state, plan.centre + unit(velocity) * (plan.radius + rule.safe_margin)[:, None])
        plan.steer_point = np.where(stop_turn[:, None], front, plan.steer_point)
        plan.strength = np.where(stop_turn, rule.stop_turn_force, plan.strength)
        plan.stop_turn = stop_turn
        plan.target, plan.mode = self.approach(state, plan.steer_point, plan.centre,
                                               plan.radius + rule.safe_margin)
        return plan

    def approach(self, state: FlockState, goal_point: np.ndarray, centre: np.ndarray,
                 safe_radius: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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
        direct = (np.linalg.norm(goal_point - shepherd, axis=-1) < distance) | (outside & (np.abs(turn) <= visible_half))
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
            in_world = np.all((points >= rule.wall_margin) & (points <= state.world[:, None, :] - rule.wall_margin),
                              axis=(1, 2))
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
