"""The batched rollout runner: K episodes of one controller as one simulator batch.

Episode k of a rollout with seed S uses seed S + k (spawn, noise, and nothing else), so
the same call always gives the same numbers, and any single episode can be replayed
alone. The controller acts every ``control_interval`` steps; the metrics are updated
after every simulation step. With ``record_every`` the batch is also traced for a Rerun
recording (:mod:`herdflow.record`) through the same per-step hook.

Finished episodes stay in the batch (the simulator skips them at no cost), but a
*memoryless* controller (``shepherd.memoryless``: its command depends on nothing but the
state it is given, as for the rules and field-flow) plans only for the episodes still
running: whenever at most ``compact_fraction`` of the episodes it plans for are still
running, it is reset on those alone. A long batch's cost then follows the episodes that
are left, not the batch size (a paper-scale perturbed cell: 200 episodes, most done in
under 2 000 of its 11 000 steps). The numbers are the same either way (tested).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from herdflow.env.stack import newest_frames
from herdflow.errors import HerdflowError
from herdflow.evaluate.metrics import Aggregate, EpisodeMetrics, MetricsAccumulator, aggregate
from herdflow.record import TraceCollector
from herdflow.scenario.schema import Scenario
from herdflow.shepherds.base import Shepherd, ShepherdCommand
from herdflow.sim import Coefficients, FlockSimulator, FlockState, SimParams

ProgressCallback = Callable[[int, int], None]
StepCallback = Callable[[FlockState], None]


@dataclass
class RolloutResult:
    """Everything one rollout produced.

    :param scenario: the scenario's name (the first one's, for mixed batches)
    :param method: the controller's name
    :param episodes: one record per episode, in seed order
    :param summary: the aggregates
    :param wall_seconds: how long the rollout took
    :param traces: one :class:`~herdflow.record.EpisodeTrace` per episode when the rollout
        was recorded (``record_every``), else None
    :param seconds: where the wall time went: ``reset`` (the simulator's and the
        controller's, roadmaps included), ``planning`` (the controller's ``act``),
        ``simulation`` (the simulator's steps), ``metrics`` (and callbacks)
    """

    scenario: str
    method: str
    episodes: list[EpisodeMetrics]
    summary: Aggregate
    wall_seconds: float
    traces: list | None = None
    seconds: dict[str, float] = field(default_factory=dict)


def run_rollout(
    scenarios: Scenario | Sequence[Scenario],
    shepherd: Shepherd,
    episodes: int,
    seed: int = 0,
    n_sheep: int | Sequence[int] = 7,
    coefficients: Coefficients | Sequence[Coefficients] | None = None,
    max_steps: int | None = None,
    sim_params: SimParams | None = None,
    control_interval: int = 1,
    progress: ProgressCallback | None = None,
    on_step: StepCallback | None = None,
    record_every: int = 0,
    compact_fraction: float = 0.5,
) -> RolloutResult:
    """Run ``episodes`` episodes of ``shepherd`` as one batch and measure them.

    :param scenarios: one scenario for every episode, or one per episode
    :param episodes: K, the batch size
    :param seed: S; episode k uses seed S + k
    :param n_sheep: sheep per episode (one number or one per episode)
    :param coefficients: behaviour coefficients (one set or one per episode; default the paper's)
    :param max_steps: episode limit in simulation steps (default: the scenario's)
    :param control_interval: simulation steps each command is held
    :param progress: called as ``progress(steps_done, total_steps)`` about every control step
    :param on_step: called with the batch right after reset and after every simulation step
        (e.g. a recording's ``TraceCollector.record``)
    :param record_every: trace the batch for a recording, one sample at most every this many
        simulation steps (the final step always); 0 records nothing. The traces come back
        in :attr:`RolloutResult.traces`
    :param compact_fraction: a memoryless controller is re-planned on the running episodes
        alone once at most this fraction of those it plans for still run (0: never; the
        results do not depend on it, only the time)
    :raises HerdflowError: on a non-positive episode count, sheep count or step limit
    """
    if episodes < 1:
        raise HerdflowError(f"episodes must be at least 1, got {episodes}")
    if np.any(np.asarray(n_sheep) < 1):
        raise HerdflowError(f"n_sheep must be at least 1, got {n_sheep}")
    if max_steps is not None and max_steps < 1:
        raise HerdflowError(f"max_steps must be at least 1, got {max_steps}")
    if control_interval < 1:
        raise HerdflowError(f"control interval must be at least 1, got {control_interval}")
    started = clock = time.perf_counter()
    seconds = dict.fromkeys(("reset", "planning", "simulation", "metrics"), 0.0)

    def lap(part: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        seconds[part] += now - clock
        clock = now

    sim_params = sim_params or SimParams()
    simulator = FlockSimulator(sim_params)
    seeds = [int(seed) + k for k in range(episodes)]
    state = simulator.reset(scenarios, seeds=seeds, n_sheep=n_sheep, coefficients=coefficients, max_steps=max_steps)
    shepherd.reset(state, seed=int(seed))
    lap("reset")
    metrics = MetricsAccumulator(state, sim_params.dt)
    collector = None
    if record_every:
        collector = TraceCollector(episodes, seeds=seeds, every=record_every)
        if hasattr(type(shepherd), "observations"):
            # A learned shepherd: record the newest frame of what it sees (agent/observation).
            def record(batch: FlockState) -> None:
                collector.record(batch, observation=newest_frames(shepherd.observations))

            on_step = _chain(record, on_step)
        else:
            on_step = _chain(collector.record, on_step)
    if on_step is not None:
        on_step(state)
    total = int(state.max_steps.max())
    compact = bool(getattr(shepherd, "memoryless", False)) and compact_fraction > 0
    planned = np.arange(state.n_episodes)  # the episodes the controller plans for
    while not state.done.all():
        if compact:
            running = np.flatnonzero(~state.done)
            if len(running) <= compact_fraction * len(planned):
                planned = running
                lap("metrics")
                shepherd.reset(state.take(planned), seed=int(seed))
                lap("reset")
        if len(planned) == state.n_episodes:
            command = shepherd.act(state)
        else:
            command = _scatter(shepherd.act(state.take(planned)), planned, state)
        lap("planning")
        for _ in range(control_interval):
            simulator.step(state, command.shepherd_force, command.external_force)
            lap("simulation")
            metrics.update(state)
            if on_step is not None:
                on_step(state)
            lap("metrics")
            if state.done.all():
                break
        if progress is not None:
            progress(int(state.step.max()), total)
    records = metrics.episodes(state, seeds)
    traces = collector.traces(state, termination=[ep.termination for ep in records]) if collector else None
    first = scenarios if isinstance(scenarios, Scenario) else scenarios[0]
    lap("metrics")
    return RolloutResult(
        first.name, shepherd.name, records, aggregate(records), time.perf_counter() - started, traces, seconds
    )


def _scatter(command: ShepherdCommand, planned: np.ndarray, state: FlockState) -> ShepherdCommand:
    """A command for the planned episodes, widened to the whole batch (zero elsewhere:
    those episodes are finished and the simulator does not move them)."""
    force = np.zeros((state.n_episodes, 2))
    force[planned] = command.shepherd_force
    external = None
    if command.external_force is not None:
        external = np.zeros(state.positions.shape)
        external[planned] = command.external_force
    return ShepherdCommand(force, external)


def _chain(first: StepCallback, second: StepCallback | None) -> StepCallback:
    """One step hook calling ``first`` then ``second`` (the caller's own hook, if any)."""
    if second is None:
        return first

    def both(state: FlockState) -> None:
        first(state)
        second(state)

    return both


def rollout_json(result: RolloutResult) -> dict:
    """The ``rollout --json`` document (docs/method.md), with the flock statistics (means
    over every episode, successes and failures alike; each run has its own)."""
    s = result.summary
    return {
        "scenario": result.scenario,
        "method": result.method,
        "episodes": s.episodes,
        "success_rate": s.success_rate,
        "success_ci95": [s.success_ci95[0], s.success_ci95[1]],
        "mean_completion_steps": s.mean_completion_steps,
        "mean_path_length_m": s.mean_path_length_m,
        "mean_max_radius_m": s.mean_max_radius_m,
        "mean_energy_per_s": s.mean_energy_per_s,
        "mean_flock_speed_mps": s.mean_flock_speed_mps,
        "mean_flock_radius_m": s.mean_flock_radius_m,
        "mean_shepherd_nearest_sheep_m": s.mean_shepherd_nearest_sheep_m,
        "runs": [ep.as_json() for ep in result.episodes],
    }
