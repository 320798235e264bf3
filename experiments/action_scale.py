"""The action-scale and view-scale experiment of docs/learning.md: the complex rule's labels
under each action, then behaviour cloning and DAgger rounds with HerdDQN's own network.

    python experiments/action_scale.py TAG [--waypoint-m M] [--stop] [--px-per-m P] [--from-goal M] ...

Prints one JSON line per stage (the rule's label statistics, the cloned policy, each
DAgger round, the final held-out evaluation) and saves the model as TAG.zip in --out.
Every draw is seeded: the demonstrations from 2 000 000, the DAgger episodes from
3 000 000, the held-out 0-gap maps (7 sheep, alignment 13-17, 11 000 steps, failure limits
off) from 9 000 000. Run two at once with the default one torch thread each. With
``--from-goal M`` the demonstrations and the DAgger episodes start within M metres of the
goal's edge (the reverse curriculum's draws and step limits, its reach held at M), to ask
whether the network can learn the task's last part from the rule at all; judge that with
``head_start_eval.py TAG.zip --from-goal``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch as th
from torch.nn import functional as F

from cloning_setup import (
    DAGGER_SEED,
    DEMO_SEED,
    ENVS,
    experiment_params,
    held_out_wins,
    logger,
    parser_with_env_options,
)
from herdflow.env.vec_env import HerdVecEnv
from herdflow.rl import demos as demo_io
from herdflow.rl.curriculum import GoalEdgeCurriculum
from herdflow.rl.dqn import HerdDQN
from herdflow.rl.noisy import reset_noise
from herdflow.training.settings import env_options, rule_shepherd


def main() -> None:
    parser = parser_with_env_options(__doc__.splitlines()[0])
    parser.add_argument("--out", default=".", help="folder of TAG.zip")
    parser.add_argument("--px-per-m", type=float, default=None, help="world.px_per_m (default: the params file's)")
    parser.add_argument("--demos", type=int, default=96, help="demonstration episodes (rule wins only)")
    parser.add_argument("--bc-steps", type=int, default=1500)
    parser.add_argument("--rounds", type=int, default=3, help="DAgger rounds")
    parser.add_argument("--round-decisions", type=int, default=400, help="decisions of the 16 episodes per round")
    parser.add_argument("--round-steps", type=int, default=1000, help="gradient steps after each round")
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--eval-episodes", type=int, default=16)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--from-goal", type=float, default=None, help="episodes start within this of the goal's edge")
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    log = logger(args.tag)
    params = experiment_params(args)
    if args.px_per_m is not None:
        params["world"]["px_per_m"] = args.px_per_m
    options = env_options(params, args.field)
    rule = rule_shepherd(args.rule, params, args.params)

    def near_goal(venv: HerdVecEnv, seed: int) -> HerdVecEnv:
        if args.from_goal is not None:  # a reach that never grows: record() is never called
            GoalEdgeCurriculum(args.from_goal, 10.0, 1.0, 1, 100.0, seed=seed).attach(venv)
        return venv

    env = near_goal(HerdVecEnv.from_options(ENVS, **options), DEMO_SEED)
    env.seed(DEMO_SEED)
    momentum = args.labels == "predictive"
    demos = demo_io.collect(env, rule, args.demos, momentum=momentum)
    actions, same = demos.actions, demos.episode[1:] == demos.episode[:-1]
    log(
        stage="labels",
        transitions=len(demos),
        repeat=round(float(np.mean(actions[1:][same] == actions[:-1][same])), 3),
        histogram=(np.bincount(actions) / len(actions)).round(3).tolist(),
    )
    observations, labels = [demos.observation(np.arange(len(demos)))], [demos.actions.copy()]
    model = HerdDQN("NoisyCnnPolicy", env, buffer_size=100, learning_rate=2.5e-4, batch_size=args.batch, seed=0)
    rng = np.random.default_rng(0)

    def fit(steps: int) -> float:
        x, y = np.concatenate(observations), np.concatenate(labels)
        model.policy.set_training_mode(True)
        losses = []
        for _ in range(steps):
            index = rng.integers(0, len(y), args.batch)
            reset_noise(model.q_net)
            loss = F.cross_entropy(model.q_net(th.as_tensor(x[index])), th.as_tensor(y[index]))
            model.policy.optimizer.zero_grad()
            loss.backward()
            th.nn.utils.clip_grad_norm_(model.policy.parameters(), 10.0)
            model.policy.optimizer.step()
            losses.append(loss.item())
        model.policy.set_training_mode(False)
        return round(float(np.mean(losses[-100:])), 3) if losses else float("nan")

    def evaluate(episodes: int) -> list[int]:
        return held_out_wins(
            params, args.field, episodes, args.eval_steps, lambda _, obs: model.predict(obs, deterministic=True)[0]
        )

    log(stage="cloned", loss=fit(args.bc_steps), held_out=evaluate(max(args.eval_episodes // 2, 1)))
    labelled = demo_io.RuleLabels(near_goal(HerdVecEnv.from_options(ENVS, **options), DAGGER_SEED), rule, momentum)
    labelled.venv.seed(DAGGER_SEED)
    obs = labelled.reset()
    for round_ in range(args.rounds):
        beta = 0.5 if round_ == 0 else 0.0  # the first round mixes in the rule's own actions
        xs, ys, agree = [], [], 0.0
        for _ in range(args.round_decisions):
            action, _ = model.predict(obs, deterministic=True)
            xs.append(obs.copy())
            ys.append(labelled.labels.copy())
            agree += float(np.mean(action == labelled.labels))
            obs, _, _, _ = labelled.step(np.where(rng.random(ENVS) < beta, labelled.labels, action))
        observations.append(np.concatenate(xs))
        labels.append(np.concatenate(ys))
        log(
            stage=f"dagger{round_}",
            on_policy_agreement=round(agree / max(args.round_decisions, 1), 3),
            loss=fit(args.round_steps),
            states=int(sum(len(y) for y in labels)),
        )
    log(stage="final", held_out=evaluate(args.eval_episodes))
    Path(args.out).mkdir(parents=True, exist_ok=True)
    model.save(str(Path(args.out) / f"{args.tag}.zip"))


if __name__ == "__main__":
    main()
