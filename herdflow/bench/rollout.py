"""``herdflow bench --only rollout``: rule rollouts, env-steps per second and where the time
goes (simulator, planning, resets).

The first rows are the comparison with the authors' C++ simulator (docs/benchmarks.md);
:func:`with_authors_figures` adds their figures to them.
"""

from __future__ import annotations

import time
from pathlib import Path

import yaml

from herdflow.errors import ParamsError
from herdflow.evaluate.runner import run_rollout
from herdflow.scenario import scenario_from_dict
from herdflow.scenario.layouts import lattice, pachinko
from herdflow.scenario.schema import Scenario
from herdflow.sim import Coefficients, SimParams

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


def bench_rollout(seconds: float = 1.0, rows=ROLLOUT_ROWS) -> list[dict]:
    """Rule rollouts: env-steps per second and the split between simulator and planning
    (:data:`ROLLOUT_ROWS`), then the complex rule on 50 x 6000 steps x 7 sheep that ignore
    it (no episode ends early).

    :param seconds: ignored: each figure is one whole batch
    :param rows: (map, rule, episodes, steps, sheep) of each row before the last
    :return: one row per entry of ``rows``, then the fear-0 row
    """
    out = [
        time_rollout(_bench_map(name), method, episodes=episodes, max_steps=steps, n_sheep=sheep, fear=True)
        for name, method, episodes, steps, sheep in rows
    ]
    return out + [time_rollout()]


def with_authors_figures(results: dict[str, list[dict]], authors: dict[str, float]) -> dict[str, list[dict]]:
    """Add the authors' C++ env-steps/s (measured by hand, one core, one episode at a time)
    and our ratio to every 7-sheep rollout row of a map in ``authors``.

    :param results: the lists' rows, as ``run_benchmarks`` returns them (changed in place)
    :param authors: map name -> the authors' env-steps per second
    :return: ``results``
    """
    for row in results.get("rollout", []):
        reference = authors.get(row.get("map"))
        if reference and row["name"].endswith("x7 sheep"):
            row["authors_cpp_steps_per_s"] = float(reference)
            row["x_authors_cpp"] = round(row["episode_steps_per_s"] / float(reference), 1)
    return results


def _bench_map(name: str) -> Scenario:
    """``lattice-goalN`` or ``pachinko-goalN`` as its layout."""
    family, goal = name.rsplit("-goal", 1)
    return (lattice if family == "lattice" else pachinko)(int(goal))


def time_rollout(
    scenario: Scenario | None = None,
    method: str = "complex-rule",
    episodes: int = 50,
    max_steps: int = 6000,
    n_sheep: int = 7,
    seed: int = 0,
    fear: bool = False,
    sim_params: SimParams | None = None,
    shepherd_params=None,
) -> dict:
    """Time one rollout batch and say where the time went: one row of the rollout list.

    With ``fear`` False the sheep ignore the shepherd, so no episode ends early: every one
    runs its full ``max_steps`` while the controller does all its per-step work, and the
    figure does not depend on how well the rule herds. With ``fear`` the rule herds for
    real (episodes end on success) and an env-step is one simulation step of one running
    episode, as the authors' simulator counts them.

    :param scenario: the map (default: a two-fence S-shaped corridor)
    :param method: the rule's name, as ``make_shepherd`` takes it
    :param episodes: episodes in the batch
    :param max_steps: simulation steps of each episode at most
    :param n_sheep: flock size
    :param seed: seed of the first episode
    :param fear: whether the sheep fear the shepherd
    :param sim_params: simulator settings (default: the paper's)
    :param shepherd_params: the rules' settings (default: ``ShepherdsParams()``)
    """
    from herdflow.shepherds import make_shepherd
    from herdflow.shepherds.params import ShepherdsParams

    if scenario is None:
        scenario = _bench_scenario()
    params = shepherd_params or ShepherdsParams()
    shepherd = make_shepherd(method, params)
    # Warm-up: compile the kernels outside the timed run.
    run_rollout(
        scenario,
        make_shepherd(method, params),
        episodes=2,
        seed=seed,
        n_sheep=n_sheep,
        max_steps=20,
        sim_params=sim_params,
        control_interval=params.control_interval,
    )
    cpu_before = time.process_time()
    result = run_rollout(
        scenario,
        shepherd,
        episodes=episodes,
        seed=seed,
        n_sheep=n_sheep,
        max_steps=max_steps,
        coefficients=None if fear else Coefficients(fear=0.0),
        sim_params=sim_params,
        control_interval=params.control_interval,
    )
    cpu_seconds = time.process_time() - cpu_before
    steps = sum(ep.steps for ep in result.episodes)
    split = result.seconds
    return {
        "name": f"rollout {method} {episodes}x{max_steps} steps x{n_sheep} sheep" + ("" if fear else " (fear 0)"),
        "map": scenario.name,
        "seconds": result.wall_seconds,
        # CPU time of the process (all threads): steadier than wall time on a shared machine.
        "cpu_seconds": cpu_seconds,
        "episode_steps_per_s": steps / result.wall_seconds,
        "episode_steps_per_cpu_s": steps / max(cpu_seconds, 1e-9),
        "episode_steps": steps,
        "simulation_s": split["simulation"],
        "planning_s": split["planning"],
        "reset_s": split["reset"],
        "planning_vs_simulation": round(split["planning"] / max(split["simulation"], 1e-9), 2),
        "success_rate": result.summary.success_rate,
    }


def _bench_scenario() -> Scenario:
    """A two-fence map (an S-shaped corridor), so roadmap routing and obstacle checks take part."""
    return scenario_from_dict(
        {
            "version": 1,
            "name": "bench-fences",
            "world": [50.0, 50.0],
            "obstacles": [
                {"polygon": [[0.0, 14.0], [36.0, 14.0], [36.0, 15.5], [0.0, 15.5]]},
                {"polygon": [[14.0, 30.0], [50.0, 30.0], [50.0, 31.5], [14.0, 31.5]]},
            ],
            "start": {"center": [8.0, 6.0], "radius": 3.0},
            "goal": {"center": [8.0, 42.0], "radius": 5.0},
        }
    )


def read_authors_figures(path: Path) -> dict[str, float]:
    """The ``env_steps_per_s`` of each map in the authors' figures file (``maps: {name:
    {env_steps_per_s: ...}}``, e.g. docs/authors-cpp.yaml).

    :raises ParamsError: a file that cannot be read, or a map without a positive rate
    """
    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as error:
        raise ParamsError(str(path), "file", f"cannot read: {error}") from error
    maps = data.get("maps") if isinstance(data, dict) else None
    if not isinstance(maps, dict):
        raise ParamsError(str(path), "maps", "expected a mapping of map name to figures")
    out = {}
    for name, figures in maps.items():
        rate = figures.get("env_steps_per_s") if isinstance(figures, dict) else None
        if isinstance(rate, bool) or not isinstance(rate, (int, float)) or rate <= 0:
            raise ParamsError(str(path), f"maps.{name}.env_steps_per_s", f"expected a positive number, got {rate!r}")
        out[str(name)] = float(rate)
    return out
