"""A probe of docs/learning.md: would an action relative to the flock be enough to herd?

    python experiments/flock_side_probe.py TAG --mode {rule,field,exact} [--sides K] ...

herdflow has no such action; this probe builds one for itself by swapping the env's waypoint
(``ActionParams.waypoints``, with ``env.action.waypoint_m`` on) for a point relative to the
flock: action k pulls the shepherd toward the point max(flock radius, ``--min-radius``)
from the flock centre in direction k (the simple rule's steering distance), re-aimed every
simulation step as the waypoint action is; the stop action holds the shepherd. A fixed
policy then chooses k on the held-out 0-gap maps (7 sheep, alignment 13-17, 11 000 steps,
failure limits off, from seed 9 000 000):

- ``rule``: the side nearest the simple rule's steering point (its plan, quantised to K sides);
- ``field``: the side opposite the field line (the flock pushed toward the field's target);
- ``exact``: the simple rule's steering point itself, unquantised (the ceiling of the idea:
  the shepherd goes straight there, without the rule's roadmap detours).
"""

from __future__ import annotations

import math

import numpy as np

from cloning_setup import experiment_params, held_out_wins, logger, parser_with_env_options
from herdflow.env.config import ActionParams
from herdflow.training.settings import rule_shepherd


def main() -> None:
    parser = parser_with_env_options(__doc__.splitlines()[0])
    parser.add_argument("--mode", choices=("rule", "field", "exact"), required=True)
    parser.add_argument("--sides", type=int, default=8, help="directions around the flock")
    parser.add_argument("--min-radius", type=float, default=2.0, help="smallest distance from the flock centre, m")
    parser.add_argument("--episodes", type=int, default=16)
    args = parser.parse_args()
    log = logger(args.tag)
    params = experiment_params(args)
    params["env"]["action"].update(waypoint_m=3.0, stop=True, directions=args.sides)
    angles = np.arange(args.sides) * (2 * math.pi / args.sides)
    sides = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    rule = rule_shepherd("simple-rule", params, args.params)
    current: dict = {}

    def flock_waypoints(self: ActionParams, positions: np.ndarray, forces: np.ndarray) -> np.ndarray:
        # Called by the env at each decision with the actions' (noisy) forces; the stop action has none.
        if args.mode == "exact":
            return current["steer"]
        batch = current["venv"].batch
        reach = np.maximum(batch.flock_radius, args.min_radius)[:, None]
        length = np.linalg.norm(forces, axis=-1, keepdims=True)
        points = batch.flock_center + reach * forces / np.maximum(length, 1e-12)
        return np.where(length > 0, points, positions)

    ActionParams.waypoints = flock_waypoints  # this process only: the probe's action

    def act(venv, _observations) -> np.ndarray:
        current["venv"] = venv
        batch, state = venv.batch, venv.state
        if current.get("state") is not state:
            rule.reset(state)
            current["state"] = state
        if args.mode == "field":
            away = batch.flock_center - batch.field_target
        else:
            plan = rule.plan(state)
            current["steer"] = plan.steer_point.copy()
            away = plan.steer_point - batch.flock_center
        return np.argmax(away @ sides.T, axis=1)

    log(
        stage="final",
        mode=args.mode,
        sides=args.sides,
        held_out=held_out_wins(params, args.field, args.episodes, args.eval_steps, act),
    )


if __name__ == "__main__":
    main()
