"""A run folder holds one run; SIGINT/SIGTERM stop a run with a checkpoint; a resumed run's logs
go on; bad input leaves nothing behind; ``import stages.train`` stays light."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from test_rl import _tiny_train_params

from herdflow.errors import FieldError, HerdflowError, ParamsError
from herdflow.rl.runs import (
    RUN_ID_ATTRIBUTE,
    RUN_RECORD,
    RunRecord,
    StopSignals,
    checkpoint_name,
    checkpoint_run_id,
    last_checkpoint,
    read_run_record,
    write_run_record,
)

ROOT = Path(__file__).parents[1]
# Tiny runs: episodes of 20 simulation steps (4 decisions), learning after 8 agent steps.
TINY = dict(max_steps=20, budget_s=None, expert="none", learning_starts=8)
# The longest a subprocess run may take to reach the point a test waits for; it fails the
# test only when something is broken (a healthy run gets there in seconds).
WAIT_LIMIT_S = 300.0


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` and its bytes (what a refused command must leave as it was)."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def another_runs_folder(folder: Path, steps: int = 50_000) -> RunRecord:
    """A folder as an earlier run left it: its run.json, a checkpoint, a summary and a model."""
    record = RunRecord.new()
    (folder / "checkpoints").mkdir(parents=True)
    write_run_record(folder, record)
    (folder / "checkpoints" / checkpoint_name(record.run_id, steps)).write_bytes(b"an earlier run's checkpoint")
    (folder / "train.json").write_text(json.dumps({"timesteps": steps}))
    (folder / "model.zip").write_bytes(b"an earlier run's model")
    return record


def run_cli(*args: str, cwd: Path, **kwargs) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [sys.executable, "-m", "stages.cli", *args], capture_output=True, text=True, cwd=cwd, env=env, **kwargs
    )


# The run folder of `herdflow train --model perturbed --seed 0` under its --out.
RUN = Path("perturbed") / "seed-0"


def fields_folder(tmp_path: Path) -> Path:
    """A field stage folder with the perturbed model's field (three-layer-3gap's field.json)."""
    folder = tmp_path / "fields" / "three-layer-3gap"
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "field.json").write_text(json.dumps({"alpha": 1.0, "beta": 0.5, "gamma": 0.0, "delta": 0.0}))
    return folder.parent


def train_cli(tmp_path: Path, params: Path, models: Path, *extra: str) -> subprocess.CompletedProcess:
    """``herdflow train`` of one run, the perturbed model's seed 0, into ``models / RUN``."""
    options = ["--fields", str(fields_folder(tmp_path)), "--model", "perturbed", "--seed", "0"]
    return run_cli("train", "--params", str(params), "--out", str(models), *options, *extra, cwd=tmp_path)


def write_params(path: Path, params: dict) -> Path:
    path.write_text(yaml.safe_dump(params))
    return path


def one_line(result: subprocess.CompletedProcess) -> str:
    assert "Traceback" not in result.stderr, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    return lines[0]


# --------------------------------------------------------------------------- one run a folder


def test_a_fresh_run_refuses_a_folder_holding_another_run_and_leaves_it_as_it_was(tmp_path):
    from herdflow.training.run import train

    out = tmp_path / "run"
    another_runs_folder(out)
    before = snapshot(out)
    with pytest.raises(FieldError, match=r"holds another training run .*--resume.*--overwrite.*another --out"):
        train(_tiny_train_params(**TINY), out, timesteps=1000, device="cpu", progress=False)
    assert snapshot(out) == before


def test_train_into_another_runs_folder_says_what_to_do_in_one_line(tmp_path):
    out = tmp_path / "models" / RUN
    another_runs_folder(out)
    params = write_params(tmp_path / "params.yaml", _tiny_train_params(**TINY))
    result = train_cli(tmp_path, params, tmp_path / "models", "--timesteps", "1000")
    assert result.returncode == 2
    line = one_line(result)
    assert line.startswith(f"error: {out}: --out: holds another training run") and "--resume" in line


def test_an_empty_folder_or_one_with_only_a_run_record_starts_a_fresh_run(tmp_path):
    """run.json alone is what DVC leaves once it has removed the stage's outputs: no results to keep."""
    from herdflow.training.run import train

    empty, leftover = tmp_path / "empty", tmp_path / "leftover"
    empty.mkdir()
    leftover.mkdir()
    old = RunRecord.new()
    write_run_record(leftover, old)
    for folder in (empty, leftover):
        train(_tiny_train_params(**TINY, timesteps=16), folder, device="cpu", progress=False)
    new = read_run_record(leftover)
    assert new.run_id != old.run_id
    assert json.loads((leftover / "train.json").read_text())["run_id"] == new.run_id


def test_overwrite_removes_only_what_a_run_wrote_and_starts_a_new_run(tmp_path):
    from herdflow.training.run import train

    out = tmp_path / "run"
    old = another_runs_folder(out)
    (out / "notes.txt").write_text("mine")
    model = train(_tiny_train_params(**TINY, timesteps=16), out, overwrite=True, device="cpu", progress=False)
    new = read_run_record(out)
    assert new.run_id != old.run_id and (out / "notes.txt").read_text() == "mine"
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == [checkpoint_name(new.run_id, 16)]
    summary = json.loads((out / "train.json").read_text())
    assert summary["run_id"] == new.run_id and summary["timesteps"] == model.num_timesteps == 16


def test_resume_refuses_a_folder_without_a_run_record_and_another_runs_checkpoints(tmp_path):
    from herdflow.training.run import train

    params = _tiny_train_params(**TINY)
    plain = tmp_path / "plain"  # checkpoints of herdflow before run ids: no run.json
    (plain / "checkpoints").mkdir(parents=True)
    (plain / "checkpoints" / "herd_dqn_50000_steps.zip").write_bytes(b"old")
    with pytest.raises(FieldError, match=r"--resume: no run\.json"):
        train(params, plain, resume=True, device="cpu", progress=False)
    foreign = tmp_path / "foreign"  # this folder's run is not the one of its checkpoints
    other = another_runs_folder(foreign)
    write_run_record(foreign, RunRecord.new())
    before = snapshot(foreign)
    with pytest.raises(FieldError, match=rf"belong to another run \(run id {other.run_id}\)"):
        train(params, foreign, resume=True, device="cpu", progress=False)
    assert snapshot(foreign) == before


def model_zip(path: Path, data: dict) -> Path:
    """A zip laid out as SB3 saves a model, its JSON ``data`` entry given (nothing else in it)."""
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("data", json.dumps(data))
    return path


@pytest.mark.parametrize(
    "inside, message",
    [
        ({RUN_ID_ATTRIBUTE: "0123456789abcdef"}, "a checkpoint of run 0123456789abcdef under the name of"),
        ({}, "a checkpoint of no run (it has no run id) under the name of"),
        (None, "not a checkpoint herdflow wrote"),
    ],
)
def test_resume_refuses_a_checkpoint_named_for_its_run_that_another_run_wrote(tmp_path, inside, message):
    """The run id inside the checkpoint is checked, not only its name: a stale or copied file is refused
    before anything of it is loaded, in one line, and the folder stays as it was."""
    out = tmp_path / "models" / RUN
    (out / "checkpoints").mkdir(parents=True)
    record = RunRecord.new()
    write_run_record(out, record)
    checkpoint = out / "checkpoints" / checkpoint_name(record.run_id, 64)
    if inside is None:
        checkpoint.write_bytes(b"not a zip")
    else:
        model_zip(checkpoint, inside)
    before = snapshot(out)
    params = write_params(tmp_path / "params.yaml", _tiny_train_params(**TINY))
    result = train_cli(tmp_path, params, tmp_path / "models", "--resume")
    assert result.returncode == 2
    line = one_line(result)
    assert line.startswith(f"error: {checkpoint}: --resume: ") and message in line, line
    assert snapshot(out) == before


def test_the_run_id_inside_a_checkpoint_reads_back_without_loading_it(tmp_path):
    assert checkpoint_run_id(model_zip(tmp_path / "a.zip", {RUN_ID_ATTRIBUTE: "00ff00ff00ff00ff"})) == (
        "00ff00ff00ff00ff"
    )
    assert checkpoint_run_id(model_zip(tmp_path / "b.zip", {RUN_ID_ATTRIBUTE: 3})) is None
    (tmp_path / "c.zip").write_bytes(b"")
    with pytest.raises(FieldError, match="not a checkpoint herdflow wrote"):
        checkpoint_run_id(tmp_path / "c.zip")


def test_resume_continues_its_own_run_not_a_larger_checkpoint_of_another(tmp_path):
    """A stale 50 000-step checkpoint of another run lies beside the run's own: resume takes its own,
    and the run's per-episode evaluations keep their earlier rows."""
    from herdflow.training.run import train

    params = _tiny_train_params(**TINY, checkpoint_every=16, eval_every=16, timesteps=32)
    train(params, tmp_path, device="cpu", progress=False)
    own = read_run_record(tmp_path).run_id
    stale = tmp_path / "checkpoints" / checkpoint_name(RunRecord.new().run_id, 50_000)
    stale.write_bytes(b"not even a model: loading it would fail")
    with np.load(tmp_path / "eval" / "evaluations.npz") as data:
        earlier = data["timesteps"].tolist()
    resumed = train(params, tmp_path, timesteps=48, resume=True, device="cpu", progress=False)
    assert resumed.num_timesteps == 48
    summary = json.loads((tmp_path / "train.json").read_text())
    assert summary["resumed_from"] == checkpoint_name(own, 32) and summary["run_id"] == own
    assert last_checkpoint(tmp_path / "checkpoints", own).name == checkpoint_name(own, 48)
    with np.load(tmp_path / "eval" / "evaluations.npz") as data:
        assert data["timesteps"].tolist() == [*earlier, 48]


# --------------------------------------------------------------------------- no leftovers


def test_a_bad_demonstrations_file_leaves_no_folder(tmp_path):
    from herdflow.training.run import train

    bad = tmp_path / "bad.npz"
    np.savez(bad, something_else=np.zeros(3))
    params = _tiny_train_params(**TINY, demos=str(bad))
    params["env"]["observation"]["kind"] = "frames"  # demonstrations keep frames
    out = tmp_path / "run"
    with pytest.raises(HerdflowError, match="not a demonstrations file"):
        train(params, out, device="cpu", progress=False)
    assert not out.exists()


def test_resume_without_a_checkpoint_leaves_no_folder(tmp_path):
    from herdflow.training.run import train

    out = tmp_path / "run"
    with pytest.raises(FieldError, match="--resume"):
        train(_tiny_train_params(**TINY), out, resume=True, device="cpu", progress=False)
    assert not out.exists()


@pytest.mark.parametrize(
    "key, value",
    [("n_envs", 0), ("seed", -1), ("eval_episodes", 0), ("checkpoint_every", 0), ("max_steps", 0)],
)
def test_a_bad_train_param_names_its_key_and_leaves_no_folder(tmp_path, key, value):
    from herdflow.training.run import train

    out = tmp_path / "run"
    with pytest.raises(ParamsError, match=rf"train\.{key}: must be >= "):
        train(_tiny_train_params(**{**TINY, key: value}), out, device="cpu", progress=False)
    assert not out.exists()


def test_train_out_an_existing_file_is_one_line_and_the_file_stays(tmp_path):
    target = tmp_path / "model.txt"
    target.write_text("keep me")
    params = write_params(tmp_path / "params.yaml", _tiny_train_params(**TINY))
    result = train_cli(tmp_path, params, target)
    assert result.returncode == 2
    assert one_line(result).startswith(f"error: {target}: --out: is a file")
    assert target.read_text() == "keep me"


def test_train_out_where_no_folder_can_be_made_is_one_line(tmp_path):
    # os.access says yes to root everywhere, /proc included: the check must try.
    params = write_params(tmp_path / "params.yaml", _tiny_train_params(**TINY))
    result = train_cli(tmp_path, params, Path("/proc/herdflow-run"))
    assert result.returncode == 2
    assert one_line(result).startswith("error: /proc/herdflow-run: --out: nothing can be created in /proc")


def test_train_recordings_where_no_folder_can_be_made_is_one_line_before_anything_is_written(tmp_path):
    out = tmp_path / "models"
    params = write_params(tmp_path / "params.yaml", _tiny_train_params(**TINY))
    result = train_cli(tmp_path, params, out, "--recordings", "/proc/herdflow-recordings")
    assert result.returncode == 2
    assert one_line(result).startswith(
        "error: /proc/herdflow-recordings: --recordings: nothing can be created in /proc"
    )
    assert not out.exists()


def test_an_unknown_device_is_one_line_before_anything_is_written(tmp_path):
    out = tmp_path / "models"
    params = write_params(tmp_path / "params.yaml", _tiny_train_params(**TINY))
    result = train_cli(tmp_path, params, out, "--device", "gpu9")
    assert result.returncode == 2 and "--device: 'gpu9' is not a torch device" in one_line(result)
    assert not out.exists()


# --------------------------------------------------------------------------- signals


def wait_for(condition, process: subprocess.Popen) -> None:
    """Poll ``condition`` until it holds (the run got there) or the process ended (it did not)."""
    limit = time.monotonic() + WAIT_LIMIT_S
    while not condition():
        if process.poll() is not None:
            raise AssertionError(f"the run ended first: {process.communicate()}")
        if time.monotonic() > limit:
            process.kill()
            raise AssertionError("the run did not get there")
        time.sleep(0.2)


def data_rows(path: Path, comment: str | None = None) -> list[dict[str, str]]:
    with path.open(encoding="utf-8", newline="") as stream:
        lines = [line for line in stream if comment is None or not line.startswith(comment)]
    return list(csv.DictReader(lines))


# SIGTERM takes the same handler as SIGINT (StopSignals): its case runs with -m slow, to keep the default suite short.
@pytest.mark.parametrize("signum", [signal.SIGINT, pytest.param(signal.SIGTERM, marks=pytest.mark.slow)])
def test_a_signal_saves_a_checkpoint_and_resume_keeps_the_logs(tmp_path, signum):
    models = tmp_path / "models"
    out = models / RUN
    params = _tiny_train_params(**TINY, checkpoint_every=32, eval_every=100_000, timesteps=1_000_000)
    path = write_params(tmp_path / "params.yaml", params)
    command = [sys.executable, "-m", "stages.cli", "train", "--params", str(path), "--out", str(models)]
    command += ["--fields", str(fields_folder(tmp_path)), "--model", "perturbed", "--seed", "0", "--no-progress"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    process = subprocess.Popen(
        command, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    progress = out / "logs" / "progress.csv"
    wait_for(
        lambda: any((out / "checkpoints").glob("*.zip")) and progress.exists() and progress.stat().st_size > 0,
        process,
    )
    process.send_signal(signum)
    _, stderr = process.communicate(timeout=WAIT_LIMIT_S)
    assert process.returncode == 128 + signum, stderr
    summary = json.loads((out / "train.json").read_text())
    assert summary["stopped_by"] == "interrupt" and summary["signal"] == signal.Signals(signum).name
    run_id = read_run_record(out).run_id
    steps = summary["timesteps"]
    checkpoint = out / "checkpoints" / checkpoint_name(run_id, steps)
    assert checkpoint.is_file() and (out / "model.zip").is_file()
    assert checkpoint_run_id(checkpoint) == run_id
    assert summary["model"]["evaluated"] is False  # the last model, not evaluated: the user asked to stop
    lines = stderr.strip().splitlines()
    assert lines == [
        f"interrupted by {signal.Signals(signum).name}: {RUN} at {steps} agent steps (checkpoint {checkpoint}); "
        "continue with --resume"
    ]
    if signum != signal.SIGINT:
        return
    episodes, logged = data_rows(out / "monitor.csv", comment="#"), data_rows(progress)
    assert episodes and logged
    result = train_cli(tmp_path, path, models, "--resume", "--timesteps", str(steps + 32), "--no-progress")
    assert result.returncode == 0, result.stderr
    assert json.loads((out / "train.json").read_text())["resumed_from"] == checkpoint.name
    after_episodes, after_logged = data_rows(out / "monitor.csv", comment="#"), data_rows(progress)
    assert after_episodes[: len(episodes)] == episodes and len(after_episodes) > len(episodes)
    assert len(after_logged) > len(logged)
    for before, after in zip(logged, after_logged, strict=False):  # the columns may have grown: old ones kept
        assert {key: after[key] for key in before} == before


def test_a_second_sigint_while_one_is_pending_interrupts_at_once():
    stop = StopSignals()
    stop.request(signal.SIGTERM)
    stop.request(signal.SIGTERM)  # a repeated SIGTERM waits for the save like the first
    assert stop.received == signal.SIGTERM and stop.exit_code == 143
    with pytest.raises(KeyboardInterrupt):
        stop.request(signal.SIGINT)


def test_the_stop_handlers_are_put_back_afterwards():
    previous = {signum: signal.getsignal(signum) for signum in (signal.SIGINT, signal.SIGTERM)}
    stop = StopSignals()
    with stop.installed():
        assert signal.getsignal(signal.SIGTERM) == stop._handle
        signal.raise_signal(signal.SIGTERM)  # noted, not fatal (the handler runs before this returns)
    assert stop.received == signal.SIGTERM and stop.name == "SIGTERM"
    assert {signum: signal.getsignal(signum) for signum in previous} == previous


# --------------------------------------------------------------------------- the logs a resumed run continues


_KEYS = st.lists(st.sampled_from(["time/fps", "rollout/ep_rew_mean", "train/loss", "train/n_updates"]), unique=True)


@settings(max_examples=60, deadline=None)
@given(rows=st.lists(_KEYS.map(lambda keys: {key: i for i, key in enumerate(keys)}), max_size=8), data=st.data())
def test_a_progress_log_continued_in_two_parts_is_the_log_written_in_one(tmp_path_factory, rows, data):
    from herdflow.rl.callbacks import AppendingCSVOutputFormat, SortedCSVOutputFormat

    folder = tmp_path_factory.mktemp("progress")
    split = data.draw(st.integers(0, len(rows)))
    whole = SortedCSVOutputFormat(str(folder / "whole.csv"))  # a fresh run's log
    for row in rows:
        whole.write(row, {})
    whole.close()
    first = SortedCSVOutputFormat(str(folder / "parts.csv"))
    for row in rows[:split]:
        first.write(row, {})
    first.close()
    second = AppendingCSVOutputFormat(str(folder / "parts.csv"))
    for row in rows[split:]:
        second.write(row, {})
    second.close()
    assert (folder / "parts.csv").read_text() == (folder / "whole.csv").read_text()


# --------------------------------------------------------------------------- start-up


def heavy_modules_after(statement: str) -> str:
    """The learner and plotting libraries a fresh interpreter holds after ``statement``, comma-separated."""
    code = (
        f"import sys; {statement}; "
        "print(','.join(m for m in ('torch', 'stable_baselines3', 'matplotlib', 'rerun') "
        "if m in sys.modules))"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)}
    )
    assert result.returncode == 0, result.stderr
    return result.stdout.strip()


def test_importing_the_train_stage_loads_no_learner_library():
    if heavy_modules_after("import herdflow.rl.runs"):  # the package itself, not this stage
        pytest.skip("herdflow.rl imports the learner eagerly")
    assert heavy_modules_after("import stages.train") == ""
    assert heavy_modules_after("import herdflow.training.run") == ""


def test_a_run_record_that_is_not_one_is_refused_naming_the_file(tmp_path):
    (tmp_path / RUN_RECORD).write_text('{"run_id": "../../etc"}')
    with pytest.raises(FieldError, match=rf"{RUN_RECORD}: run_id: expected 16 hex digits"):
        read_run_record(tmp_path)
