"""What the two cloning experiments (action_scale.py, privileged_clone.py) share: their seeds,
their command-line options for the env, and the held-out evaluation.

The numbers in docs/learning.md were measured with ``--field
data/fields/three-layer-3gap/field.json`` (the train stage's field); without ``--field``
the params file's ``field.potential`` is used.
"""

from __future__ import annotations

import argparse
import itertools
import json
import time
from collections.abc import Callable

import numpy as np

from herdflow.env.vec_env import HerdVecEnv
from herdflow.loader import load_params
from herdflow.training.settings import env_options

# The rule's demonstrations, the DAgger episodes and the held-out maps never share a seed.
DEMO_SEED, DAGGER_SEED, HELD_OUT_SEED = 2_000_000, 3_000_000, 9_000_000
# Training episodes stepped together.
ENVS = 16
# The held-out episodes end only on success or at the step limit, as in the evaluate stage.
NO_LIMITS = {"radius_terminate_m": 1e9, "distance_terminate_m": 1e9, "radius_penalty_m": 1e9, "distance_penalty_m": 1e9}


def parser_with_env_options(description: str) -> argparse.ArgumentParser:
    """An argument parser with the tag and the env options both experiments take."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("tag")
    # The frames recipe: these probes study the learner on the paper's frames.
    parser.add_argument("--params", default="experiments/params/frames.yaml")
    parser.add_argument("--field", default=None, help="the field stage's field.json (default: field.potential)")
    parser.add_argument("--waypoint-m", type=float, default=None, help="env.action.waypoint_m (default: none)")
    parser.add_argument("--stop", action="store_true", help="env.action.stop")
    parser.add_argument(
        "--labels",
        choices=("predictive", "geometry"),
        default="predictive",
        help="the rule's action: predicted from its velocity, or from rest (positions only)",
    )
    parser.add_argument(
        "--rule", choices=("complex-rule", "simple-rule", "strombom"), default="complex-rule", help="the expert"
    )
    parser.add_argument(
        "--roadmap-nodes", type=int, default=None, help="the expert's shepherds.roadmap.nodes (default: the file's)"
    )
    parser.add_argument("--eval-steps", type=int, default=11000, help="simulation steps of a held-out episode")
    return parser


def experiment_params(args: argparse.Namespace) -> dict:
    """The params file with the experiment's action settings."""
    params = load_params(args.params)
    params["env"]["action"].update(waypoint_m=args.waypoint_m, stop=args.stop)
    if args.roadmap_nodes is not None:
        params["shepherds"]["roadmap"]["nodes"] = args.roadmap_nodes
    return params


def logger(tag: str) -> Callable[..., None]:
    """Prints one JSON line per call, with the tag and the seconds since this call."""
    started = time.perf_counter()

    def log(**fields) -> None:
        print(json.dumps({"tag": tag, "t": round(time.perf_counter() - started), **fields}), flush=True)

    return log


def held_out_wins(params: dict, field: str | None, episodes: int, steps: int, act: Callable) -> list[int]:
    """[wins, episodes] of ``act(venv, observations)`` on held-out perturbed 0-gap maps with 7
    sheep and alignment 13-17 (the perturbed cells' conditions), seeded from HELD_OUT_SEED."""
    options = env_options(params, field, steps)
    options.update(
        family_variants=[0], keep_gap_count=True, n_sheep=7, randomize_coefficients={"alignment": [13.0, 17.0]}
    )
    options["reward"] = NO_LIMITS
    venv = HerdVecEnv.from_options(episodes, **options)
    return episode_wins(venv, act, -(-steps // params["env"]["frame_skip"]) + 1)


def episode_wins(venv: HerdVecEnv, act: Callable, decisions: int | None = None) -> list[int]:
    """[wins, episodes] of ``act(venv, observations)`` over one episode per slot of ``venv``,
    seeded from HELD_OUT_SEED, each played to its end (at most ``decisions``; None: no cap)."""
    episodes = venv.num_envs
    venv.seed(HELD_OUT_SEED)
    observations = venv.reset()
    done, success = np.zeros(episodes, bool), np.zeros(episodes, bool)
    for _ in itertools.count() if decisions is None else range(decisions):
        if done.all():
            break
        observations, _, dones, infos = venv.step(act(venv, observations))
        for e in np.flatnonzero(dones & ~done):
            done[e], success[e] = True, bool(infos[e].get("is_success", False))
    return [int(success.sum()), episodes]
