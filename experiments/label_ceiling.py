"""A diagnostic of docs/learning.md: how far is a rule's label a function of the state?

    python experiments/label_ceiling.py TAG [--rule R] [--roadmap-nodes N] [--waypoint-m M] [--stop] ...

Two copies of the same rule, differing only in the seed of their roadmaps (the rules sample
a fresh probabilistic roadmap every episode, which no observation shows), label the same
states: the first copy plays the training env through the learner's discrete actions
(from seed 2 000 000, as the demonstrations), the second labels every state it reaches.
Their agreement bounds what any policy of the state alone can agree with either. With
``--rule-episodes`` > 0 the first copy then plays the held-out 0-gap maps (7 sheep,
alignment 13-17, 11 000 steps, failure limits off, from seed 9 000 000) through the same
actions, so a denser roadmap's cost to the rule is measured too.
"""

from __future__ import annotations

import copy

import numpy as np

from cloning_setup import DEMO_SEED, ENVS, experiment_params, held_out_wins, logger, parser_with_env_options
from herdflow.env.vec_env import HerdVecEnv
from herdflow.rl import demos as demo_io
from herdflow.training.settings import env_options, rule_shepherd


def main() -> None:
    parser = parser_with_env_options(__doc__.splitlines()[0])
    parser.add_argument("--decisions", type=int, default=1500, help="decisions of the 16 training episodes")
    parser.add_argument("--other-seed", type=int, default=1, help="shepherds.roadmap.seed of the second copy")
    parser.add_argument("--rule-episodes", type=int, default=16, help="held-out episodes of the rule (0: none)")
    args = parser.parse_args()
    log = logger(args.tag)
    params = experiment_params(args)
    momentum = args.labels == "predictive"
    other = copy.deepcopy(params)
    other["shepherds"]["roadmap"]["seed"] = args.other_seed

    venv = HerdVecEnv.from_options(ENVS, **env_options(params, args.field))
    venv.seed(DEMO_SEED)
    playing = demo_io.RuleLabels(venv, rule_shepherd(args.rule, params, args.params), momentum)
    labelling = rule_shepherd(args.rule, other, args.params)
    playing.reset()
    base = playing.base
    labelling.reset(base.state)
    agreement = []
    for _ in range(args.decisions):
        own = playing.labels.copy()
        agreement.append(float(np.mean(own == demo_io.rule_labels(labelling, base, momentum))))
        _, _, dones, _ = playing.step(own)
        if dones.any():  # new episodes, new maps: the second copy plans their roadmaps too
            labelling.reset(base.state)
    log(
        stage="agreement",
        rule=args.rule,
        roadmap_nodes=params["shepherds"]["roadmap"]["nodes"],
        agreement=round(float(np.mean(agreement)), 3),
    )

    if args.rule_episodes:
        rule = rule_shepherd(args.rule, params, args.params)
        planned_for: list = [None]

        def act(held_out: HerdVecEnv, _observations) -> np.ndarray:
            state = held_out.state
            if planned_for[0] is not state:
                rule.reset(state)
                planned_for[0] = state
            return demo_io.rule_labels(rule, held_out, momentum)

        log(stage="final", held_out=held_out_wins(params, args.field, args.rule_episodes, args.eval_steps, act))


if __name__ == "__main__":
    main()
