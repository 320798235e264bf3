"""A diagnostic of docs/learning.md: HerdDQN learning without demonstrations (and without rule
labels unless --expert) on the privileged low-dimensional state of privileged_clone.py instead of images.

    python experiments/privileged_rl.py TAG --budget-s 2400 [--obstacle-rays 16] [--goal-curriculum-m 10]
        [--progress-scale 1] [--expert complex-rule] [--frames] [--set gamma=0 gradient_steps=8 ...]

It separates what the images and the Nature CNN cost from what the task itself asks: the
same learner (noisy head, prioritized replay, double Q, the params file's hyper-parameters),
the same reward, the same training maps, but a small MLP on the flock's and the goal's
positions relative to the shepherd. An agent step costs far less, so the run sees many more
of them in the same wall-clock budget. Judged as the cloning probes: 16 held-out perturbed
0-gap maps (7 sheep, alignment 13-17, 11 000 steps, failure limits off), μ only.

``--progress-scale`` adds a reward term the paper does not have (:class:`ProgressReward`,
the flock's progress toward the goal in metres). It predates the env's own term
(``env.reward.progress_scale``, 8-connected path distances) and measures on the field's
4-connected wavefront instead; it stays as it was for the figures docs/learning.md reports
with it. ``--expert RULE`` adds the default recipe's rule labels (the rule's action on every
state the learner reaches, fitted by the supervised term), still without demonstrations.
``--frames`` runs the same learner on the frames instead, for the same comparison
on HerdDQN's own observation.
"""

from __future__ import annotations

import time

import numpy as np
import torch as th
import yaml
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.torch_layers import FlattenExtractor
from stable_baselines3.common.vec_env import VecEnvWrapper, VecMonitor

from cloning_setup import HELD_OUT_SEED, NO_LIMITS, episode_wins, held_out_wins, logger, parser_with_env_options
from herdflow.env.vec_env import HerdVecEnv
from herdflow.field.potential import nearest_free
from herdflow.loader import load_params
from herdflow.rl.config import learner_params_from
from herdflow.rl.dqn import HerdDQN
from herdflow.scenario import load_scenario
from herdflow.training.settings import env_options
from privileged_clone import FEATURES, features


class PrivilegedObservation(VecEnvWrapper):
    """The wrapped HerdVecEnv's episodes observed through ``features`` instead of frames.

    A finished episode's terminal observation is taken in the env's step hook, before the
    slot resets, so that time-outs bootstrap from the state they ended in.
    """

    def __init__(self, venv, herd: HerdVecEnv, rays: int) -> None:
        self.rays, self.herd = rays, herd
        size = FEATURES + rays
        super().__init__(venv, observation_space=spaces.Box(-np.inf, np.inf, (size,), np.float32))
        self._terminal: np.ndarray | None = None
        hook = herd.on_step

        def before_resets(state, outcome, observations) -> None:
            self._terminal = features(herd, rays)
            if hook is not None:
                hook(state, outcome, observations)

        herd.on_step = before_resets

    def reset(self) -> np.ndarray:
        self.venv.reset()
        return features(self.herd, self.rays)

    def step_wait(self):
        _, rewards, dones, infos = self.venv.step_wait()
        for e in np.flatnonzero(dones):
            infos[e]["terminal_observation"] = self._terminal[e].copy()
        return features(self.herd, self.rays), rewards, dones, infos


class ProgressReward(VecEnvWrapper):
    """Adds ``scale`` per metre the flock's mean grid distance to the goal shrank during the
    agent step (the field's 4-connected wavefront in cells times the cell; a sheep on a
    blocked cell counts its nearest free cell's). Not in the paper: a probe of whether the
    surrogate's projection term is what the learner lacks. Works on any HerdVecEnv, frames or
    privileged state (wrap it around the HerdVecEnv, inside PrivilegedObservation).
    """

    def __init__(self, venv, scale: float) -> None:
        super().__init__(venv)
        self.scale = scale
        self._grids: dict[int, np.ndarray] = {}
        self._before = np.zeros(venv.num_envs)
        self._after = np.zeros(venv.num_envs)
        self.herd = herd = venv.unwrapped  # the HerdVecEnv under any wrappers
        hook = herd.on_step

        def measured(state, outcome, observations) -> None:
            self._after = self._distance()
            if hook is not None:
                hook(state, outcome, observations)

        herd.on_step = measured

    def _grid(self, field) -> np.ndarray:
        grid = self._grids.get(id(field))
        if grid is None:
            distance = field.goal_distance * field.cell
            usable = np.isfinite(distance)
            owner = nearest_free(~usable, usable)
            grid = self._grids[id(field)] = np.where(owner >= 0, distance.ravel()[owner], 0.0).reshape(distance.shape)
        return grid

    def _distance(self) -> np.ndarray:
        state, out = self.herd.batch.state, np.zeros(self.num_envs)
        for e, data in enumerate(self.herd.batch.maps):  # a probe, not a hot path
            grid, cell = self._grid(data.field), data.field.cell
            p = state.positions[e][state.alive[e]]
            rows = np.clip((p[:, 1] // cell).astype(int), 0, grid.shape[0] - 1)
            cols = np.clip((p[:, 0] // cell).astype(int), 0, grid.shape[1] - 1)
            out[e] = grid[rows, cols].mean() if len(p) else 0.0
        return out

    def reset(self):
        observations = self.venv.reset()
        self._before = self._distance()
        return observations

    def step_wait(self):
        observations, rewards, dones, infos = self.venv.step_wait()
        rewards = rewards + (self.scale * (self._before - self._after)).astype(np.float32)
        self._before = self._after.copy()
        if dones.any():  # the finished slots start anew: their next step counts from the new start
            fresh = self._distance()
            self._before[dones] = fresh[dones]
        return observations, rewards, dones, infos


class Budget(BaseCallback):
    """Stops learning at a wall-clock deadline, logging on the way the training episodes'
    wins and, per decision since the last line, the mean reward and its projection term (and a
    reverse curriculum's reach, where ``curriculum`` is given). With ``judge`` (a function
    of no arguments returning [wins, episodes]), every ``judge_every`` agent steps it logs the
    held-out wins too: the probe's learning curve (the judgements' time counts in the budget)."""

    def __init__(self, deadline: float, log, every: int, curriculum=None, judge=None, judge_every: int = 0) -> None:
        super().__init__()
        self.deadline, self.log, self.every, self.curriculum = deadline, log, every, curriculum
        self.judge, self.judge_every = judge, judge_every
        self.next_judge = judge_every
        self.wins = self.episodes = 0
        self.next_log = every
        self.reward = self.projection = 0.0
        self.decisions = 0

    def _on_step(self) -> bool:
        infos = self.locals["infos"]
        self.reward += float(np.sum(self.locals["rewards"]))
        self.projection += sum(info["reward_terms"]["projection"] for info in infos)
        self.decisions += len(infos)
        for e in np.flatnonzero(self.locals["dones"]):
            self.episodes += 1
            self.wins += bool(infos[e].get("is_success", False))
        if self.num_timesteps >= self.next_log:
            self.next_log += self.every
            self.log(
                stage="training",
                agent_steps=self.num_timesteps,
                episodes=self.episodes,
                won=self.wins,
                reward_per_decision=round(self.reward / self.decisions, 4),
                projection_per_decision=round(self.projection / self.decisions, 4),
                **({} if self.curriculum is None else {"reach_m": self.curriculum.reach_m}),
            )
            self.reward = self.projection = 0.0
            self.decisions = 0
        if self.judge is not None and self.judge_every and self.num_timesteps >= self.next_judge:
            self.next_judge += self.judge_every
            self.log(stage="judged", agent_steps=self.num_timesteps, held_out=self.judge())
        return time.perf_counter() < self.deadline


def scenario_wins(options: dict, episodes: int, act, max_steps: int | None = None) -> list[int]:
    """[wins, episodes] of ``act`` on the training map from HELD_OUT_SEED, failure limits off,
    each episode at most ``max_steps`` simulation steps (None: the map's own limit)."""
    venv = HerdVecEnv.from_options(episodes, **{**options, "reward": NO_LIMITS, "max_steps": max_steps})
    return episode_wins(venv, act)


def main() -> None:
    parser = parser_with_env_options(__doc__.splitlines()[0])
    parser.add_argument("--budget-s", type=float, default=2400.0, help="wall-clock seconds of learning")
    parser.add_argument("--obstacle-rays", type=int, default=16, help="obstacle distances along this many rays")
    parser.add_argument("--hidden", type=int, nargs="+", default=[256, 256], help="the noisy MLP head's widths")
    parser.add_argument("--goal-curriculum-m", type=float, default=0.0, help="reverse curriculum's first reach")
    parser.add_argument("--progress-scale", type=float, default=0.0, help="ProgressReward per metre (0: none)")
    parser.add_argument("--expert", default="none", help="a rule labelling the learner's transitions (RuleLabels)")
    parser.add_argument("--frames", action="store_true", help="learn on the frames (Nature CNN) instead")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scenario", default=None, help="train and judge on this one map instead (a sanity task)")
    parser.add_argument("--n-sheep", type=int, default=None, help="with --scenario: sheep per episode")
    parser.add_argument(
        "--set", nargs="*", default=[], metavar="KEY=VALUE", help="train-section overrides (YAML values)"
    )
    parser.add_argument(
        "--judge-every", type=int, default=0, help="agent steps between held-out judgements (0: the end only)"
    )
    parser.add_argument("--save", default=None, help="write the trained model here (.zip)")
    args = parser.parse_args()
    log = logger(args.tag)
    th.manual_seed(args.seed)
    params = load_params(args.params)
    params["env"]["action"].update(waypoint_m=args.waypoint_m, stop=args.stop)
    for item in args.set:
        key, value = item.split("=", 1)
        params["train"][key] = yaml.safe_load(value)
    learner = learner_params_from(params, args.params)
    kwargs = learner.herd_dqn_kwargs(demonstrations=args.expert != "none")
    if not args.frames:
        kwargs["policy_kwargs"].update(features_extractor_class=FlattenExtractor, net_arch=list(args.hidden))
    stage = params["train"]
    options = env_options(params, args.field)
    if args.scenario is not None:  # the same training draws of coefficients, on one map
        options.update(family=None, perturb=False, scenario=args.scenario)
        if args.n_sheep is not None:
            options["n_sheep"] = args.n_sheep
    venv = HerdVecEnv.from_options(stage["n_envs"], **options)
    venv.seed(args.seed)
    callbacks, curriculum = [], None
    if args.goal_curriculum_m > 0:
        from herdflow.rl.curriculum import GoalEdgeCallback, GoalEdgeCurriculum

        curriculum = GoalEdgeCurriculum(
            args.goal_curriculum_m,
            stage["goal_curriculum_grow_m"],
            stage["goal_curriculum_promote_at"],
            stage["goal_curriculum_window"],
            stage["goal_curriculum_steps_per_m"],
            seed=args.seed,
        )
        curriculum.attach(venv)
        callbacks.append(GoalEdgeCallback(curriculum))
    env = ProgressReward(venv, args.progress_scale) if args.progress_scale else venv
    if args.expert != "none":  # the supervised term on the rule's labels of the learner's own states
        from herdflow.rl.demos import RuleLabels
        from herdflow.training.settings import rule_shepherd

        env = RuleLabels(env, rule_shepherd(args.expert, params, args.params))
    if not args.frames:
        env = PrivilegedObservation(env, venv, args.obstacle_rays)
    env = VecMonitor(env, info_keywords=("is_success",))
    model = HerdDQN("NoisyCnnPolicy", env, seed=args.seed, device="cpu", **kwargs)
    model.set_logger(Logger(folder=None, output_formats=[]))

    def act(eval_venv, observations) -> np.ndarray:
        seen = observations if args.frames else features(eval_venv, args.obstacle_rays)
        return model.predict(seen, deterministic=True)[0]

    if args.scenario is not None:  # the map's own limit, or --eval-steps where shorter (the default 11 000 is not)
        scenario_steps = min(load_scenario(args.scenario).max_steps, args.eval_steps)

    def judge() -> list[int]:
        if args.scenario is None:
            return held_out_wins(params, args.field, 16, args.eval_steps, act)
        return scenario_wins(options, 16, act, scenario_steps)

    started = time.perf_counter()
    callbacks.append(Budget(started + args.budget_s, log, 20_000, curriculum, judge, args.judge_every))
    model.learn(10**9, callback=CallbackList(callbacks))
    wall = time.perf_counter() - started
    if args.save:
        model.save(args.save)
    log(
        stage="learned",
        agent_steps=model.num_timesteps,
        agent_steps_per_s=round(model.num_timesteps / wall, 1),
        reach_m=None if curriculum is None else curriculum.reach_m,
    )

    log(stage="final", held_out=judge(), seed=HELD_OUT_SEED)


if __name__ == "__main__":
    main()
