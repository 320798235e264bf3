"""A stage run twice on the same inputs writes the same bytes (so a re-run leaves ``dvc.lock``
as it was); its wall-clock figures go to the ``--timings`` folder instead.

Every case runs the real command line (``stages.cli.main``) on tiny params, twice into two
folders, and compares every file the stage wrote, byte for byte.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import yaml
from conftest import make_scenario
from test_evaluate import _cell_document
from test_rl import _tiny_train_params

from herdflow.scenario import save_scenario
from stages import cli

REPO_PARAMS = Path(__file__).resolve().parents[1] / "params.yaml"


def herdflow(args: list, monkeypatch, capsys) -> str:
    """Run ``herdflow ARGS``; what it printed on stdout and stderr (it must succeed)."""
    monkeypatch.setattr(sys, "argv", ["herdflow", *map(str, args)])
    with pytest.raises(SystemExit) as info:
        cli.main()
    captured = capsys.readouterr()
    assert info.value.code == 0, captured.err
    return captured.out + captured.err


def files_of(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` (hidden ones too) and its bytes."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def assert_same_files(first: Path, second: Path) -> None:
    a, b = files_of(first), files_of(second)
    assert sorted(a) == sorted(b)
    assert [name for name in a if a[name] != b[name]] == []


def tiny_params(path: Path) -> Path:
    """The repository's params with a one-map scenario set, a tiny field search and cells of
    two 200-step episodes, recordings off (their bytes are not reproducible: docs/recordings.md)."""
    params = yaml.safe_load(REPO_PARAMS.read_text())
    params["scenarios"].update(
        {"lattice_goals": [1], "pachinko_goals": [], "three_layer_gaps": [], "perturbed_per_variant": 0}
    )
    params["field"]["optimize"].update(
        {
            "runs": 1,
            "beta_grid": [0.0, 1.0, 1.0],
            "gamma_grid": [1.0, 6.0, 5.0],
            "delta_grid": [0.0, 1.0, 1.0],
            "max_steps": 60,
            "workers": 1,
        }
    )
    e = params["eval"]
    e.update({"scale": "laptop", "workers": 1})
    e["lattice"].update({"values": [1], "episodes": 2, "max_steps": 200})
    params["record"]["evaluate"] = False
    params["report"]["screenshots"] = False
    path.write_text(yaml.safe_dump(params))
    return path


@pytest.fixture(scope="module")
def params_file(tmp_path_factory) -> Path:
    return tiny_params(tmp_path_factory.mktemp("params") / "params.yaml")


@pytest.fixture(scope="module")
def scenarios(tmp_path_factory, params_file) -> Path:
    out = tmp_path_factory.mktemp("stage") / "scenarios"
    mp = pytest.MonkeyPatch()
    try:
        mp.setattr(sys, "argv", ["herdflow", "scenarios", "generate", "--params", str(params_file), "--out", str(out)])
        with pytest.raises(SystemExit) as info:
            cli.main()
        assert info.value.code == 0
    finally:
        mp.undo()
    return out


def test_scenarios_are_identical_on_rerun(tmp_path, params_file, scenarios, monkeypatch, capsys):
    again = tmp_path / "scenarios"
    herdflow(["scenarios", "generate", "--params", params_file, "--out", again], monkeypatch, capsys)
    assert_same_files(scenarios, again)


def test_field_outputs_are_identical_on_rerun_and_the_seconds_go_to_timings(tmp_path, params_file, monkeypatch, capsys):
    scenario = tmp_path / "map.yaml"
    save_scenario(make_scenario(), scenario)
    lines = []
    for run in ("first", "second"):
        args = ["field", "optimize", scenario, "--params", params_file, "--out", tmp_path / run / "field"]
        lines.append(herdflow([*args, "--quiet", "--timings", tmp_path / run / "timings"], monkeypatch, capsys))
    assert_same_files(tmp_path / "first" / "field", tmp_path / "second" / "field")
    assert "seconds" not in json.loads((tmp_path / "first" / "field" / "field.json").read_text())
    timings = json.loads((tmp_path / "first" / "timings" / "field" / "field.json").read_text())
    assert timings["scenario"] == "test-fence" and isinstance(timings["seconds"], float)
    assert f"in {timings['seconds']:.1f} s" in lines[0]  # the command line still says how long


def test_evaluate_cells_are_identical_on_rerun_and_their_seconds_go_to_timings(
    tmp_path, params_file, scenarios, monkeypatch, capsys
):
    for run in ("first", "second"):
        args = ["evaluate", "--params", params_file, "--out", tmp_path / run / "eval", "--scenarios", scenarios]
        args += ["--group", "lattice", "--method", "simple-rule", "--timings", tmp_path / run / "timings"]
        herdflow(args, monkeypatch, capsys)
    assert_same_files(tmp_path / "first" / "eval", tmp_path / "second" / "eval")
    cell = json.loads((tmp_path / "first/eval/lattice-simple-rule/cells/lattice-goal1-simple-rule.json").read_text())
    assert not {"worker_seconds", "cpu_seconds"} & set(cell)
    timings = json.loads((tmp_path / "first/timings/evaluate/lattice-simple-rule.json").read_text())
    assert set(timings["cells"]["lattice-goal1-simple-rule"]) == {"worker_seconds", "cpu_seconds"}


def test_evaluate_with_recordings_leaves_every_tracked_file_identical_and_the_recordings_in_their_folder(
    tmp_path, params_file, scenarios, monkeypatch, capsys
):
    params = yaml.safe_load(params_file.read_text())
    params["record"]["evaluate"] = True
    recording = tmp_path / "params.yaml"
    recording.write_text(yaml.safe_dump(params))
    for run in ("first", "second"):
        args = ["evaluate", "--params", recording, "--out", tmp_path / run / "eval", "--scenarios", scenarios]
        args += ["--group", "lattice", "--method", "simple-rule", "--recordings", tmp_path / run / "recordings"]
        herdflow(args, monkeypatch, capsys)
    assert_same_files(tmp_path / "first" / "eval", tmp_path / "second" / "eval")
    assert not list((tmp_path / "first" / "eval").rglob("*.rrd"))
    assert not (tmp_path / "first/eval/lattice-simple-rule/recordings").exists()
    for run in ("first", "second"):
        recorded = sorted(p.relative_to(tmp_path / run) for p in (tmp_path / run).rglob("*.rrd"))
        assert recorded == [Path("recordings/lattice-simple-rule/lattice-goal1-simple-rule.rrd")]


def test_a_training_run_with_recordings_is_identical_on_rerun_and_its_recordings_go_to_their_folder(tmp_path):
    from herdflow.record import RecordParams
    from herdflow.training.run import train

    params = _tiny_train_params(max_steps=20, budget_s=None, expert="none", learning_starts=8, eval_every=16)
    stale = tmp_path / "first" / "recordings" / "eval-000999999.rrd"  # an earlier run's, in the same folder
    stale.parent.mkdir(parents=True)
    stale.write_bytes(b"an earlier run's recording")
    for run in ("first", "second"):
        folder = tmp_path / run
        train(
            params,
            folder / "run",
            device="cpu",
            progress=False,
            record=RecordParams(),
            recordings=folder / "recordings",
        )
    assert_same_files(tmp_path / "first" / "run", tmp_path / "second" / "run")
    assert not list((tmp_path / "first" / "run").rglob("*.rrd"))
    names = sorted(p.name for p in (tmp_path / "first" / "recordings").iterdir())
    assert names == sorted(p.name for p in (tmp_path / "second" / "recordings").iterdir())
    assert names and stale.name not in names and all(n.startswith("eval-") and n.endswith(".rrd") for n in names)


def test_report_is_identical_on_rerun_and_holds_no_rollout_time(tmp_path, params_file, monkeypatch, capsys):
    eval_dir = tmp_path / "eval"
    for d in [_cell_document("lattice", "simple-rule", "lattice-goal1", "goal", 1, 7, 0.5)]:
        d = {k: v for k, v in d.items() if k not in ("worker_seconds", "cpu_seconds")}
        (eval_dir / "lattice-simple-rule" / "cells").mkdir(parents=True)
        (eval_dir / "lattice-simple-rule" / "cells" / f"{d['cell']}.json").write_text(json.dumps(d))
    timings = tmp_path / "timings"
    (timings / "evaluate").mkdir(parents=True)
    cells = {"lattice-goal1-simple-rule": {"worker_seconds": 90.0, "cpu_seconds": 60.0}}
    (timings / "evaluate" / "lattice-simple-rule.json").write_text(json.dumps({"cells": cells}))
    lines = []
    for run in ("first", "second"):
        args = ["report", "--eval", eval_dir, "--params", params_file, "--out", tmp_path / run, "--timings", timings]
        lines.append(herdflow(args, monkeypatch, capsys))
    assert_same_files(tmp_path / "first", tmp_path / "second")
    assert "worker-minutes" not in (tmp_path / "first" / "report.md").read_text()
    assert json.loads((timings / "report.json").read_text())["worker_seconds"] == 90.0
    assert "1.5 worker-minutes of rollouts" in lines[0]


def test_a_training_run_is_identical_on_rerun_and_its_wall_time_goes_to_timings(tmp_path):
    """Run id, checkpoints, models, logs, monitor and curves: the same bytes; the wall time,
    the speed and the curve's wall times are in the run's timings folder."""
    from herdflow.training.run import train

    params = _tiny_train_params(
        max_steps=20, budget_s=None, expert="none", learning_starts=8, checkpoint_every=16, eval_every=16
    )
    for run in ("first", "second"):
        train(params, tmp_path / run / "run", device="cpu", progress=False, timings=tmp_path / run / "timings")
    assert_same_files(tmp_path / "first" / "run", tmp_path / "second" / "run")
    summary = json.loads((tmp_path / "first" / "run" / "train.json").read_text())
    assert "wall_s" not in summary and "agent_steps_per_s" not in summary
    assert "wall_s" not in (tmp_path / "first" / "run" / "learning_curve.csv").read_text()
    timings = json.loads((tmp_path / "first" / "timings" / "timings.json").read_text())
    assert isinstance(timings["wall_s"], float) and "started_at" in timings
    assert (tmp_path / "first" / "timings" / "learning_curve.csv").read_text().splitlines()[0].endswith(",wall_s")


def test_a_fresh_run_replaces_the_wall_times_of_the_curve_in_the_same_timings_folder(tmp_path):
    from herdflow.training.run import train

    params = _tiny_train_params(max_steps=20, budget_s=None, expert="none", learning_starts=8, eval_every=16)
    for run in ("first", "second"):
        train(params, tmp_path / run, device="cpu", progress=False, timings=tmp_path / "timings")
    curve = (tmp_path / "second" / "learning_curve.csv").read_text().splitlines()
    wall = (tmp_path / "timings" / "learning_curve.csv").read_text().splitlines()
    assert len(wall) == len(curve)  # a header and a row per evaluation, not both runs' rows


@pytest.mark.skipif(not Path("/proc/self").exists(), reason="no /proc on this system")
def test_a_timings_folder_that_cannot_be_written_is_one_line_before_the_work(tmp_path, monkeypatch, capsys):
    def must_not_run(*args, **kwargs):
        raise AssertionError("the search started before the timings file was checked")

    scenario = tmp_path / "map.yaml"
    save_scenario(make_scenario(), scenario)
    monkeypatch.setattr("herdflow.field.optimize.optimize_field", must_not_run)
    args = ["field", "optimize", scenario, "--params", REPO_PARAMS, "--out", tmp_path / "field", "--timings", "/proc/x"]
    monkeypatch.setattr(sys, "argv", ["herdflow", *map(str, args)])
    with pytest.raises(SystemExit) as info:
        cli.main()
    err = capsys.readouterr().err
    assert info.value.code == 2 and err.startswith("error: /proc/x/field/field.json: --timings: ")
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "field").exists()


@pytest.mark.skipif(not Path("/proc/self").exists(), reason="no /proc on this system")
def test_a_recordings_folder_that_cannot_be_written_is_one_line_before_the_work(
    tmp_path, params_file, scenarios, monkeypatch, capsys
):
    def must_not_run(*args, **kwargs):
        raise AssertionError("the cells ran before the recordings folder was checked")

    monkeypatch.setattr("herdflow.evaluate.cells.run_cells", must_not_run)
    args = ["evaluate", "--params", params_file, "--out", tmp_path / "eval", "--scenarios", scenarios]
    args += ["--group", "lattice", "--method", "simple-rule", "--recordings", "/proc/x"]
    monkeypatch.setattr(sys, "argv", ["herdflow", *map(str, args)])
    with pytest.raises(SystemExit) as info:
        cli.main()
    err = capsys.readouterr().err
    assert info.value.code == 2 and err.startswith("error: /proc/x/lattice-simple-rule: --recordings: ")
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "eval").exists()


def test_evaluate_refuses_a_recordings_folder_inside_its_output_folder(
    tmp_path, params_file, scenarios, monkeypatch, capsys
):
    monkeypatch.setattr("herdflow.evaluate.cells.run_cells", lambda *a, **k: pytest.fail("the cells ran"))
    out = tmp_path / "eval"
    args = ["evaluate", "--params", params_file, "--out", out, "--scenarios", scenarios]
    args += ["--group", "lattice", "--method", "simple-rule", "--recordings", out / "lattice-simple-rule"]
    monkeypatch.setattr(sys, "argv", ["herdflow", *map(str, args)])
    with pytest.raises(SystemExit) as info:
        cli.main()
    err = capsys.readouterr().err
    assert info.value.code == 2 and "--recordings: give a folder apart from the output folder" in err
    assert len(err.strip().splitlines()) == 1


def test_the_training_log_puts_new_columns_in_the_same_order_in_every_process(tmp_path):
    """SB3 adds a log's new columns in a set's order, which string hashing makes differ from
    one process to the next; the run's log sorts them, so ``progress.csv`` is the same bytes."""
    from herdflow.rl.callbacks import SortedCSVOutputFormat

    first = ["train/loss", "eval/mean_reward", "time/total_timesteps"]
    for name, keys in (("one.csv", first), ("other.csv", first[::-1])):
        log = SortedCSVOutputFormat(str(tmp_path / name))
        log.write({k: 1.0 for k in keys}, dict.fromkeys(keys), 0)
        later = {"rollout/exploration_rate": 0.5, "train/n_updates": 3, **{k: 2.0 for k in keys}}
        log.write(later, dict.fromkeys(later), 1)
        log.close()
    text = (tmp_path / "one.csv").read_text()
    assert text == (tmp_path / "other.csv").read_text()
    assert text.splitlines() == [
        "eval/mean_reward,time/total_timesteps,train/loss,rollout/exploration_rate,train/n_updates",
        "1.0,1.0,1.0,,",
        "2.0,2.0,2.0,0.5,3",
    ]
