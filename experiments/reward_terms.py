"""A diagnostic of docs/learning.md: does the surrogate reward prefer the rule's herding?

    python experiments/reward_terms.py TAG [--model data/models/perturbed/seed-0/model.zip] [--decisions 2200]

Plays 16 training-distribution episodes (the train stage's maps, sheep counts, coefficient
draws and reward limits) with each policy and prints, per policy, the mean of every reward
term per decision, the mean discounted return from a state (γ of the params file, a Monte
Carlo estimate over every decision of the run, the tail of an unfinished episode cut) and how the
episodes ended. The policies: the complex rule (its labels at the paper's action), uniform
random actions, one fixed action, and a trained model (μ only) when given; and the metres
of progress toward the goal per decision that privileged_rl.py's ProgressReward counts. If the rule's
discounted return is no higher than the others', the learner has no reason to herd.
"""

from __future__ import annotations

import numpy as np

from cloning_setup import DEMO_SEED, ENVS, logger, parser_with_env_options
from herdflow.env.reward import REWARD_TERMS
from herdflow.env.vec_env import HerdVecEnv
from herdflow.loader import load_params
from herdflow.rl import demos as demo_io
from herdflow.training.settings import env_options, rule_shepherd
from privileged_rl import ProgressReward


def play(venv, act, decisions: int, gamma: float) -> dict:
    """Reward terms, discounted returns and endings of ``act(observations) -> actions`` on ``venv``."""
    observations = venv.reset()
    terms = {name: 0.0 for name in (*REWARD_TERMS, "progress_m")}
    rewards = np.zeros((decisions, venv.num_envs))
    dones = np.zeros((decisions, venv.num_envs), bool)
    endings: dict[str, int] = {}
    for t in range(decisions):
        observations, reward, done, infos = venv.step(act(observations))
        rewards[t], dones[t] = reward, done
        for e, info in enumerate(infos):
            for name in REWARD_TERMS:
                terms[name] += info["reward_terms"][name]
            # What ProgressReward added (scale 1: metres); not part of the discounted return.
            added = reward[e] - sum(info["reward_terms"].values())
            terms["progress_m"] += added
            rewards[t, e] -= added
            if done[e]:
                endings[info["termination"]] = endings.get(info["termination"], 0) + 1
    # Discounted return from every decision, counted backwards; an episode's end cuts it.
    returns = np.zeros_like(rewards)
    following = np.zeros(venv.num_envs)
    for t in range(decisions - 1, -1, -1):
        following = rewards[t] + gamma * following * ~dones[t]
        returns[t] = following
    count = decisions * venv.num_envs
    return {
        "per_decision": {name: round(float(value) / count, 4) for name, value in terms.items()},
        "mean_discounted_return": round(float(returns.mean()), 2),
        "endings": endings,
    }


def main() -> None:
    parser = parser_with_env_options(__doc__.splitlines()[0])
    parser.add_argument("--model", default=None, help="a trained model.zip to play too (μ only)")
    parser.add_argument("--decisions", type=int, default=2200, help="decisions per policy (x 16 episodes)")
    args = parser.parse_args()
    log = logger(args.tag)
    params = load_params(args.params)
    gamma = float(params["train"]["gamma"])
    n_actions = int(params["env"]["action"]["directions"])
    options = env_options(params, args.field)

    def fresh(rule=None):
        venv = HerdVecEnv.from_options(ENVS, **options)
        venv.seed(DEMO_SEED)
        if rule is not None:  # labels from the state before the progress wrapper
            venv = demo_io.RuleLabels(venv, rule, args.labels == "predictive")
        return ProgressReward(venv, 1.0)

    labelled = fresh(rule_shepherd(args.rule, params, args.params))
    log(policy=args.rule, **play(labelled, lambda _: labelled.venv.labels.copy(), args.decisions, gamma))
    rng = np.random.default_rng(0)
    log(policy="random", **play(fresh(), lambda _: rng.integers(0, n_actions, ENVS), args.decisions, gamma))
    log(policy="action 0", **play(fresh(), lambda _: np.zeros(ENVS, np.int64), args.decisions, gamma))
    if args.model is not None:
        from herdflow.rl.dqn import HerdDQN

        model = HerdDQN.load(args.model, device="cpu")
        for deterministic in (True, False):  # μ only (as judged), and with its exploration noise
            log(
                policy=args.model,
                deterministic=deterministic,
                **play(fresh(), lambda obs: model.predict(obs, deterministic=deterministic)[0], args.decisions, gamma),
            )


if __name__ == "__main__":
    main()
