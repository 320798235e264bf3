"""``herdflow bench``: throughput figures, one list per subsystem.

Each list is a list of flat dict rows; :func:`format_tables` prints them. A subsystem
adds its list by registering a function in ``BENCHES``.
"""

from __future__ import annotations

import time
from typing import Callable

import numpy as np

from herdflow.sim import FlockSimulator, SimParams

# (episodes, sheep) rows of the simulator benchmark.
SIM_ROWS = ((1, 8), (256, 8), (256, 32), (64, 128))


def _timed_steps(run_chunk: Callable[[], int], seconds: float) -> float:
    """Env-steps per second of repeated ``run_chunk`` calls (each returns the env-steps done)."""
    run_chunk()  # warm-up: compilation and caches
    done = 0
    start = time.perf_counter()
    while True:
        done += run_chunk()
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            return done / elapsed


def bench_sim(seconds: float = 1.0, rows=SIM_ROWS) -> list[dict]:
    """Simulation steps of one episode per second, on the unperturbed three-layer map.

    The step is driven from Python one simulation step per call (as a rule-based
    shepherd drives it), with the shepherd circling the flock so fear, obstacles and
    walls all take part.
    """
    from herdflow.scenario.layouts import three_layer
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

        kernel_rate = _timed_steps(run_chunk, seconds)

        # The same step in plain vectorised numpy (herdflow.sim.reference), the baseline.
        base = sim.reset(scenario, seeds=range(episodes), n_sheep=sheep, max_steps=10**9)
        rng = np.random.default_rng(0)
        numpy_chunk = max(1, chunk // 10)

        def run_numpy_chunk() -> int:
            for k in range(numpy_chunk):
                a = angle + 0.01 * k
                reference_step(base, sim.params, 15.0 * np.stack([np.cos(a), np.sin(a)], axis=1), rng)
            return numpy_chunk * episodes

        numpy_rate = _timed_steps(run_numpy_chunk, seconds)
        out.append({"scenario": scenario.name, "episodes": episodes, "sheep": sheep,
                    "env_steps_per_s": round(kernel_rate, 1),
                    "numpy_env_steps_per_s": round(numpy_rate, 1),
                    "speedup_vs_numpy": round(kernel_rate / numpy_rate, 1)})
    return out


def bench_field(seconds: float = 1.0) -> list[dict]:
    """Potential-field build time on the 100 x 100 grid and one optimisation."""
    from herdflow.field.bench import bench_field as run

    return run(seconds)


# Rows of the rollout benchmark: (map, rule, episodes, steps, sheep). The first four are
# the comparison with the authors' C++ simulator (50 episodes x 6000 steps x 7 sheep,
# herding for real); the others show how planning scales with the flock (fewer steps:
# a 128-sheep flock costs ~30x a 7-sheep one per step).
ROLLOUT_ROWS = (
    ("lattice-goal5", "simple-rule", 50, 6000, 7),
    ("lattice-goal5", "complex-rule", 50, 6000, 7),
    ("pachinko-goal1", "simple-rule", 50, 6000, 7),
    ("pachinko-goal1", "complex-rule", 50, 6000, 7),
    ("lattice-goal5", "simple-rule", 50, 2000, 32),
    ("lattice-goal5", "complex-rule", 50, 2000, 32),
    ("lattice-goal5", "simple-rule", 50, 1000, 128),
    ("lattice-goal5", "complex-rule", 50, 1000, 128),
)


def _bench_map(name: str):
    from herdflow.scenario.layouts import lattice, pachinko

    family, goal = name.rsplit("-goal", 1)
    return (lattice if family == "lattice" else pachinko)(int(goal))


def bench_rollout(seconds: float = 1.0, rows=ROLLOUT_ROWS) -> list[dict]:
    """Rule rollouts: env-steps per second and the split between simulator and planning
    (:data:`ROLLOUT_ROWS`), then the complex rule on 50 x 6000 steps x 7 sheep that ignore
    it (no episode ends early). ``seconds`` is ignored: each figure is one whole batch."""
    from herdflow.evaluate.runner import bench_rollout as run

    out = [run(_bench_map(name), method, episodes=episodes, max_steps=steps, n_sheep=sheep, fear=True)
           for name, method, episodes, steps, sheep in rows]
    return out + [run()]


def with_authors_figures(results: dict[str, list[dict]], authors: dict[str, float]) -> dict[str, list[dict]]:
    """Add the authors' C++ env-steps/s (measured by hand, one core, one episode at a time)
    and our ratio to every 7-sheep rollout row of a map in ``authors``."""
    for row in results.get("rollout", []):
        reference = authors.get(row.get("map"))
        if reference and row["name"].endswith("x7 sheep"):
            row["authors_cpp_steps_per_s"] = float(reference)
            row["x_authors_cpp"] = round(row["episode_steps_per_s"] / float(reference), 1)
    return results


def bench_env(seconds: float = 1.0) -> list[dict]:
    """Agent steps per second of herdflow/Herd-v0, single and vectorised."""
    from herdflow.env.bench import bench_env as run

    return run(seconds)


def bench_train(seconds: float = 1.0) -> list[dict]:
    """HerdDQN vs SB3 DQN agent steps per second while learning, and replay memory."""
    from herdflow.rl.bench import bench_train as run

    return run(seconds)


def bench_learned(seconds: float = 1.0) -> list[dict]:
    """Decisions per second of the learned shepherd in batched rollouts (E = 20 and 200)."""
    from herdflow.rl.bench import bench_learned_shepherd as run

    return run(seconds)


BENCHES: dict[str, Callable[[float], list[dict]]] = {
    "sim": bench_sim,
    "field": bench_field,
    "rollout": bench_rollout,
    "env": bench_env,
    "train": bench_train,
    "learned": bench_learned,
}


def run_benchmarks(only: list[str] | None = None, seconds: float = 1.0) -> dict[str, list[dict]]:
    """Run the named lists (all by default)."""
    from herdflow.errors import HerdflowError

    names = only or list(BENCHES)
    unknown = [n for n in names if n not in BENCHES]
    if unknown:
        raise HerdflowError(f"bench: --only: unknown list {unknown[0]!r} (known: {', '.join(BENCHES)})")
    return {name: BENCHES[name](seconds) for name in names}


# Shown in a table cell whose row has no figure for that column.
MISSING = "-"
# Floats at least this large (rates, steps per second) print with one decimal; smaller ones
# (milliseconds, ratios, gigabytes: rounded by their bench to 2 or 3 decimals) with up to
# SMALL_FLOAT_DECIMALS, so 0.75 and 0.79 do not both show as 0.8.
LARGE_FLOAT = 100.0
SMALL_FLOAT_DECIMALS = 3


def format_tables(results: dict[str, list[dict]]) -> str:
    """Plain-text tables, one per list.

    The rows of one list need not share their keys (the field list has build rows and an
    optimisation row): a list's columns are the union of its rows' keys, in the order they
    first appear, and a row without a column shows :data:`MISSING` there.

    :param results: list name -> its rows (flat dicts), as :func:`run_benchmarks` returns
    :return: the tables, one ``[name]`` block per non-empty list, blank lines between
    """
    blocks = []
    for name, rows in results.items():
        if not rows:
            continue
        # dict.fromkeys keeps first-seen order and drops repeats.
        keys = list(dict.fromkeys(k for row in rows for k in row))
        cells = [[_fmt(row[k]) if k in row else MISSING for k in keys] for row in rows]
        widths = [max(len(k), *(len(line[i]) for line in cells)) for i, k in enumerate(keys)]
        lines = [f"[{name}]", "  ".join(k.ljust(w) for k, w in zip(keys, widths)).rstrip()]
        lines += ["  ".join(c.rjust(w) for c, w in zip(line, widths)) for line in cells]
        blocks.append("\n".join(lines))
    return "\n\n".join(blocks)


def _fmt(value) -> str:
    """One cell: large floats with thousands separators and one decimal, small ones with up
    to :data:`SMALL_FLOAT_DECIMALS` (trailing zeros dropped, one kept), anything else as ``str``."""
    if isinstance(value, float):
        if abs(value) >= LARGE_FLOAT:
            return f"{value:,.1f}"
        text = f"{value:.{SMALL_FLOAT_DECIMALS}f}".rstrip("0")
        return text + "0" if text.endswith(".") else text
    return str(value)
