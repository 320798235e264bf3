"""A diagnostic of docs/learning.md: how fast does the paper's frames network fit a state model?

    python experiments/distill_offline.py TEACHER FIELD [--lr 5e-4] [--temperature 1.0]
        [--batch 64] [--seconds 600] [--vector-steps 12000]

The state model TEACHER (a train stage ``model.zip``) drives 16 episodes of the pipeline's
perturbed training env (``params.yaml``, its field FIELD: ``data/fields/three-layer-3gap/field.json``)
for ``--vector-steps`` steps from seed 1, and every frame stack it meets is kept with its
noise-free Q-values; 300 more steps from seed 777 are the held-out states. The frames
student (HerdDQN's Nature CNN and noisy head, sigma0 0.1) is then fitted on random batches
of the first set with the distillation loss (:func:`herdflow.rl.distill.distillation_loss`)
on one torch thread, for ``--seconds``. Every 500 gradient steps it prints the held-out
agreement (the student's greedy action is the teacher's), the teacher's regret of the
student's action (best Q minus the chosen action's Q) and the share of states where that
regret is below 0.25. The online distill stage is the same fit on the student's own states.
"""

from __future__ import annotations

import argparse
import copy
import time

import herdflow  # noqa: F401  (pins the CPU paths before numpy and torch load)

# isort: split
import numpy as np
import torch as th

from herdflow.env.vec_env import HerdVecEnv
from herdflow.params import read_params
from herdflow.rl.distill import TeacherQValues, distillation_loss
from herdflow.rl.dqn import HerdDQN
from herdflow.rl.noisy import noise_disabled
from herdflow.rl.shepherd import load_model

ENVS = 16
TRAIN_SEED, HELD_OUT_SEED, HELD_OUT_STEPS = 1, 777, 300
REPORT_EVERY = 500
NEAR_TIE = 0.25


def teacher_states(teacher, field: str, params: dict, seed: int, vector_steps: int):
    """(frames, teacher Q-values) of every state of ``vector_steps`` teacher-driven vector steps."""
    env = HerdVecEnv.from_options(
        ENVS, family="three-layer", perturb=True, randomize_coefficients=True, params=params, field=field
    )
    driven = TeacherQValues(env, teacher, env.params.observation, drive_fraction=1.0)
    driven.seed(seed)
    obs = driven.reset()
    frames, q_values = [], []
    for _ in range(vector_steps):
        frames.append(obs.copy())
        q_values.append(driven.q_values.copy())
        obs, _, _, _ = driven.step(np.zeros(ENVS, dtype=np.int64))  # the teacher's actions replace these
    return np.concatenate(frames), np.concatenate(q_values), env


def held_out(net, frames: th.Tensor, q_teacher: th.Tensor) -> str:
    with th.no_grad(), noise_disabled(net):
        chosen = th.cat([net(frames[k : k + 512]).argmax(dim=1) for k in range(0, len(frames), 512)])
    regret = q_teacher.max(dim=1).values - q_teacher.gather(1, chosen[:, None])[:, 0]
    agreement = (chosen == q_teacher.argmax(dim=1)).float().mean()
    return (
        f"agreement {agreement:.3f} regret {regret.mean():.3f} near-tie share {(regret < NEAR_TIE).float().mean():.3f}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("teacher")
    parser.add_argument("field")
    parser.add_argument("--lr", type=float, default=5e-4)
    parser.add_argument("--temperature", type=float, default=1.0)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--seconds", type=float, default=600.0)
    parser.add_argument("--vector-steps", type=int, default=12_000)
    args = parser.parse_args()
    th.set_num_threads(1)
    params = copy.deepcopy(read_params("params.yaml").raw)
    params["env"]["observation"]["kind"] = "frames"
    teacher = load_model(args.teacher)
    started = time.time()
    frames, q_values, env = teacher_states(teacher, args.field, params, TRAIN_SEED, args.vector_steps)
    frames_out, q_out, _ = teacher_states(teacher, args.field, params, HELD_OUT_SEED, HELD_OUT_STEPS)
    print(f"{len(frames)} training and {len(frames_out)} held-out states in {time.time() - started:.0f} s", flush=True)
    student = HerdDQN("NoisyCnnPolicy", env, buffer_size=8, policy_kwargs=dict(sigma0=0.1), seed=0, device="cpu")
    net = student.q_net
    optimizer = th.optim.Adam(net.parameters(), lr=args.lr)
    rng = np.random.default_rng(0)
    frames_out_t, q_out_t = th.as_tensor(frames_out), th.as_tensor(q_out)
    started, step = time.time(), 0
    while time.time() - started < args.seconds:
        batch = rng.integers(len(frames), size=args.batch)
        net.reset_noise()
        loss = distillation_loss(net(th.as_tensor(frames[batch])), th.as_tensor(q_values[batch]), args.temperature)
        optimizer.zero_grad()
        loss.mean().backward()
        th.nn.utils.clip_grad_norm_(net.parameters(), 10.0)
        optimizer.step()
        step += 1
        if step % REPORT_EVERY == 0:
            print(
                f"step {step} ({time.time() - started:.0f} s): held-out {held_out(net, frames_out_t, q_out_t)}",
                flush=True,
            )


if __name__ == "__main__":
    main()
