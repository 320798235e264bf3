"""A diagnostic of docs/learning.md: clone the complex rule with an MLP on privileged low-dimensional
state instead of HerdDQN's images, with DAgger rounds, and count held-out wins.

    python experiments/privileged_clone.py TAG [--waypoint-m M] [--stop] [--labels geometry] ...

The MLP sees what a frame only shows in part: the flock centre, radius and mean velocity,
the field direction at the flock centre, the goal, the shepherd's velocity and the nearest
sheep, all relative to the shepherd. If even this policy cannot clone the rule in closed
loop, the images and the network are not the only reason the learner does not herd.
Seeds as in action_scale.py: the rule's own play from 2 000 000, the held-out 0-gap maps
(7 sheep, alignment 13-17, 11 000 steps, failure limits off) from 9 000 000.
"""

from __future__ import annotations

import numpy as np
import torch as th
from torch import nn
from torch.nn import functional as F

from cloning_setup import DEMO_SEED, ENVS, experiment_params, held_out_wins, logger, parser_with_env_options
from herdflow.env.state import state_observation, state_size
from herdflow.env.vec_env import HerdVecEnv
from herdflow.rl import demos as demo_io
from herdflow.training.settings import env_options, rule_shepherd

NEAREST_SHEEP = 8
FEATURES = state_size(NEAREST_SHEEP, 0)
# With --obstacle-rays: how far the rays from the shepherd look for obstacles and walls, m.
RAY_RANGE_M = 10.0


def features(venv: HerdVecEnv, rays: int = 0) -> np.ndarray:
    """(E, FEATURES + rays) the privileged state of every episode, relative to its shepherd: the
    env's own state observation (herdflow.env.state), whatever the env's observation kind."""
    batch = venv.batch
    return state_observation(
        batch.state,
        batch.flock_center,
        batch.flock_radius,
        batch.mean_velocity,
        batch.field_target,
        NEAREST_SHEEP,
        rays,
        RAY_RANGE_M,
    )


def main() -> None:
    parser = parser_with_env_options(__doc__.splitlines()[0])
    parser.add_argument("--rule-decisions", type=int, default=3000, help="decisions of the rule's own play (x 16)")
    parser.add_argument("--rounds", type=int, default=6, help="DAgger rounds")
    parser.add_argument("--round-decisions", type=int, default=600)
    parser.add_argument("--steps", type=int, default=2000, help="gradient steps (batch 256) after each collection")
    parser.add_argument("--seed", type=int, default=0, help="the MLP's initialisation and minibatches")
    parser.add_argument("--obstacle-rays", type=int, default=0, help="add obstacle distances along this many rays")
    args = parser.parse_args()
    th.manual_seed(args.seed)
    th.set_num_threads(1)
    log = logger(args.tag)
    params = experiment_params(args)
    options = env_options(params, args.field)
    n_actions = params["env"]["action"]["directions"] + int(args.stop)
    net = nn.Sequential(
        nn.Linear(FEATURES + args.obstacle_rays, 256),
        nn.ReLU(),
        nn.Linear(256, 256),
        nn.ReLU(),
        nn.Linear(256, n_actions),
    )
    optimizer = th.optim.Adam(net.parameters(), 1e-3)
    rng = np.random.default_rng(args.seed)
    xs: list[np.ndarray] = []
    ys: list[np.ndarray] = []

    def policy(x: np.ndarray) -> np.ndarray:
        with th.no_grad():
            return net(th.as_tensor(x)).argmax(1).numpy()

    def fit() -> float:
        x, y = np.concatenate(xs), np.concatenate(ys)
        losses = []
        for _ in range(args.steps):
            index = rng.integers(0, len(y), 256)
            loss = F.cross_entropy(net(th.as_tensor(x[index])), th.as_tensor(y[index]))
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            losses.append(loss.item())
        return round(float(np.mean(losses[-200:])), 3)

    venv = HerdVecEnv.from_options(ENVS, **options)
    venv.seed(DEMO_SEED)
    labelled = demo_io.RuleLabels(venv, rule_shepherd(args.rule, params, args.params), args.labels == "predictive")
    labelled.reset()

    def play(decisions: int, beta: float) -> dict:
        agree, seen, taken, chosen, distance = 0.0, [], [], [], []
        for _ in range(decisions):
            x = features(venv, args.obstacle_rays)
            action, label = policy(x), labelled.labels.copy()
            seen.append(x)
            taken.append(label)
            chosen.append(action)
            distance.append(10 * x[:, 11])
            agree += float(np.mean(action == label))
            labelled.step(np.where(rng.random(ENVS) < beta, label, action))
        xs.append(np.concatenate(seen))
        ys.append(np.concatenate(taken))

        def shares(actions: list[np.ndarray]) -> list[float]:
            return (np.bincount(np.concatenate(actions), minlength=n_actions) / (decisions * ENVS)).round(2).tolist()

        # What the clone does on its own states, beside what the rule would have done there.
        return dict(
            on_policy_agreement=round(agree / max(decisions, 1), 3),
            clone_actions=shares(chosen),
            rule_labels=shares(taken),
            median_flock_distance_m=round(float(np.median(np.concatenate(distance))), 1) if distance else None,
        )

    rule_play = play(args.rule_decisions, 1.0)  # the rule's own play
    log(
        stage="cloned",
        loss=fit(),
        states=int(sum(len(y) for y in ys)),
        rule_median_flock_distance_m=rule_play["median_flock_distance_m"],
    )
    for round_ in range(args.rounds):
        stats = play(args.round_decisions, 0.5 if round_ == 0 else 0.0)
        log(stage=f"dagger{round_}", **stats, loss=fit(), states=int(sum(len(y) for y in ys)))

    wins = held_out_wins(
        params, args.field, ENVS, args.eval_steps, lambda venv, _: policy(features(venv, args.obstacle_rays))
    )
    log(stage="final", held_out=wins)


if __name__ == "__main__":
    main()
