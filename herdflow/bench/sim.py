"""``herdflow bench --only sim``: simulation steps per second of the batched simulator,
next to the same step in plain vectorised numpy (:mod:`herdflow.sim.reference`)."""

from __future__ import annotations

import numpy as np

from herdflow.bench.timing import steps_per_second
from herdflow.scenario.layouts import three_layer
from herdflow.sim import FlockSimulator, SimParams

# (episodes, sheep) rows of the simulator benchmark.
SIM_ROWS = ((1, 8), (256, 8), (256, 32), (64, 128))


def bench_sim(seconds: float = 1.0, rows=SIM_ROWS) -> list[dict]:
    """Simulation steps of one episode per second, on the unperturbed three-layer map.

    The step is driven from Python one simulation step per call (as a rule-based
    shepherd drives it), with the shepherd circling the flock so fear, obstacles and
    walls all take part.

    :param seconds: measuring time of each figure (the kernel and the numpy baseline)
    :param rows: the (episodes, sheep) batches to measure
    :return: one row per batch
    """
    from herdflow.sim.reference import reference_step

    scenario = three_layer(0)
    sim = FlockSimulator(SimParams())
    out = []
    for episodes, sheep in rows:
        state = sim.reset(scenario, seeds=range(episodes), n_sheep=sheep, max_steps=10**9)
        angle = np.linspace(0, 2 * np.pi, episodes, endpoint=False)
        chunk = 200 if episodes * sheep <= 256 else 20

        def run_chunk() -> int:
            for k in range(chunk):
                a = angle + 0.01 * k
                sim.step(state, 15.0 * np.stack([np.cos(a), np.sin(a)], axis=1))
            return chunk * episodes

        kernel_rate, _ = steps_per_second(run_chunk, seconds)

        # The same step in plain vectorised numpy (herdflow.sim.reference), the baseline.
        base = sim.reset(scenario, seeds=range(episodes), n_sheep=sheep, max_steps=10**9)
        rng = np.random.default_rng(0)
        numpy_chunk = max(1, chunk // 10)

        def run_numpy_chunk() -> int:
            for k in range(numpy_chunk):
                a = angle + 0.01 * k
                reference_step(base, sim.params, 15.0 * np.stack([np.cos(a), np.sin(a)], axis=1), rng)
            return numpy_chunk * episodes

        numpy_rate, _ = steps_per_second(run_numpy_chunk, seconds)
        out.append(
            {
                "scenario": scenario.name,
                "episodes": episodes,
                "sheep": sheep,
                "env_steps_per_s": round(kernel_rate, 1),
                "numpy_env_steps_per_s": round(numpy_rate, 1),
                "speedup_vs_numpy": round(kernel_rate / numpy_rate, 1),
            }
        )
    return out
