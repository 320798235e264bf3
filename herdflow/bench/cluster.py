"""``herdflow bench --only cluster``: what the Ray engine costs on this machine.

For a local Ray instance of 1 and of 2 CPUs: the seconds to start it (``ray.init`` and the
first task's round trip, which starts a worker process), the milliseconds each task adds
(a task that does nothing, its shared object already on the node), and an evaluation slice
(complex-rule cells of the perturbed family, the same episodes) on the cluster beside the
local engine's one and two worker processes. docs/cluster.md has the end-to-end figures of
whole commands.
"""

from __future__ import annotations

import time
from dataclasses import replace

from herdflow.engine import RayCluster, RayParams, init_options
from herdflow.evaluate.suites import build_cells
from herdflow.params import read_params

# Tasks timed for the per-task overhead, per second of --seconds (at least 20).
TASKS_PER_SECOND = 50
# Episodes of each evaluation cell per second of --seconds (at least 4), and its step limit.
EPISODES_PER_SECOND = 4
SLICE_MAX_STEPS = 1500


def _nothing(shared: object, key: str, item: int) -> int:
    """A task that does nothing: the overhead of one."""
    return item


def _slice(episodes: int):
    """The perturbed complex-rule cells of 7 sheep (0-3 gaps), ``episodes`` each, and their context."""
    from herdflow.evaluate.cells import CellContext

    params = read_params()
    config = params.eval
    settings = {e: replace(s, episodes=episodes, max_steps=SLICE_MAX_STEPS) for e, s in config.settings.items()}
    cells = [
        c
        for c in build_cells(
            replace(config, settings=settings), params.behaviour, experiments=["perturbed"], methods=["complex-rule"]
        )
        if c.sheep == 7
    ]
    scenarios = params.scenarios
    return cells, CellContext(params.sim, params.shepherds, {}, {}, scenarios.perturbation, scenarios.geometry)


def _timed(run) -> float:
    started = time.perf_counter()
    run()
    return time.perf_counter() - started


def bench_cluster(seconds: float = 1.0) -> list[dict]:
    """Rows: per CPU count, the session start, the per-task overhead and the evaluation slice
    on Ray; then the slice on the local engine with one and two processes.

    :param seconds: scales the tasks timed (:data:`TASKS_PER_SECOND`) and the slice's episodes
        (:data:`EPISODES_PER_SECOND`)
    :return: the rows, or one row saying that ray is not installed
    """
    try:
        import ray
    except ImportError:
        return [{"what": "ray", "note": "not installed: pip install -e '.[ray]'"}]
    from herdflow.evaluate.cells import run_cells

    tasks = max(20, int(TASKS_PER_SECOND * seconds))
    cells, context = _slice(max(4, int(EPISODES_PER_SECOND * seconds)))
    episodes = sum(c.episodes for c in cells)
    rows = []
    if ray.is_initialized():
        ray.shutdown()
    for cpus in (1, 2):
        started = time.perf_counter()
        ray.init(num_cpus=cpus, include_dashboard=False, **init_options())
        with RayCluster(RayParams()) as cluster:
            list(cluster.map(_nothing, None, list(range(cpus)), labels=["warm-up"] * cpus))
            start_s = time.perf_counter() - started
            task_s = _timed(lambda: list(cluster.map(_nothing, None, list(range(tasks)), labels=["task"] * tasks)))
            run_cells(cells[:1], context, cluster=cluster)  # warm-up: the workers' imports and kernels
            slice_s = _timed(lambda: run_cells(cells, context, cluster=cluster))
        ray.shutdown()
        rows.append(
            {
                "engine": "ray",
                "cpus": cpus,
                "session_start_s": round(start_s, 2),
                "task_overhead_ms": round(1000 * task_s / tasks, 2),
                "slice_episodes": episodes,
                "slice_s": round(slice_s, 2),
                "episodes_per_s": round(episodes / slice_s, 2),
            }
        )
    run_cells(cells[:1], context, workers=1)  # warm-up: this process's kernels
    for workers in (1, 2):  # two: the time includes starting the worker processes, as a stage's does
        slice_s = _timed(lambda: run_cells(cells, context, workers=workers))
        rows.append(
            {
                "engine": "local",
                "cpus": workers,
                "slice_episodes": episodes,
                "slice_s": round(slice_s, 2),
                "episodes_per_s": round(episodes / slice_s, 2),
            }
        )
    return rows
