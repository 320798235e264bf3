"""Every shepherd constant, typed (``params.yaml: shepherds``); defaults match the file.

Values from the paper or the authors' simulator (reference [26]) are marked so; the
rest are ours and are explained in ``params.yaml``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from herdflow.ranges import RangeChecked, at_least, between, non_negative, positive


@dataclass(frozen=True)
class PullParams(RangeChecked):
    """How a rule shepherd moves toward its target (``shepherds.pull``).

    The simulator adds the shepherd's own damping (−1·v), so the command is only the pull.

    :param force: pull strength: command = force · unit(target − p), newtons
    :param dead_zone: no force when the shepherd is this close to its target, m
    """

    force: float = positive(15.0)
    dead_zone: float = non_negative(0.5, "0: pull until on the target")


@dataclass(frozen=True)
class RoadmapParams(RangeChecked):
    """Roadmap construction constants (``shepherds.roadmap``).

    :param nodes: sampled nodes (split in thirds: uniform, medial axis, obstacle-based)
    :param neighbours: each node joins its k nearest visible neighbours
    :param node_clearance: nodes keep at least this distance from obstacles and walls, m
    :param edge_clearance: edges keep at least this distance from obstacles, m
    :param obstacle_offset: obstacle-based nodes lie up to this far beyond the clearance, m
    :param medial_cell: grid cell of the clearance map the medial axis is read from, m
    :param lookup_cell: grid cell of the per-cell visibility lookup, m
    :param max_attempts: rebuilds (with twice the nodes) when the goal is not reachable
    :param seed: base seed of the node sampling (mixed with the map, and with the
        episode's seed when ``per_episode``)
    :param per_episode: a fresh roadmap for every episode, drawn from its seed (as the
        authors' simulator samples a new PRM every run); else one roadmap per map
    """

    nodes: int = at_least(1, 80)
    neighbours: int = at_least(1, 5)
    node_clearance: float = non_negative(0.43)
    edge_clearance: float = non_negative(0.43)
    obstacle_offset: float = non_negative(1.5)
    medial_cell: float = positive(0.5)
    lookup_cell: float = positive(1.0)
    max_attempts: int = at_least(1, 4)
    seed: int = non_negative(0)
    per_episode: bool = True


@dataclass(frozen=True)
class SimpleRuleParams(RangeChecked):
    """The simple rule (``shepherds.simple_rule``); the complex rule shares these.

    :param milestone_distance: M1 is the first path node farther than this from the flock, m
    :param min_steer_radius: the steering point is at least this far behind the centre, m
    :param steer_offset: extra distance of the steering point beyond the enclosing radius, m
    :param link_distance: sheep within this distance that see each other are one group, m
    :param compact_factor: a sheep farther than ``compact_factor * sqrt(2 n)`` from the centre
        of its n-sheep group is split off, m
    :param waypoint_reached: roadmap waypoints nearer than this count as reached, m
    :param wall_clearance: steering points are clamped this far inside the walls, m
    """

    milestone_distance: float = non_negative(5.0)
    min_steer_radius: float = non_negative(2.0)
    steer_offset: float = non_negative(0.0, "0: the paper's rule")
    link_distance: float = positive(6.0)
    compact_factor: float = positive(2.58)
    waypoint_reached: float = positive(1.0)
    wall_clearance: float = non_negative(0.5)


@dataclass(frozen=True)
class ComplexRuleParams(RangeChecked):
    """The complex rule's additions (``shepherds.complex_rule``).

    :param milestone_distance: M1 is the first path node farther than this from the
        flock (the complex rule's own; the simple rule's is ``simple_rule``'s), m
    :param safe_margin: safe circle radius = flock radius + this, m
    :param tangent_lookahead: how far along the safe circle the tangent target leads, m
    :param stop_turn_max_radius: stop-turn only for flocks at most this wide, m
    :param stop_turn_angle_deg: stop-turn when the flock heads more than this off course
    :param stop_turn_force: pull strength while stop-turning, newtons
    :param min_heading_speed: below this mean speed the flock has no heading, m/s
    :param wall_margin: tangent targets nearer than this to a wall count as blocked, m
    """

    milestone_distance: float = non_negative(1.0)
    safe_margin: float = non_negative(2.5)
    tangent_lookahead: float = positive(1.0)
    stop_turn_max_radius: float = non_negative(6.0, "0: no stop-turn")
    stop_turn_angle_deg: float = between(0.0, 180.0, 45.0)
    stop_turn_force: float = non_negative(10.0)
    min_heading_speed: float = non_negative(0.5)
    wall_margin: float = non_negative(0.5)


@dataclass(frozen=True)
class StrombomParams(RangeChecked):
    """Strömbom et al. (2014) driving/collecting (``shepherds.strombom``).

    :param agent_distance: r_a, the sheep interaction distance the rule is scaled by, m
    :param collect_factor: collect when a sheep is farther than factor · r_a · N^(2/3)
    :param drive_factor: driving point at factor · r_a · √N behind the centre of mass
    :param collect_offset_factor: collecting point at factor · r_a behind the straggler
    :param stop_factor: no force within factor · r_a of any sheep (0 disables)
    """

    agent_distance: float = positive(1.0)
    collect_factor: float = non_negative(1.0)
    drive_factor: float = non_negative(1.0)
    collect_offset_factor: float = non_negative(1.0)
    stop_factor: float = non_negative(0.0, "0: off")


@dataclass(frozen=True)
class ShepherdsParams(RangeChecked):
    """All shepherd constants (``params.yaml: shepherds``), one sub-section per controller.

    :param control_interval: simulation steps each command is held (1 = act every step)
    :param pull: how rule shepherds move toward a target
    :param roadmap: the PRM of the roadmap rules
    :param simple_rule: constants of the simple rule (shared by the complex rule)
    :param complex_rule: the complex rule's extra constants
    :param strombom: constants of the Strömbom heuristic
    """

    control_interval: int = at_least(1, 1, "1: act every step")
    pull: PullParams = field(default_factory=PullParams)
    roadmap: RoadmapParams = field(default_factory=RoadmapParams)
    simple_rule: SimpleRuleParams = field(default_factory=SimpleRuleParams)
    complex_rule: ComplexRuleParams = field(default_factory=ComplexRuleParams)
    strombom: StrombomParams = field(default_factory=StrombomParams)
