"""A probe of docs/learning.md: where do a method's failed held-out episodes leave the flock?

    PYTHONPATH=. python experiments/stuck_flocks.py [--params params.yaml]
        [--model data/models/perturbed/seed-0/model.zip]
        [--method dqn] [--cell perturbed-0gap-7sheep-dqn]

Runs one perturbed cell of the evaluation (the evaluate stage's episodes: the same maps,
seeds and coefficients) and prints, every 1 000 simulation steps, the distance from the
flock centre to the goal centre of each episode that fails, then how many sheep of those
episodes ended inside the goal and the flock's final radius (the largest distance of a
sheep from the centre). Run it from the repository root after `dvc repro`.
"""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

import numpy as np

from herdflow.evaluate.cells import CellWorker
from herdflow.evaluate.runner import run_rollout
from herdflow.evaluate.suites import select_cells
from herdflow.params import read_params
from stages.evaluate import load_inputs

SNAPSHOT_EVERY = 1000  # simulation steps between two snapshots


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--params", type=Path, default=Path("params.yaml"))
    parser.add_argument("--model", default="data/models/perturbed/seed-0/model.zip")  # its first seed
    parser.add_argument("--method", default="dqn")
    parser.add_argument("--cell", default=None, help="default: perturbed-0gap-7sheep-METHOD")
    parser.add_argument("--scenarios", type=Path, default=Path("data/scenarios"))
    parser.add_argument("--fields", type=Path, default=Path("data/fields"))
    args = parser.parse_args()
    settings = read_params(args.params)
    cell_id = args.cell or f"perturbed-0gap-7sheep-{args.method}"
    cells, _ = select_cells(settings.eval, settings.behaviour, "perturbed", args.method, cell_id)
    cell = cells[0]
    context = replace(
        load_inputs(cells, settings, args.scenarios, args.fields),
        model=args.model,
        env_params=settings.env,
    )
    worker = CellWorker(context)
    snapshots = []

    def snapshot(state) -> None:
        if state.step.max() % SNAPSHOT_EVERY == 0:
            sheep = np.where(state.alive[..., None], state.positions, np.nan)
            centre = np.nanmean(sheep, axis=1)
            to_goal = np.linalg.norm(centre - state.goal_center, axis=1)
            in_goal = (np.linalg.norm(sheep - state.goal_center[:, None], axis=2) < state.goal_radius[:, None]).sum(1)
            radius = np.nanmax(np.linalg.norm(sheep - centre[:, None], axis=2), axis=1)
            snapshots.append((int(state.step.max()), to_goal, in_goal, radius))

    episodes = cell.episodes
    result = run_rollout(
        worker._scenarios(cell, 0, episodes),
        worker._controller(cell),
        episodes=episodes,
        seed=cell.seed,
        n_sheep=cell.sheep,
        coefficients=cell.draw_coefficients()[:episodes],
        max_steps=cell.max_steps,
        sim_params=context.sim_params,
        control_interval=context.shepherd_params.control_interval,
        on_step=snapshot,
    )
    failed = ~np.array([episode.success for episode in result.episodes])
    print(f"{cell.id}: {episodes - failed.sum()} of {episodes} won")
    for step, to_goal, _, _ in snapshots:
        distances = " ".join(f"{d:.0f}" for d in to_goal[failed])
        median = np.median(to_goal[failed])
        print(f"step {step}: failed episodes' flock centre to goal, m: median {median:.1f} [{distances}]")
    if snapshots:
        _, _, in_goal, radius = snapshots[-1]
        print("sheep in the goal at the end (failed):", in_goal[failed].tolist())
        print("flock radius at the end (failed), m:", np.round(radius[failed], 1).tolist())


if __name__ == "__main__":
    main()
