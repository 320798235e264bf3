"""``herdflow train`` trains every model of train.models once per seed of train.seeds: each run
in its own folder with its own seed, side by side the run it is alone, the summaries listing
every run; bad input is one line with nothing written; a signal stops every run with its checkpoint."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch as th
from hypothesis import given, settings
from hypothesis import strategies as st
from test_rl import _tiny_train_params
from test_train_runs import ROOT, WAIT_LIMIT_S, one_line, run_cli, snapshot, wait_for, write_params

from herdflow.errors import HerdflowError, ParamsError
from herdflow.rl.dqn import HerdDQN
from herdflow.rl.runs import RUN_RESULTS, checkpoint_run_id, read_run_record
from herdflow.scenario import save_scenario
from herdflow.scenario.layouts import lattice, pachinko

# Tiny runs: episodes of 20 simulation steps (4 decisions), learning after 8 agent steps.
TINY = dict(max_steps=20, budget_s=None, expert="none", learning_starts=8, timesteps=16)
PREDEFINED_MAPS = [*(f"lattice-goal{g}" for g in range(1, 6)), *(f"pachinko-goal{g}" for g in range(1, 4))]
FIELD = {"alpha": 1.0, "beta": 0.5, "gamma": 0.0, "delta": 0.0}


def tiny_params(**overrides) -> dict:
    """The frames recipe's params, tiny runs (``train.seed`` left to the seeds)."""
    params = _tiny_train_params(**{**TINY, **overrides})
    params["train"].pop("seed", None)
    return params


def stage_inputs(folder: Path) -> tuple[Path, Path]:
    """The scenarios stage's goal maps and a field stage folder with each map's field.json."""
    scenarios, fields = folder / "scenarios", folder / "fields"
    scenarios.mkdir(parents=True)
    for goal in range(1, 6):
        save_scenario(lattice(goal, 6000), scenarios / f"lattice-goal{goal}.yaml")
    for goal in range(1, 4):
        save_scenario(pachinko(goal, 6000), scenarios / f"pachinko-goal{goal}.yaml")
    for name in [*PREDEFINED_MAPS, "three-layer-3gap"]:
        (fields / name).mkdir(parents=True)
        (fields / name / "field.json").write_text(json.dumps(FIELD))
    return scenarios, fields


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> tuple[Path, Path]:
    return stage_inputs(tmp_path_factory.mktemp("stages"))


def weights(folder: Path) -> dict[str, th.Tensor]:
    return HerdDQN.load(folder / "model.zip", device="cpu").policy.state_dict()


def same_weights(a: dict[str, th.Tensor], b: dict[str, th.Tensor]) -> bool:
    return a.keys() == b.keys() and all(th.equal(a[k], b[k]) for k in a)


def train_all(out: Path, inputs, params: dict | None = None, **options):
    from herdflow.training.fanout import train_runs

    scenarios, fields = inputs
    options.setdefault("workers", 1)
    return train_runs(
        params or tiny_params(), out, scenarios=scenarios, fields=fields, device="cpu", progress=False, **options
    )


def test_each_model_and_seed_trains_its_own_run_folder_with_its_own_seed(tmp_path, inputs):
    out = tmp_path / "models"
    rows = train_all(out, inputs, seeds=[0, 1])
    runs = [(m, s) for m in ("predefined", "perturbed") for s in (0, 1)]
    assert [(r["model"], r["seed"]) for r in rows] == runs
    for model, seed in runs:
        folder = out / model / f"seed-{seed}"
        assert set(RUN_RESULTS) <= {p.name for p in folder.iterdir()}, folder
        summary = json.loads((folder / "train.json").read_text())
        assert summary["seed"] == seed and summary["stage"]["seed"] == seed
        assert summary["model"]["name"] == model and summary["run_id"] == read_run_record(folder).run_id
    # The two seeds train two different runs; the same seed again trains the same one, bit for bit.
    assert not same_weights(weights(out / "perturbed/seed-0"), weights(out / "perturbed/seed-1"))
    again = tmp_path / "again"
    train_all(again, inputs, models=["perturbed"], seeds=[1])
    assert same_weights(weights(again / "perturbed/seed-1"), weights(out / "perturbed/seed-1"))
    assert [p.name for p in again.iterdir() if p.is_dir()] == ["perturbed"]


def test_the_summaries_list_every_run_and_its_learning_curve(tmp_path, inputs):
    out = tmp_path / "models"
    reported: list[str] = []
    train_all(out, inputs, models=["perturbed"], seeds=[2, 0], timings=tmp_path / "timings", report=reported.append)
    document = json.loads((out / "train.json").read_text())
    assert list(document["runs"]) == ["perturbed/seed-2", "perturbed/seed-0"]
    # The wall times: in the timings folder, and on each run's line.
    timings = json.loads((tmp_path / "timings" / "train" / "runs.json").read_text())["runs"]
    assert list(timings) == list(document["runs"]) and all(isinstance(t["wall_s"], float) for t in timings.values())
    assert all(f" in {t['wall_s']} s: " in line for t, line in zip(timings.values(), reported))
    with (tmp_path / "timings" / "train" / "learning_curves.csv").open() as stream:
        assert {row["seed"] for row in csv.DictReader(stream) if row["wall_s"]} == {"2", "0"}
    for label, row in document["runs"].items():
        summary = json.loads((out / label / "train.json").read_text())
        assert row["timesteps"] == summary["timesteps"] == 16 and row["stopped_by"] == summary["stopped_by"]
        assert row["eval_success_rate"] == summary["model"]["eval_success_rate"]
        assert row["eval_mean_reward"] == summary["model"]["eval_mean_reward"] and "wall_s" not in row
        assert (out / row["last_checkpoint"]).is_file()
    assert document["models"]["perturbed"]["seeds"] == [2, 0]
    with (out / "learning_curves.csv").open() as stream:
        curves = list(csv.DictReader(stream))
    for seed in (2, 0):
        with (out / f"perturbed/seed-{seed}/learning_curve.csv").open() as stream:
            own = list(csv.DictReader(stream))
        assert [
            {k: v for k, v in row.items() if k not in ("model", "seed")}
            for row in curves
            if row["model"] == "perturbed" and row["seed"] == str(seed)
        ] == own


def test_a_run_trained_side_by_side_is_the_run_trained_alone(tmp_path, inputs):
    """Two worker processes (workers 2) train each run as train() alone does, weight for weight."""
    from herdflow.training.fanout import TrainingMaps, models_from, run_params
    from herdflow.training.run import train

    params = tiny_params()
    out = tmp_path / "models"
    train_all(out, inputs, params, models=["perturbed"], seeds=[0, 1], workers=2)
    scenarios, fields = inputs
    maps = TrainingMaps.of(models_from(params)["perturbed"], scenarios, fields)
    alone = train(run_params(params, 1), tmp_path / "alone", maps=maps, device="cpu", progress=False)
    assert same_weights(weights(out / "perturbed/seed-1"), alone.policy.state_dict())
    assert not same_weights(weights(out / "perturbed/seed-0"), alone.policy.state_dict())


@pytest.fixture(scope="module")
def predefined_env(inputs):
    from herdflow.env.vec_env import HerdVecEnv
    from herdflow.training.fanout import TrainingMaps, models_from

    params = tiny_params()
    maps = TrainingMaps.of(models_from(params)["predefined"], *inputs)
    return HerdVecEnv.from_options(4, **maps.options(params, 20)), params


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31))
def test_the_predefined_model_draws_only_its_maps_and_alignment_in_its_range(predefined_env, seed):
    env, params = predefined_env
    env.seed(seed)
    env.reset()
    infos = list(env.reset_infos)
    for _ in range(5):  # 4 decisions an episode: every slot starts a second one
        _, _, dones, step_infos = env.step(np.zeros(env.num_envs, dtype=np.int64))
        infos += [env.reset_infos[e] for e in np.flatnonzero(dones)]
    assert len(infos) > env.num_envs
    fixed = {k: float(v) for k, v in params["behaviour"].items() if k != "alignment"}
    for info in infos:
        assert info["scenario"] in PREDEFINED_MAPS
        coefficients = info["coefficients"]
        assert 8.0 <= coefficients["alignment"] <= 12.0
        assert {k: coefficients[k] for k in fixed} == fixed


def test_the_predefined_model_draws_alignment_uniformly_as_the_evaluation_does(inputs):
    """The env draws through the evaluation's CoefficientDistribution: the same numbers from the same stream."""
    from herdflow.evaluate.suites import CoefficientDistribution
    from herdflow.sim import Coefficients
    from herdflow.training.fanout import TrainingMaps, models_from

    params = tiny_params()
    options = TrainingMaps.of(models_from(params)["predefined"], *inputs).options(params, 20)
    drawn = options["randomize_coefficients"]
    assert isinstance(drawn, CoefficientDistribution) and drawn.uniform == (("alignment", 8.0, 12.0),)
    assert drawn.base == Coefficients(**params["behaviour"])
    values = [c.alignment for c in drawn.draw(400, np.random.default_rng(0))]
    assert 8.0 <= min(values) < 8.2 and 11.8 < max(values) <= 12.0  # uniform: the ends are reached


def test_the_train_stage_outputs_one_folder_per_model_and_the_summaries():
    import yaml

    from herdflow.training.fanout import models_from

    stage = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]["train"]
    models = models_from(_tiny_train_params())
    assert stage["outs"] == [f"data/models/{name}" for name in models]
    assert list(stage["metrics"][0]) == ["data/models/train.json"]
    assert list(stage["plots"][0]) == ["data/models/learning_curves.csv"]
    assert "--out data/models" in stage["cmd"] and {"data/scenarios", "data/fields"} <= set(stage["deps"])


# --------------------------------------------------------------------------- bad input


def cli_train(tmp_path: Path, inputs, params: dict, *extra: str) -> tuple[subprocess.CompletedProcess, Path]:
    scenarios, fields = inputs
    path = write_params(tmp_path / "params.yaml", params)
    out = tmp_path / "models"
    args = ["--params", str(path), "--scenarios", str(scenarios), "--fields", str(fields), "--out", str(out)]
    return run_cli("train", *args, "--no-progress", *extra, cwd=tmp_path), out


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--model", "perturbd"], "error: --model: unknown model 'perturbd' ("),
        (["--seed", "-1"], "error: --seed: expected an integer seed >= 0, got -1"),
    ],
)
def test_a_bad_model_name_or_seed_is_one_line_and_nothing_is_written(tmp_path, inputs, extra, message):
    result, out = cli_train(tmp_path, inputs, tiny_params(), *extra)
    assert result.returncode == 2 and one_line(result).startswith(message), result.stderr
    assert not out.exists()


@pytest.mark.parametrize(
    "missing, advice",
    [
        ("fields/pachinko-goal3/field.json", "(run `dvc repro field@pachinko-goal3`, or pass --fields)"),
        ("scenarios/lattice-goal2.yaml", "(run `dvc repro scenarios`, or pass --scenarios)"),
    ],
)
def test_a_missing_field_or_scenario_file_is_one_line_and_nothing_is_written(tmp_path, missing, advice):
    scenarios, fields = stage_inputs(tmp_path / "stages")
    (tmp_path / "stages" / missing).unlink()
    result, out = cli_train(tmp_path, (scenarios, fields), tiny_params(), "--seed", "0", "--seed", "1")
    assert result.returncode == 2
    assert one_line(result) == f"error: {tmp_path / 'stages' / missing}: no such file {advice}"
    assert not out.exists()


@pytest.mark.parametrize(
    "key, value, message",
    [
        ("seeds", [0, 0], "train.seeds: a seed is listed twice"),
        ("seeds", [], "train.seeds: expected a list of seeds"),
        ("seed", 3, "train.seed: superseded by train.seeds"),
        ("workers", 0, "train.workers: must be >= 1"),
        (
            "models",
            {"x": {"maps": ["lattice-goal9"], "ranges": {}}},
            "train.models.x.maps[0]: 'lattice-goal9' is no map",
        ),
        ("models", {"x": {"maps": "perturbed", "ranges": {}}}, "train.models.x.field: perturbed maps need"),
        ("models", {"x": {"maps": ["lattice-goal1"], "ranges": {"alignment": [12, 8]}}}, "train.models.x.ranges"),
        ("models", {"../x": {"maps": ["lattice-goal1"], "ranges": {}}}, "a model's name is a folder name"),
    ],
)
def test_bad_runs_params_name_their_key_before_anything_is_written(tmp_path, inputs, key, value, message):
    params = tiny_params()
    params["train"][key] = value
    with pytest.raises(ParamsError, match=message.replace("[", r"\[").replace("]", r"\]").replace("(", r"\(")):
        train_all(tmp_path / "models", inputs, params)
    assert not (tmp_path / "models").exists()


def test_one_run_folder_holding_another_run_refuses_every_run_before_any_begins(tmp_path, inputs):
    out = tmp_path / "models"
    train_all(out, inputs, models=["perturbed"], seeds=[1])
    before = snapshot(out)
    with pytest.raises(HerdflowError, match=r"seed-1: --out: holds another training run"):
        train_all(out, inputs, models=["perturbed"], seeds=[0, 1])
    assert snapshot(out) == before and not (out / "perturbed" / "seed-0").exists()


# --------------------------------------------------------------------------- signals


# SIGTERM takes the same handler as SIGINT (StopSignals): its case runs with -m slow, to keep the default suite short.
@pytest.mark.parametrize("signum", [signal.SIGINT, pytest.param(signal.SIGTERM, marks=pytest.mark.slow)])
def test_a_signal_stops_every_run_side_by_side_with_its_checkpoint(tmp_path, inputs, signum):
    scenarios, fields = inputs
    params = tiny_params(checkpoint_every=32, eval_every=100_000, timesteps=1_000_000, workers=2)
    path = write_params(tmp_path / "params.yaml", params)
    out = tmp_path / "models"
    command = [sys.executable, "-m", "stages.cli", "train", "--params", str(path), "--out", str(out)]
    command += ["--scenarios", str(scenarios), "--fields", str(fields), "--model", "perturbed"]
    command += ["--seed", "0", "--seed", "1", "--no-progress"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    process = subprocess.Popen(
        command, cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    folders = [out / "perturbed" / f"seed-{seed}" for seed in (0, 1)]
    wait_for(lambda: all(any((f / "checkpoints").glob("*.zip")) for f in folders), process)
    process.send_signal(signum)  # to the command alone (as DVC's SIGTERM): it passes it on to each run
    _, stderr = process.communicate(timeout=WAIT_LIMIT_S)
    assert process.returncode == 128 + signum, stderr
    parts = []
    for seed, folder in enumerate(folders):
        summary = json.loads((folder / "train.json").read_text())
        assert summary["stopped_by"] == "interrupt" and summary["signal"] == signal.Signals(signum).name
        checkpoint = folder / "checkpoints" / summary["last_checkpoint"]
        assert checkpoint_run_id(checkpoint) == read_run_record(folder).run_id and (folder / "model.zip").is_file()
        parts.append(f"perturbed/seed-{seed} at {summary['timesteps']} agent steps (checkpoint {checkpoint})")
    assert stderr.strip().splitlines() == [
        f"interrupted by {signal.Signals(signum).name}: {', '.join(parts)}; continue with --resume"
    ]
    assert list(json.loads((out / "train.json").read_text())["runs"]) == ["perturbed/seed-0", "perturbed/seed-1"]
