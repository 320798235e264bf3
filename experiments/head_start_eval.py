"""A probe of docs/learning.md: can a trained model finish the last part of the way to the goal?

    python experiments/head_start_eval.py MODEL --advance 95 80 40 [--field FIELD] ...
    python experiments/head_start_eval.py --rule complex-rule --advance 95 80 40 ...
    python experiments/head_start_eval.py MODEL --from-goal --advance 0 10 30 ...

Every episode starts with the curriculum's head start (the env's ``flock_advance_m`` reset
option): the flock that many metres along the map's field toward the goal, the shepherd
behind it; with ``--from-goal`` (the ``flock_back_m`` option) the metres count back from
the goal's edge instead, so that every map starts equally far from winning. The episodes
are the training distribution (``env_options`` of the train stage: perturbed three-layer
maps, 5-6 sheep, randomised coefficients) on seeds the training never uses. The model acts
noise-free (μ only); with ``--rule`` a rule shepherd plays instead, through the learner's
actions (its demonstrations' labels, :func:`herdflow.rl.demos.rule_labels`).
One JSON line per head start: successes, how the episodes ended, the mean return, and the
mean simulation steps of the successful episodes.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter

import numpy as np
import torch as th

from herdflow.env.vec_env import HerdVecEnv
from herdflow.loader import load_params
from herdflow.rl.demos import rule_labels
from herdflow.rl.dqn import HerdDQN
from herdflow.training.settings import HELD_OUT_SEED_OFFSET, env_options, rule_shepherd

# Apart from the train stage's held-out evaluation seeds (HELD_OUT_SEED_OFFSET + k).
SEED_OFFSET = 777


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model", nargs="?", help="a HerdDQN model.zip")
    parser.add_argument("--rule", default=None, help="a rule (complex-rule, ...) plays instead of a model")
    parser.add_argument("--advance", type=float, nargs="+", required=True, help="head starts, metres")
    parser.add_argument("--from-goal", action="store_true", help="count the metres back from the goal's edge")
    parser.add_argument("--field", default=None, help="field.json of the three-layer map (default: params')")
    # The frames recipe: these probes study the learner on the paper's frames.
    parser.add_argument("--params", default="experiments/params/frames.yaml")
    parser.add_argument("--episodes", type=int, default=16, help="episodes per head start, stepped together")
    parser.add_argument("--decisions", type=int, default=2200, help="decisions per episode at most")
    parser.add_argument("--seed", type=int, default=HELD_OUT_SEED_OFFSET + SEED_OFFSET)
    parser.add_argument("--torch-threads", type=int, default=1)
    args = parser.parse_args()
    th.set_num_threads(args.torch_threads)
    if (args.model is None) == (args.rule is None):
        parser.error("give a model or --rule")
    params = load_params(args.params)
    model = HerdDQN.load(args.model, device="cpu") if args.model else None
    rule = rule_shepherd(args.rule, params, args.params) if args.rule else None
    for advance in args.advance:
        env = HerdVecEnv.from_options(args.episodes, **env_options(params, args.field))
        option = "flock_back_m" if args.from_goal else "flock_advance_m"
        env.reset_options = lambda slot, metres=advance, option=option: {option: metres}
        env.seed(args.seed)
        observations = env.reset()
        if rule is not None:
            rule.reset(env.state)
        done = np.zeros(args.episodes, dtype=bool)
        ends: list[str] = ["running"] * args.episodes
        returns = np.zeros(args.episodes)
        steps = np.zeros(args.episodes, dtype=np.int64)
        for _ in range(args.decisions):
            if model is not None:
                actions, _ = model.predict(observations, deterministic=True)
            else:
                actions = rule_labels(rule, env)
            observations, rewards, dones, infos = env.step(actions)
            returns += np.where(done, 0.0, rewards)
            for e in np.flatnonzero(dones & ~done):
                ends[e] = infos[e].get("termination", "done")
                steps[e] = infos[e].get("sim_step", 0)
            done |= dones
            if done.all():
                break
        counts = Counter(ends)
        print(
            json.dumps(
                {
                    "shepherd": args.rule or "model",
                    "advance_m": advance,
                    "episodes": args.episodes,
                    "successes": counts.get("success", 0),
                    "ends": dict(sorted(counts.items())),
                    "mean_return": round(float(returns.mean()), 1),
                    "mean_success_steps": (
                        round(float(steps[won].mean())) if (won := np.array(ends) == "success").any() else None
                    ),
                }
            ),
            flush=True,
        )


if __name__ == "__main__":
    main()
