"""``engine: ray`` on a real local Ray instance (two CPUs, one per module): the cells, the field
search and the training seeds give the local engine's numbers exactly; a worker killed in
the middle costs a retry, never a cell; a task's herdflow error is one line naming its cell."""

from __future__ import annotations

import os
import signal
import threading
import time
from dataclasses import replace
from pathlib import Path

import pytest
from conftest import make_scenario
from test_evaluate import _context, _tiny_cells
from test_learned import SHEEP, TINY, _dqn_cell
from test_train_seeds import inputs, same_weights, tiny_params, train_all, weights  # noqa: F401 (inputs: a fixture)

from herdflow.engine import EngineError, RayCluster, RayParams, init_options
from herdflow.evaluate.cells import run_cells
from herdflow.field.optimize import OptimizerParams, optimize_field
from herdflow.field.potential import FieldParams
from herdflow.loader import load_params
from herdflow.rl.runs import CHECKPOINTS, last_checkpoint

ray = pytest.importorskip("ray", reason="the Ray tests need the ray extra (make test installs it)")

REPO = Path(__file__).resolve().parents[1]
# The proc title of a Ray worker while it runs one of herdflow's tasks (herdflow.engine._task).
TASK_TITLE = b"ray::_task"


@pytest.fixture(scope="module")
def cluster():
    """One local Ray instance for the module (starting one costs seconds), used as a user's session."""
    ray.init(num_cpus=2, include_dashboard=False, **init_options())
    with RayCluster(RayParams()) as connected:
        yield connected
    ray.shutdown()


@pytest.fixture(scope="module")
def repo_params() -> dict:
    return load_params(REPO / "params.yaml")


def _same_cells(a: dict, b: dict) -> None:
    assert list(a) == list(b)
    for cell_id in a:
        assert a[cell_id].episodes == b[cell_id].episodes, cell_id
        assert a[cell_id].summary == b[cell_id].summary, cell_id


def test_cells_on_ray_give_the_local_engines_episodes(cluster, repo_params):
    cells = [
        *_tiny_cells(repo_params, methods=("complex-rule", "simple-rule"), episodes=9, max_steps=60),
        *_tiny_cells(repo_params, methods=("simple-rule",), experiments=("perturbed",), episodes=5, max_steps=40),
    ]
    context = _context(cells)
    finished: list[str] = []
    on_ray = run_cells(cells, context, progress=lambda cell, result: finished.append(cell.id), cluster=cluster)
    _same_cells(on_ray, run_cells(cells, context, workers=1))
    assert sorted(finished) == sorted(c.id for c in cells)


def test_a_dqn_cell_on_ray_plays_the_model_sent_through_the_object_store(cluster, tmp_path):
    from herdflow.env import HerdEnv
    from herdflow.rl.dqn import HerdDQN

    path = tmp_path / "model.zip"
    HerdDQN("NoisyCnnPolicy", HerdEnv.from_scenario(make_scenario(), n_sheep=SHEEP), **TINY).save(path)
    cell, context = _dqn_cell(path, episodes=8, max_steps=40)
    local = run_cells([cell], context, workers=1)
    moved = tmp_path / "elsewhere.zip"
    path.rename(moved)  # the workers read the bytes the driver sent, not the file
    on_ray = run_cells([cell], replace(context, model=str(moved)), cluster=cluster)
    _same_cells(on_ray, local)


def test_the_field_search_on_ray_gives_the_local_rows(cluster):
    settings = OptimizerParams(runs=3, beta_grid=(0.0, 1.0, 0.5), gamma_grid=(1.0, 11.0, 10.0), max_steps=120)
    scenario = make_scenario()
    local = optimize_field(scenario, settings, FieldParams())
    on_ray = optimize_field(scenario, settings, FieldParams(), cluster=cluster)
    assert [repr(r.as_dict()) for r in on_ray.rows] == [repr(r.as_dict()) for r in local.rows]  # nan == nan
    assert on_ray.best == local.best


def test_training_seeds_on_ray_give_the_local_weights(cluster, tmp_path, inputs):  # noqa: F811
    params = tiny_params()
    train_all(tmp_path / "local", inputs, params, models=["perturbed"], seeds=[0, 1])
    reported: list[str] = []
    rows = train_all(
        tmp_path / "ray",
        inputs,
        {**params, "engine": "ray"},
        models=["perturbed"],
        seeds=[0, 1],
        report=reported.append,
    )
    assert [(r["model"], r["seed"]) for r in rows] == [("perturbed", 0), ("perturbed", 1)]
    assert len(reported) == 2 and all(line.startswith("trained perturbed/seed-") for line in reported)
    for seed in (0, 1):
        run = f"perturbed/seed-{seed}"
        assert same_weights(weights(tmp_path / "ray" / run), weights(tmp_path / "local" / run)), run
        # The same run, byte for byte: its id leaves out where it ran, and its files hold no wall clock.
        for name in ("model.zip", "run.json", "train.json", "monitor.csv", "learning_curve.csv"):
            assert (tmp_path / "ray" / run / name).read_bytes() == (tmp_path / "local" / run / name).read_bytes(), name


def _task_processes() -> list[int]:
    """The Ray workers running one of herdflow's tasks now."""
    found = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/cmdline", "rb") as stream:
                    if stream.read().startswith(TASK_TITLE):
                        found.append(int(entry))
            except OSError:
                continue
    return found


def test_a_worker_killed_in_the_middle_costs_a_retry_not_a_cell(cluster, repo_params):
    cells = _tiny_cells(repo_params, methods=("complex-rule",), episodes=16, max_steps=400)
    context = _context(cells)
    local = run_cells(cells, context, workers=1)
    got: dict = {}
    runner = threading.Thread(target=lambda: got.update(run_cells(cells, context, cluster=cluster)))
    runner.start()
    killed = None
    deadline = time.monotonic() + 60
    while killed is None and runner.is_alive() and time.monotonic() < deadline:
        running = _task_processes()
        if running:
            killed = running[0]
            os.kill(killed, signal.SIGKILL)
        time.sleep(0.01)
    runner.join(120)
    assert killed is not None, "no task was caught running"
    _same_cells(got, local)


def test_a_tasks_herdflow_error_is_one_line_naming_its_cell(cluster, tmp_path):
    bad = tmp_path / "model.zip"
    bad.write_bytes(b"not a zip")
    cell, context = _dqn_cell(bad, episodes=4, max_steps=20)
    with pytest.raises(EngineError) as caught:
        run_cells([cell], context, cluster=cluster)
    message = str(caught.value)
    assert message.startswith(f"cell {cell.id} (episodes 0-3): {bad}: not a zip file"), message


@pytest.mark.slow  # a training run in fresh worker processes, twice (pytest -m slow): the suite's time limit
def test_a_training_seed_whose_worker_is_killed_resumes_from_its_checkpoint(cluster, tmp_path, inputs):  # noqa: F811
    params = {**tiny_params(checkpoint_every=32, eval_every=100_000, timesteps=160), "engine": "ray"}
    folder = tmp_path / "models" / "perturbed" / "seed-0"
    rows: list = []
    runner = threading.Thread(
        target=lambda: rows.extend(train_all(tmp_path / "models", inputs, params, models=["perturbed"]))
    )
    runner.start()
    deadline = time.monotonic() + 120
    while runner.is_alive() and time.monotonic() < deadline and last_checkpoint(folder / CHECKPOINTS) is None:
        time.sleep(0.01)
    first = last_checkpoint(folder / CHECKPOINTS)
    before = first.stat().st_ino
    running = _task_processes()
    assert running and runner.is_alive(), "the run ended before a worker could be killed"
    os.kill(running[0], signal.SIGKILL)
    runner.join(180)
    assert [row["timesteps"] for row in rows] == [160]
    # The retry went on from the checkpoints of its first attempt (a fresh start would have removed them).
    assert first.stat().st_ino == before


@pytest.mark.slow  # a training run in fresh worker processes, twice (pytest -m slow): the suite's time limit
def test_a_signal_stops_every_run_on_ray_with_its_checkpoint(cluster, tmp_path, inputs):  # noqa: F811
    from herdflow.rl.runs import StopSignals

    params = {**tiny_params(checkpoint_every=32, eval_every=100_000, timesteps=1_000_000), "engine": "ray"}
    folders = [tmp_path / "models" / "perturbed" / f"seed-{seed}" for seed in (0, 1)]

    def signal_once_both_have_a_checkpoint() -> None:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not all(last_checkpoint(f / CHECKPOINTS) for f in folders):
            time.sleep(0.01)
        if all(last_checkpoint(f / CHECKPOINTS) for f in folders):
            os.kill(os.getpid(), signal.SIGTERM)  # the command's handler (this thread is not the main one)

    stop = StopSignals()
    threading.Thread(target=signal_once_both_have_a_checkpoint, daemon=True).start()
    rows = train_all(tmp_path / "models", inputs, params, models=["perturbed"], seeds=[0, 1], stop=stop)
    assert stop.name == "SIGTERM"
    assert [(row["seed"], row["stopped_by"]) for row in rows] == [(0, "interrupt"), (1, "interrupt")]
    assert all((tmp_path / "models" / row["last_checkpoint"]).is_file() for row in rows)
