"""``herdflow bench --only learned``: decisions per second of the learned shepherd in
batched rollouts (E = 20 and 200 episodes at once), on the frames and on the state observation."""

from __future__ import annotations

import time
from dataclasses import replace

from herdflow.evaluate.suites import perturbed_maps
from herdflow.rl.config import POLICY_FOR_OBSERVATION

# Seed of the untrained model (the cost of a decision does not depend on its weights).
SEED = 0

# Batches of the learned-shepherd row: a small one and the paper-scale one (200 episodes).
LEARNED_BATCHES = (20, 200)
# Simulation steps each batch runs (100 decisions at the env's frame skip of 5).
LEARNED_STEPS = 500


def bench_learned(seconds: float = 1.0) -> list[dict]:
    """Decisions per second of the learned shepherd in rollouts of E episodes at once.

    An untrained HerdDQN of the default settings drives E held-out perturbed 0-gap maps with
    7 sheep for ``LEARNED_STEPS`` simulation steps (the cost of a decision does not depend
    on the weights): frame rendering and stacking (or the state rows), one batched μ-only
    forward pass per decision and the simulator.

    :param seconds: ignored (fixed work per row)
    :return: one row per observation kind and batch of :data:`LEARNED_BATCHES`
    """
    import torch as th

    from herdflow.env.config import EnvParams
    from herdflow.env.vec_env import HerdVecEnv
    from herdflow.evaluate.runner import run_rollout
    from herdflow.rl.dqn import HerdDQN
    from herdflow.rl.shepherd import LearnedShepherd

    rows = []
    for kind, policy in POLICY_FOR_OBSERVATION.items():
        env_params = replace(EnvParams(), observation=replace(EnvParams().observation, kind=kind))
        model = HerdDQN(
            policy,
            HerdVecEnv.from_options(1, params=env_params),
            buffer_size=1,
            learning_starts=0,
            seed=SEED,
            device="cpu",
        )
        for episodes in LEARNED_BATCHES:
            maps = perturbed_maps(0, episodes, 2024)
            shepherd = LearnedShepherd(model, env_params=env_params)
            wall, cpu = time.perf_counter(), time.process_time()
            run_rollout(maps, shepherd, episodes=episodes, n_sheep=7, max_steps=LEARNED_STEPS)
            wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
            decisions = episodes * LEARNED_STEPS // env_params.frame_skip
            rows.append(
                {
                    "observation": kind,
                    "episodes": episodes,
                    "steps": LEARNED_STEPS,
                    "torch_threads": th.get_num_threads(),
                    "decisions_per_s": round(decisions / wall, 1),
                    "decisions_per_cpu_s": round(decisions / cpu, 1),
                    "episode_steps_per_s": round(episodes * LEARNED_STEPS / wall, 1),
                }
            )
    return rows
