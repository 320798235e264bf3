"""``herdflow bench --only env``: agent steps per second of the single and vectorised env.

The simulator is single-threaded at these batch sizes (``env.parallel_threshold``), so
the vectorised row uses one core: "per CPU second" is the rate of one unshared core.

An agent step is ``frame_skip`` (5) simulation steps, one observation (frame + stack) and
the reward. Actions are uniform random from a fixed seed and finished episodes reset
automatically (their cost is included, as in training). Map: the unperturbed six-fence
three-layer map, 7 sheep (the paper's evaluation flock); its field is built before timing.
"""

from __future__ import annotations

import numpy as np

from herdflow.bench.timing import steps_per_second

# Rows of the env list: (kind, episodes).
ENV_ROWS = (("single", 1), ("vectorised", 16))
BENCH_SHEEP = 7
BENCH_SEED = 0


def bench_env(seconds: float = 1.0, rows=ENV_ROWS) -> list[dict]:
    """One row per (kind, episodes): agent steps/s, simulation steps/s and episodes reset.

    :param seconds: measuring time of each row
    :param rows: the (kind, episodes) rows: kind ``single`` (one HerdEnv) or anything else
        (a HerdVecEnv of ``episodes`` environments)
    :return: one row per entry of ``rows``
    """
    from herdflow.env.herd_env import HerdEnv
    from herdflow.env.vec_env import HerdVecEnv

    out = []
    for kind, episodes in rows:
        rng = np.random.default_rng(BENCH_SEED)
        resets = [0]
        if kind == "single":
            env = HerdEnv.from_options(n_sheep=BENCH_SHEEP)
            env.reset(seed=BENCH_SEED)
            frame_skip = env.params.frame_skip

            def run_chunk() -> int:
                for a in rng.integers(env.action_space.n, size=200).tolist():
                    _, _, terminated, truncated, _ = env.step(a)
                    if terminated or truncated:
                        env.reset()
                        resets[0] += 1
                return 200
        else:
            venv = HerdVecEnv.from_options(episodes, n_sheep=BENCH_SHEEP)
            venv.seed(BENCH_SEED)
            venv.reset()
            frame_skip = venv.params.frame_skip

            def run_chunk() -> int:
                for _ in range(20):
                    _, _, dones, _ = venv.step(rng.integers(venv.action_space.n, size=episodes))
                    resets[0] += int(dones.sum())
                return 20 * episodes

        rate, cpu_rate = steps_per_second(run_chunk, seconds)
        out.append(
            {
                "env": kind,
                "episodes": episodes,
                "sheep": BENCH_SHEEP,
                "agent_steps_per_s": round(rate, 1),
                "agent_steps_per_cpu_s": round(cpu_rate, 1),
                "sim_steps_per_s": round(rate * frame_skip, 1),
                "episodes_reset": resets[0],
            }
        )
    return out
