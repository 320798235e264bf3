"""The complex roadmap rule (the paper's reference [26]): the simple rule plus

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

from herdflow.shepherds.planning import DIRECT, ESCAPE, ROADMAP, TANGENT
from herdflow.shepherds.simple_rule import SimpleRule

__all__ = ["ComplexRule", "DIRECT", "ROADMAP", "ESCAPE", "TANGENT"]


class ComplexRule(SimpleRule):
    """Simple rule + safe-zone approach + stop-turn steering.

    :param params: all shepherd constants (reads ``pull``, ``roadmap``, ``simple_rule``,
        ``complex_rule``)
    """

    name = "complex-rule"
    MODES = ("direct", "roadmap", "escape", "tangent")
    complex_rule = True

    def milestone_distance(self) -> float:
        """The complex rule's own, nearer milestone (its stop-turn keeps the flock on it)."""
        return self.params.complex_rule.milestone_distance
