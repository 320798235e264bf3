"""Does the bfloat16 gradient step learn as the float32 one does? The image sanity task of
docs/learning.md ("Mixed precision").

    python experiments/precision_cue.py [--steps N] [--seeds 0 1] [--every K]

HerdDQN with the paper's network (Nature CNN, noisy 3136 -> 512 -> 8 head) and the paper's
schedule (batch 32, a gradient step every 4 agent steps) learns the 84 x 84 cue task of
:mod:`herdflow.bench.cue_env` (8 cells, a 6-pixel cue on uniform background noise up to
160), once per seed in float32 and in bfloat16. Every K agent steps the greedy policy (mu only)
plays the same 400 held-out steps (seed 10 000); a random policy earns 1/8 per step. Prints
one JSON line per evaluation, with the CPU seconds the run has learned for. One torch thread.
"""

from __future__ import annotations

import argparse
import json
import time

import torch as th
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import Logger

from herdflow.bench.cue_env import CueEnv
from herdflow.rl.dqn import HerdDQN

# The task: eight cells, a small cue on a noisy background (harder than the test's clean one).
TASK = dict(size=84, n_actions=8, cue_px=6, noise=160, episode_length=8)
HELD_OUT_SEED = 10_000
HELD_OUT_STEPS = 400
# The paper's learner settings, with a short warm-up and target interval for a short run.
LEARNER = dict(
    learning_rate=1e-4,
    buffer_size=25_000,
    batch_size=32,
    train_freq=4,
    gradient_steps=1,
    learning_starts=500,
    target_update_interval=500,
    gamma=0.9,
)


def held_out_reward(model: HerdDQN) -> float:
    """Mean reward per step of the greedy policy on the same held-out steps every time."""
    env = CueEnv(**TASK)
    obs, _ = env.reset(seed=HELD_OUT_SEED)
    total = 0.0
    for _ in range(HELD_OUT_STEPS):
        action, _ = model.predict(obs[None], deterministic=True)
        obs, reward, terminated, truncated, _ = env.step(int(action[0]))
        total += reward
        if terminated or truncated:
            obs, _ = env.reset()
    return total / HELD_OUT_STEPS


class HeldOutEvery(BaseCallback):
    """Every ``every`` agent steps, one JSON line with the held-out reward per step and the
    CPU seconds spent learning so far (the evaluations' own time left out)."""

    def __init__(self, every: int, row: dict) -> None:
        super().__init__()
        self.every = every
        self.row = row
        self.evaluating = 0.0
        self.start = time.process_time()

    def _on_step(self) -> bool:
        if self.num_timesteps % self.every == 0:
            started = time.process_time()
            cpu = started - self.start - self.evaluating
            reward = held_out_reward(self.model)
            self.evaluating += time.process_time() - started
            row = {**self.row, "agent_steps": self.num_timesteps, "cpu_s": round(cpu, 1)}
            print(json.dumps({**row, "held_out_reward_per_step": round(reward, 4)}), flush=True)
        return True


def run(precision: str, seed: int, steps: int, every: int) -> None:
    env = make_vec_env(lambda: CueEnv(**TASK), n_envs=1, seed=seed)
    model = HerdDQN("NoisyCnnPolicy", env, precision=precision, seed=seed, device="cpu", **LEARNER)
    model.set_logger(Logger(folder=None, output_formats=[]))
    model.learn(steps, callback=HeldOutEvery(every, dict(precision=precision, seed=seed)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=6000, help="agent steps per run")
    parser.add_argument("--every", type=int, default=500, help="agent steps between evaluations")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="one run per seed and precision")
    args = parser.parse_args()
    th.set_num_threads(1)
    for seed in args.seeds:
        for precision in ("float32", "bfloat16"):
            run(precision, seed, args.steps, args.every)


if __name__ == "__main__":
    main()
