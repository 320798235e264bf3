"""Episode metrics, aggregates, the batched runner and the ``herdflow rollout`` command."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from conftest import make_scenario, run_main

from herdflow.evaluate import EpisodeMetrics, MetricsAccumulator, aggregate, rollout_json, run_rollout, wilson_interval
from herdflow.scenario import save_scenario
from herdflow.shepherds import ComplexRule
from herdflow.sim import SUCCESS, FlockSimulator, SimParams

FLOCK_KEYS = {"mean_flock_speed_mps", "mean_flock_radius_m", "mean_shepherd_nearest_sheep_m"}
RUN_KEYS = {"seed", "success", "steps", "path_length_m", "max_radius_m", "energy_per_s", "termination", *FLOCK_KEYS}
TOP_KEYS = {
    "scenario",
    "method",
    "episodes",
    "success_rate",
    "success_ci95",
    "mean_completion_steps",
    "mean_path_length_m",
    "mean_max_radius_m",
    "mean_energy_per_s",
    "runs",
    *FLOCK_KEYS,
}


def test_wilson_interval_matches_a_hand_computation():
    # 8 successes in 10 trials, z = 1.96: p = 0.8, z^2 = 3.8416,
    # centre = (0.8 + 3.8416/20) / (1 + 3.8416/10) = 0.99208 / 1.38416 = 0.716738
    # half   = 1.96 * sqrt(0.8*0.2/10 + 3.8416/400) / 1.38416 = 1.96 * 0.160012 / 1.38416 = 0.226579
    lo, hi = wilson_interval(8, 10, z=1.96)
    assert lo == pytest.approx(0.716738 - 0.226579, abs=1e-5)
    assert hi == pytest.approx(0.716738 + 0.226579, abs=1e-5)
    # The default z is the exact 97.5 % normal quantile; the bounds move only slightly.
    assert wilson_interval(8, 10) == pytest.approx((0.490162, 0.943318), abs=1e-5)


def test_wilson_interval_edges():
    z2 = 1.96**2
    lo, hi = wilson_interval(0, 10, z=1.96)
    assert lo == 0.0 and hi == pytest.approx(z2 / (10 + z2))
    lo, hi = wilson_interval(10, 10, z=1.96)
    assert hi == 1.0 and lo == pytest.approx(10 / (10 + z2))
    assert wilson_interval(0, 0) == (0.0, 1.0)


def _episode(seed, success, steps, path=10.0, radius=2.0, speed=0.5, mean_radius=1.5, nearest=4.0):
    return EpisodeMetrics(
        seed,
        success,
        steps,
        path,
        radius,
        path / (steps * 0.05),
        "success" if success else "timeout",
        speed,
        mean_radius,
        nearest,
    )


def test_aggregate_averages_over_successes_only():
    episodes = [
        _episode(0, True, 100, path=10.0, radius=2.0),
        _episode(1, True, 300, path=30.0, radius=4.0),
        _episode(2, False, 6000, path=500.0, radius=20.0),
    ]
    summary = aggregate(episodes)
    assert summary.success_rate == pytest.approx(2 / 3)
    assert summary.success_ci95 == wilson_interval(2, 3)
    assert summary.mean_completion_steps == 200 and summary.std_completion_steps == 100
    assert summary.mean_path_length_m == 20.0
    assert summary.mean_max_radius_m == 3.0
    assert summary.mean_energy_per_s == pytest.approx(2.0)


def test_aggregate_averages_flock_statistics_over_all_episodes():
    episodes = [
        _episode(0, True, 100, speed=1.0, mean_radius=2.0, nearest=3.0),
        _episode(1, False, 6000, speed=4.0, mean_radius=5.0, nearest=9.0),
    ]
    summary = aggregate(episodes)
    # The failure counts too: (1 + 4) / 2, not the success's 1.
    assert summary.mean_flock_speed_mps == pytest.approx(2.5)
    assert summary.mean_flock_radius_m == pytest.approx(3.5)
    assert summary.mean_shepherd_nearest_sheep_m == pytest.approx(6.0)


def test_aggregate_without_successes_has_no_means():
    summary = aggregate([_episode(0, False, 50)])
    assert summary.success_rate == 0.0
    assert summary.mean_completion_steps is None and summary.std_path_length_m is None
    assert summary.mean_flock_radius_m == pytest.approx(1.5)  # over all episodes: still there


def test_accumulator_sums_the_shepherd_path_and_stops_when_done():
    sim = FlockSimulator(SimParams())
    state = sim.reset(make_scenario(), seeds=[0, 1], n_sheep=3)
    metrics = MetricsAccumulator(state, dt=0.05)
    start = state.shepherd_position.copy()
    for k in range(1, 5):
        state.shepherd_position[:] = start + [3.0 * k, 4.0 * k]  # 5 m per step
        state.step[:] = k
        if k == 2:
            state.status[1] = 1  # episode 1 succeeds at step 2
        metrics.update(state)
    assert metrics.path_length == pytest.approx([20.0, 10.0])
    records = metrics.episodes(state, [0, 1])
    assert records[1].termination == "success" and records[0].termination == "running"
    assert records[0].energy_per_s == pytest.approx(20.0 / (4 * 0.05))


def test_accumulator_flock_statistics_of_a_hand_made_batch():
    dt = 0.05
    sim = FlockSimulator(SimParams())
    # Episode 1 has 2 live sheep and one padding slot, which must be ignored everywhere.
    state = sim.reset(make_scenario(), seeds=[0, 1], n_sheep=[3, 2])
    assert not state.alive[1, 2]
    # Episode 0: a still flock, centre (12, 10), radius 2; the shepherd 10 m from the middle sheep.
    still = np.array([[10.0, 10.0], [14.0, 10.0], [12.0, 10.0]])
    # Episode 1: centre (20, 23), radius 3, moving 0.5 m per step; the shepherd 5 m behind
    # the first sheep, and the padding slot on the shepherd (distance 0 if it counted).
    moving = np.array([[20.0, 20.0], [20.0, 26.0]])
    behind = np.array([0.0, -5.0])
    per_step = np.array([0.3, 0.4])

    def place(k: int) -> None:
        state.positions[0] = still
        state.shepherd_position[0] = [12.0, 20.0]
        state.positions[1, :2] = moving + k * per_step
        state.shepherd_position[1] = moving[0] + k * per_step + behind
        state.positions[1, 2] = state.shepherd_position[1]

    place(0)
    metrics = MetricsAccumulator(state, dt=dt)
    for k in range(1, 5):
        place(k)
        if k > 2:  # after its end, episode 1 jumps: nothing of it may count
            state.positions[1, :2] += 100.0
        state.step[:] = k
        if k == 2:
            state.status[1] = SUCCESS  # episode 1 ends at step 2
        metrics.update(state)
    assert list(metrics.counted_steps) == [4, 2]
    still_run, moving_run = metrics.episodes(state, [0, 1])
    assert still_run.mean_flock_speed_mps == 0.0
    assert still_run.mean_flock_radius_m == pytest.approx(2.0)
    assert still_run.mean_shepherd_nearest_sheep_m == pytest.approx(10.0)
    assert moving_run.mean_flock_speed_mps == pytest.approx(0.5 / dt)
    assert moving_run.mean_flock_radius_m == pytest.approx(3.0)
    assert moving_run.mean_shepherd_nearest_sheep_m == pytest.approx(5.0)


def test_runner_uses_consecutive_seeds_and_the_documented_json():
    result = run_rollout(make_scenario(), ComplexRule(), episodes=3, seed=5, n_sheep=4, max_steps=60)
    document = rollout_json(result)
    assert set(document) == TOP_KEYS
    assert [run["seed"] for run in document["runs"]] == [5, 6, 7]
    assert all(set(run) == RUN_KEYS for run in document["runs"])
    assert all(run["termination"] == "timeout" and run["steps"] == 60 for run in document["runs"])
    assert document["mean_completion_steps"] is None
    assert all(math.isfinite(run["path_length_m"]) and run["path_length_m"] > 0 for run in document["runs"])
    for run in document["runs"]:
        assert all(math.isfinite(run[key]) and run[key] >= 0 for key in FLOCK_KEYS)
        assert run["mean_flock_radius_m"] <= run["max_radius_m"] + 1e-9  # a mean never exceeds the max
    # Every run timed out, yet the flock statistics are averaged (over all runs, not successes).
    for key in FLOCK_KEYS:
        assert document[key] == pytest.approx(np.mean([run[key] for run in document["runs"]]))
    json.dumps(document)  # plain JSON types only


# --- the command line -------------------------------------------------------------------


def _invoke(args):
    from typer.testing import CliRunner

    from stages.cli import app

    return CliRunner().invoke(app, args)


@pytest.fixture
def scenario_file(tmp_path):
    path = tmp_path / "fence.yaml"
    save_scenario(make_scenario(), path)
    return path


def test_identical_seeds_give_identical_json(tmp_path, scenario_file):
    outputs = []
    for name, seed in (("a", "3"), ("b", "3"), ("c", "4")):
        out = tmp_path / f"{name}.json"
        result = _invoke(
            [
                "rollout",
                str(scenario_file),
                "--method",
                "complex-rule",
                "--episodes",
                "3",
                "--seed",
                seed,
                "--max-steps",
                "150",
                "--sheep",
                "5",
                "--json",
                str(out),
            ]
        )
        assert result.exit_code == 0, result.output
        assert "success rate" in result.output and "flock speed (m/s)" in result.output
        outputs.append(out.read_bytes())
    assert outputs[0] == outputs[1]
    assert outputs[0] != outputs[2]
    document = json.loads(outputs[0])
    assert set(document) == TOP_KEYS
    assert document["method"] == "complex-rule" and document["episodes"] == 3
    assert [run["seed"] for run in document["runs"]] == [3, 4, 5]


def test_field_flow_rollout_has_no_shepherd(tmp_path, scenario_file):
    out = tmp_path / "flow.json"
    result = _invoke(
        [
            "rollout",
            str(scenario_file),
            "--method",
            "field-flow",
            "--episodes",
            "2",
            "--max-steps",
            "100",
            "--json",
            str(out),
        ]
    )
    assert result.exit_code == 0, result.output
    document = json.loads(out.read_text())
    assert document["method"] == "field-flow"
    assert all(run["path_length_m"] == 0.0 for run in document["runs"])


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--method", "dqn"], "trained model"),
        (["--method", "complex-rule", "--record", "out.txt"], "--record"),
        (["--method", "wolf"], "unknown method"),
        (["--method", "strombom", "--episodes", "0"], "--episodes"),
        (["--method", "strombom", "--sheep", "0"], "--sheep"),
        (["--method", "strombom", "--model", "m.zip"], "--model"),
    ],
)
def test_unsupported_or_bad_options_are_one_line_exit_2(tmp_path, scenario_file, monkeypatch, capsys, extra, message):
    out = tmp_path / "never.json"
    code, _out, err = run_main(["rollout", str(scenario_file), *extra, "--json", str(out)], monkeypatch, capsys)
    assert code == 2
    assert err.startswith("error: ") and len(err.strip().splitlines()) == 1 and message in err
    assert not out.exists()


def test_invalid_scenario_is_one_line_exit_2_nothing_written(tmp_path, monkeypatch, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("version: 1\nname: x\nworld: [50, 50]\nobstacles: []\nstart: {center: [5, 5], radius: 1}\n")
    out = tmp_path / "never.json"
    code, _out, err = run_main(
        ["rollout", str(bad), "--method", "complex-rule", "--json", str(out)], monkeypatch, capsys
    )
    assert code == 2 and err.startswith(f"error: {bad}: ") and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_bench_rollout_reports_a_row():
    from herdflow.bench.rollout import time_rollout

    row = time_rollout(episodes=2, max_steps=50, n_sheep=3)
    assert row["episode_steps"] == 100 and row["seconds"] > 0
    assert np.isfinite(row["episode_steps_per_s"])
    # Where the time went: simulator and planning are both measured, and within the whole.
    assert row["simulation_s"] > 0 and row["planning_s"] > 0
    assert row["simulation_s"] + row["planning_s"] + row["reset_s"] <= row["seconds"] + 1e-6


def test_bench_rollout_list_compares_with_the_authors_figures(tmp_path, monkeypatch, capsys):
    from herdflow import bench
    from herdflow.bench.rollout import bench_rollout

    small_rows = (("lattice-goal5", "simple-rule", 2, 30, 7), ("pachinko-goal1", "complex-rule", 2, 30, 4))
    # Small rows; the list's last row (fear 0, not compared with the authors) is dropped.
    monkeypatch.setattr(
        bench, "BENCHES", {**bench.BENCHES, "rollout": lambda seconds: bench_rollout(seconds, rows=small_rows)[:-1]}
    )
    figures = tmp_path / "authors.yaml"
    figures.write_text("maps:\n  lattice-goal5: {env_steps_per_s: 1000}\n  pachinko-goal1: {env_steps_per_s: 100}\n")
    out = tmp_path / "bench.json"
    code, _out, err = run_main(
        ["bench", "--only", "rollout", "--authors", str(figures), "--json", str(out)], monkeypatch, capsys
    )
    assert code == 0, err
    rows = json.loads(out.read_text())["rollout"]
    lattice, pachinko = rows
    assert lattice["map"] == "lattice-goal5" and lattice["authors_cpp_steps_per_s"] == 1000.0
    assert lattice["x_authors_cpp"] == pytest.approx(lattice["episode_steps_per_s"] / 1000.0, abs=0.06)
    # Only rows of the authors' setting (7 sheep) are compared.
    assert "x_authors_cpp" not in pachinko


def test_bench_authors_figures_file_errors_name_the_field(tmp_path, monkeypatch, capsys):
    figures = tmp_path / "authors.yaml"
    figures.write_text("maps:\n  lattice-goal5: {env_steps_per_s: -3}\n")
    code, _out, err = run_main(["bench", "--only", "rollout", "--authors", str(figures)], monkeypatch, capsys)
    assert code == 2 and "maps.lattice-goal5.env_steps_per_s" in err and len(err.strip().splitlines()) == 1
