"""``herdflow bench --only train``: learner throughput and replay memory.

Agent steps per second of :class:`~herdflow.rl.dqn.HerdDQN` (noisy head, prioritized replay,
double Q; in float32 and with its gradient step in bfloat16 mixed precision) next to HerdDQN
without noise and PER and to plain SB3 ``DQN("CnnPolicy")``, all
learning on the same environment in the same run with the same schedule (one gradient step
of batch 32 every 4 agent steps), and the replay memory each needs for 25 000 transitions
of the observations (4 × 84 × 84 uint8); for HerdDQN also the resident memory measured on
a filled buffer.

``bare_net_grad_steps_per_s`` is the paper's network alone doing a double-Q gradient step
(plain torch layers in float32, random batches: no replay, no noise, no SB3);
``grad_steps_per_s`` is HerdDQN's own ``train`` step on its filled replay (both HerdDQN
rows), and ``grad_step_cost_vs_bare`` the ratio of their costs, HerdDQN's overhead on the
bare network (below 1 where bfloat16 saves more than the overhead costs).

The environment is ``herdflow/Herd-v0`` when it can be built, else the 84×84 cue task of
:mod:`herdflow.bench.cue_env`; the ``env`` column says which.
"""

from __future__ import annotations

import os
import time
import warnings
from typing import Any, Callable

import gymnasium as gym
import numpy as np

from herdflow.bench.cue_env import CueEnv
from herdflow.cpu_paths import native_bfloat16

# Importing herdflow registered the id.
from herdflow.env.registration import ENV_ID
from herdflow.params import read_params
from herdflow.rl.config import LearnerParams

# The paper's replay capacity and batch.
REPLAY_SIZE = 25_000
BATCH_SIZE = 32
# SB3's DQN default: one gradient step every 4 agent steps.
TRAIN_FREQ = 4
# Agent steps per timed learn() call, and before timing (fills past learning_starts, warms up).
CHUNK_STEPS = 64
WARMUP_STEPS = 2 * CHUNK_STEPS
SEED = 0
# One torch thread: OpenMP workers spin while waiting, which would count as CPU time.
TORCH_THREADS = 1
# NoisyCnnPolicy's default optimizer settings, given to the ablation row too.
FUSED_ADAM = {"fused": True}
# The train stage's default schedule (params.yaml ``train.n_envs``; ``train_freq`` and
# ``gradient_steps`` are LearnerParams' defaults): episodes stepped together in one batched
# env, 2 gradient steps per 16 agent steps, a quarter of the paper's replay ratio.
STAGE_N_ENVS = 16


def _make_env() -> tuple[Callable[[], gym.Env], str]:
    """A factory for the herd env if it builds here, else for the 84×84 cue task."""
    herd_id = ENV_ID
    if herd_id in gym.registry:
        try:
            gym.make(herd_id).close()
            return (lambda: gym.make(herd_id)), herd_id
        except Exception:  # the herd env cannot be built here; fall back, and say so
            pass
    return (lambda: CueEnv(size=84, n_actions=8)), "CueEnv 84x84 (Herd-v0 not available)"


def _stage_schedule_env(factory: Callable[[], gym.Env], env_name: str):
    """STAGE_N_ENVS episodes in one :class:`~herdflow.env.vec_env.HerdVecEnv` (as the train
    stage steps them), or in SB3's ``DummyVecEnv`` for the cue task."""
    from stable_baselines3.common.env_util import make_vec_env

    if env_name == "herdflow/Herd-v0":
        from herdflow.env.vec_env import HerdVecEnv

        venv = HerdVecEnv.from_options(STAGE_N_ENVS)
        venv.seed(SEED)
        return venv
    return make_vec_env(factory, n_envs=STAGE_N_ENVS, seed=SEED)


def _interleaved_rates(models: list[Any], seconds: float) -> list[tuple[float, float]]:
    """(agent steps per wall second, per CPU second) of each model while it learns.

    The models take turns chunk by chunk, so a change in the machine's load (other work on
    shared cores) hits them alike; CPU seconds of this process are immune to that load.
    """
    from stable_baselines3.common.logger import Logger

    for model in models:
        # No log output: SB3's default logger would leave an SB3-<date> folder in /tmp.
        model.set_logger(Logger(folder=None, output_formats=[]))
        model.learn(WARMUP_STEPS)
    wall = [0.0] * len(models)
    cpu = [0.0] * len(models)
    steps = [0] * len(models)
    while min(wall) < seconds:
        for k, model in enumerate(models):
            w0, c0 = time.perf_counter(), time.process_time()
            model.learn(CHUNK_STEPS, reset_num_timesteps=False)
            wall[k] += time.perf_counter() - w0
            cpu[k] += time.process_time() - c0
            steps[k] += CHUNK_STEPS
    return [(n / w, n / c) for n, w, c in zip(steps, wall, cpu)]


def _rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def _filled_replay_rss(observation_space: gym.Space, action_space: gym.Space) -> int:
    """Resident bytes a full compact :class:`PrioritizedReplayBuffer` of REPLAY_SIZE really takes."""
    from herdflow.rl.buffers import PrioritizedReplayBuffer

    before = _rss_bytes()
    buffer = PrioritizedReplayBuffer(REPLAY_SIZE, observation_space, action_space, device="cpu")
    obs = np.full((1, *observation_space.shape), 1, dtype=observation_space.dtype)
    zero = np.zeros(1)
    for k in range(REPLAY_SIZE):
        next_obs = np.full_like(obs, k % 255 + 1)
        buffer.add(obs, next_obs, zero, zero, zero, [{}])
        obs = next_obs
    used = _rss_bytes() - before
    del buffer
    return used


def _bare_network(observation_space: gym.Space, n_actions: int):
    """The paper's Q-network as plain torch layers: Nature CNN, Linear 3136 → 512 → n_actions."""
    from torch import nn

    channels = observation_space.shape[0]
    return nn.Sequential(
        nn.Conv2d(channels, 32, 8, stride=4),
        nn.ReLU(),
        nn.Conv2d(32, 64, 4, stride=2),
        nn.ReLU(),
        nn.Conv2d(64, 64, 3, stride=1),
        nn.ReLU(),
        nn.Flatten(),
        nn.LazyLinear(512),
        nn.ReLU(),
        nn.Linear(512, n_actions),
    )


def bare_gradient_steps_per_s(
    observation_space: gym.Space, n_actions: int, seconds: float, batch_size: int = BATCH_SIZE
) -> float:
    """Double-Q gradient steps per second of the bare network on random uint8 batches.

    One step is what any double-Q DQN must do at the least: the online and the target
    network on s′ (no gradient), the online network on s, the Huber loss, backward, Adam.
    """
    import torch as th
    from torch.nn import functional as F

    online = _bare_network(observation_space, n_actions)
    target = _bare_network(observation_space, n_actions)
    rng = np.random.default_rng(SEED)
    shape = (batch_size, *observation_space.shape)
    obs = th.as_tensor(rng.integers(0, 256, size=shape, dtype=np.uint8))
    next_obs = th.as_tensor(rng.integers(0, 256, size=shape, dtype=np.uint8))
    online(obs.float() / 255.0), target(obs.float() / 255.0)  # materialise the lazy layer
    target.load_state_dict(online.state_dict())
    optimizer = th.optim.Adam(online.parameters(), lr=1e-4, fused=True)
    actions = th.as_tensor(rng.integers(0, n_actions, size=(batch_size, 1)))
    rewards = th.zeros(batch_size, 1)

    def step() -> None:
        with th.no_grad():
            x_next = next_obs.float() / 255.0
            best = online(x_next).argmax(dim=1, keepdim=True)
            target_q = rewards + 0.99 * target(x_next).gather(1, best)
        q = online(obs.float() / 255.0).gather(1, actions)
        loss = F.smooth_l1_loss(q, target_q)
        optimizer.zero_grad()
        loss.backward()
        th.nn.utils.clip_grad_norm_(online.parameters(), 10.0)
        optimizer.step()

    for _ in range(3):
        step()
    count, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        step()
        count += 1
    return count / (time.perf_counter() - start)


def herd_gradient_steps_per_s(model, seconds: float) -> float:
    """Gradient steps per second of ``model.train`` (sampling, noise, PER updates included)."""
    for _ in range(3):
        model.train(1, model.batch_size)
    count, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        model.train(1, model.batch_size)
        count += 1
    return count / (time.perf_counter() - start)


def distillation_split(seconds: float, env_name: str) -> dict[str, Any] | None:
    """Where a distilled frames learner's time goes (the distill stage's schedule), per vector
    step of STAGE_N_ENVS episodes: ``env_ms`` the batched simulator with the frames of every
    episode rendered and stacked, ``teacher_ms`` the teacher's state rows and Q-values,
    ``act_ms`` the student's noisy forward pass on the frames, ``update_ms`` its gradient
    steps (one of 64, no target passes), and their agent steps per second together. The
    teacher is an untrained state model (its cost is the same). None without the herd env.

    The loop is the one SB3's ``learn`` runs (act, step, store, train), with a timer around each part.
    """
    if env_name != "herdflow/Herd-v0":
        return None
    import copy

    from herdflow.env.vec_env import HerdVecEnv
    from herdflow.rl.buffers import TeacherReplayBuffer
    from herdflow.rl.distill import TeacherQValues
    from herdflow.rl.dqn import HerdDQN

    params = read_params(None).raw  # ./params.yaml where present, else every default
    state = copy.deepcopy(params)
    state.setdefault("env", {}).setdefault("observation", {})["kind"] = "state"
    frames = copy.deepcopy(params)
    frames.setdefault("env", {}).setdefault("observation", {})["kind"] = "frames"
    teacher = HerdDQN("NoisyMlpPolicy", HerdVecEnv.from_options(1, params=state), seed=SEED, device="cpu")
    frames_env = HerdVecEnv.from_options(STAGE_N_ENVS, params=frames)
    venv = TeacherQValues(frames_env, teacher, frames_env.params.observation)
    student = HerdDQN(
        "NoisyCnnPolicy", venv, buffer_size=REPLAY_SIZE, batch_size=64, gradient_steps=1, td_loss_weight=0.0,
        distill_loss_weight=1.0, replay_buffer_class=TeacherReplayBuffer, seed=SEED, device="cpu",
    )  # fmt: skip
    from stable_baselines3.common.logger import Logger

    student.set_logger(Logger(folder=None, output_formats=[]))
    venv.seed(SEED)
    obs = venv.reset()
    parts = dict.fromkeys(("env_ms", "teacher_ms", "act_ms", "update_ms"), 0.0)
    steps, warm = 0, 4
    started = None
    while started is None or time.perf_counter() - started < seconds:
        if steps == warm:
            parts = dict.fromkeys(parts, 0.0)
            started = time.perf_counter()
        t0 = time.perf_counter()
        actions, _ = student.predict(obs, deterministic=False)
        t1 = time.perf_counter()
        venv.step_async(actions)
        next_obs, rewards, dones, infos = venv.venv.step_wait()  # the env alone, then the teacher
        t2 = time.perf_counter()
        for e, info in enumerate(infos):
            info["teacher_q"], info["executed_action"] = venv.q_values[e], int(actions[e])
        venv.q_values = venv.teacher_q_values()
        t3 = time.perf_counter()
        student.replay_buffer.add(obs, next_obs, actions, rewards, dones, infos)
        student.train(1, 64)
        t4 = time.perf_counter()
        obs = next_obs
        steps += 1
        for key, spent in zip(parts, (t2 - t1, t3 - t2, t1 - t0, t4 - t3)):
            parts[key] += spent
    counted = steps - warm
    total = sum(parts.values())
    row: dict[str, Any] = {
        "env": env_name,
        "algorithm": f"HerdDQN distilled from a state model ({STAGE_N_ENVS} episodes)",
    }
    row["torch_threads"] = TORCH_THREADS
    row["agent_steps_per_s"] = round(counted * STAGE_N_ENVS / total, 1)
    row.update({key: round(1000.0 * value / counted, 2) for key, value in parts.items()})
    row["update_share"] = round(parts["update_ms"] / total, 2)
    return row


def bench_train(seconds: float = 1.0) -> list[dict]:
    """HerdDQN vs SB3 DQN("CnnPolicy"): agent steps per second while learning, and replay memory.

    The first four rows learn on one episode with SB3's schedule; the last is HerdDQN as
    the train stage runs it by default (STAGE_N_ENVS episodes batched, its replay ratio),
    for the throughput a user sees, which is not a like-for-like comparison.

    :param seconds: timed learning per algorithm (after a warm-up)
    :return: one row per algorithm
    """
    import torch as th
    from stable_baselines3 import DQN
    from stable_baselines3.common.buffers import ReplayBuffer
    from stable_baselines3.common.env_util import make_vec_env

    from herdflow.rl.buffers import PrioritizedReplayBuffer
    from herdflow.rl.dqn import HerdDQN, SlowPrecisionWarning

    factory, env_name = _make_env()
    common = dict(
        buffer_size=REPLAY_SIZE,
        batch_size=BATCH_SIZE,
        train_freq=TRAIN_FREQ,
        learning_starts=CHUNK_STEPS,
        seed=SEED,
        device="cpu",
    )
    # The second row is the first with its gradient step in mixed precision (bfloat16 autocast).
    # The third is HerdDQN without its two costly parts (noisy head, prioritized replay):
    # double-Q DQN with SB3's CnnPolicy, uniform replay and SB3's ε-greedy defaults, with the
    # fused Adam that NoisyCnnPolicy uses. The first row next to it is the cost of PER + noisy
    # layers alone; next to SB3 as shipped, HerdDQN's whole cost.
    sb3_eps = dict(exploration_initial_eps=1.0, exploration_final_eps=0.05)
    builds = (
        ("HerdDQN (noisy+PER+double)", lambda env: HerdDQN("NoisyCnnPolicy", env, **common)),
        (
            "HerdDQN bfloat16 (noisy+PER+double)",
            lambda env: HerdDQN("NoisyCnnPolicy", env, precision="bfloat16", **common),
        ),
        (
            "HerdDQN double only",
            lambda env: HerdDQN(
                "CnnPolicy",
                env,
                replay_buffer_class=ReplayBuffer,
                policy_kwargs=dict(optimizer_kwargs=FUSED_ADAM),
                **sb3_eps,
                **common,
            ),
        ),
        ("SB3 DQN CnnPolicy", lambda env: DQN("CnnPolicy", env, **common)),
    )
    stage_schedule = {**common, "train_freq": LearnerParams.train_freq, "gradient_steps": LearnerParams.gradient_steps}
    envs = [make_vec_env(factory, n_envs=1, seed=SEED) for _ in builds]
    builds += (
        (
            f"HerdDQN, train stage schedule ({STAGE_N_ENVS} episodes)",
            lambda env: HerdDQN("NoisyCnnPolicy", env, **stage_schedule),
        ),
    )
    envs.append(_stage_schedule_env(factory, env_name))
    with warnings.catch_warnings():
        # The bfloat16 row is measured on purpose on any CPU; its row says whether it was emulated.
        warnings.simplefilter("ignore", SlowPrecisionWarning)
        models = [build(env) for (_, build), env in zip(builds, envs)]
    threads = th.get_num_threads()
    th.set_num_threads(TORCH_THREADS)
    try:
        rates = _interleaved_rates(models, seconds)
        bare_rate = bare_gradient_steps_per_s(models[0].observation_space, int(models[0].action_space.n), seconds)
        herd_rates = [herd_gradient_steps_per_s(model, seconds) for model in models[:2]]
    finally:
        th.set_num_threads(threads)
    space, actions = models[0].observation_space, models[0].action_space
    rows = []
    for (name, _), model, (wall_rate, cpu_rate) in zip(builds, models, rates):
        if isinstance(model.replay_buffer, PrioritizedReplayBuffer):
            replay_bytes = PrioritizedReplayBuffer(REPLAY_SIZE, space, actions, device="cpu").memory_bytes()
        else:
            sb3 = ReplayBuffer(REPLAY_SIZE, space, actions, device="cpu")
            replay_bytes = sum(
                a.nbytes
                for a in (sb3.observations, sb3.next_observations, sb3.actions, sb3.rewards, sb3.dones, sb3.timeouts)
            )
        rows.append(
            {
                "env": env_name,
                "algorithm": name,
                "torch_threads": TORCH_THREADS,
                "agent_steps_per_s": round(wall_rate, 1),
                "agent_steps_per_cpu_s": round(cpu_rate, 1),
                "replay_gb_25k": round(replay_bytes / 1e9, 3),
            }
        )
    for env in envs:
        env.close()
    del models
    # Ratios of CPU-time rates: the wall-clock ones also carry the other users' load.
    sb3_rate, double_rate = rows[3]["agent_steps_per_cpu_s"], rows[2]["agent_steps_per_cpu_s"]
    for row in rows:
        row["cpu_throughput_vs_sb3_dqn"] = round(row["agent_steps_per_cpu_s"] / sb3_rate, 2)
        row["cpu_throughput_vs_double_only"] = round(row["agent_steps_per_cpu_s"] / double_rate, 2)
        row["replay_rss_gb_25k"] = "-"
        row["bare_net_grad_steps_per_s"] = round(bare_rate, 1)
        row["grad_steps_per_s"] = "-"
        row["grad_step_cost_vs_bare"] = "-"
    for row, herd_rate in zip(rows, herd_rates):
        row["grad_steps_per_s"] = round(herd_rate, 1)
        row["grad_step_cost_vs_bare"] = round(bare_rate / herd_rate, 2)
    rows[0]["replay_rss_gb_25k"] = round(_filled_replay_rss(space, actions) / 1e9, 3)
    rows[1]["algorithm"] += " (native)" if native_bfloat16() else " (emulated: no AVX512-BF16/AMX, or the AVX2 pins)"
    th.set_num_threads(TORCH_THREADS)
    try:
        split = distillation_split(seconds, env_name)
    finally:
        th.set_num_threads(threads)
    if split is not None:
        rows.append(split)
    return rows
