"""The learned shepherd's training runs evaluated together: ``herdflow evaluate --models DIR``
(every DIR/seed-<n>/model.zip on the same episodes), how the runs' results combine, the
report's per-seed rows and curves, and the DVC stages of eval.dqn_models.

The models are tiny and untrained (``learning_starts`` beyond any step): what is tested is
the wiring and the arithmetic, never a score.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest
import torch as th
import yaml
from conftest import make_scenario, run_main
from hypothesis import given, settings
from hypothesis import strategies as st

from herdflow.errors import HerdflowError, ParamsError
from herdflow.evaluate.cells import CellResult, SeedResult, seeded_cell_json
from herdflow.evaluate.metrics import EpisodeMetrics, aggregate, wilson_interval
from herdflow.evaluate.seeds import seed_spread, widest_interval
from herdflow.evaluate.suites import EXPERIMENTS, build_cells, load_eval_config
from herdflow.loader import load_params
from herdflow.scenario import save_scenario
from herdflow.scenario.layouts import ScenariosConfig, generate_all

th.set_num_threads(1)

REPO = Path(__file__).resolve().parents[1]
NO_TRAINING = 10**9  # never reached: the models are saved untrained
TINY = dict(buffer_size=16, learning_starts=NO_TRAINING, device="cpu", policy_kwargs=dict(net_arch=[16]))
SEEDS = (10, 0, 2)  # made out of order: the runs are read in numeric order
EPISODES = 2
MAX_STEPS = 30


def _tiny_model(seed: int, path: Path) -> None:
    from herdflow.env.herd_env import HerdEnv
    from herdflow.params import read_params
    from herdflow.rl.dqn import HerdDQN

    env_params = read_params(REPO / "params.yaml").env  # what evaluate plays with
    env = HerdEnv.from_scenario(make_scenario(), n_sheep=5, params=env_params)
    policy = "NoisyMlpPolicy" if env_params.observation.kind == "state" else "NoisyCnnPolicy"
    HerdDQN(policy, env, seed=seed, **TINY).save(path)


def _curve_rows(seed: int) -> list[dict]:
    return [
        {"timesteps": t, "success_rate": 0.1 * k + 0.01 * seed, "mean_reward": -10 + k, "wall_s": 5.0 * k}
        for k, t in enumerate((0, 100, 200))
    ]


def _write_run(folder: Path, model: str, seed: int, stopped_by: str = "timesteps") -> None:
    """A valid run folder: an untrained model.zip, train.json and learning_curve.csv."""
    folder.mkdir(parents=True)
    _tiny_model(seed, folder / "model.zip")
    summary = {"model": model, "seed": seed, "timesteps": 200, "wall_s": 10.0, "stopped_by": stopped_by}
    (folder / "train.json").write_text(json.dumps(summary))
    with (folder / "learning_curve.csv").open("w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=["timesteps", "success_rate", "mean_reward", "wall_s"])
        writer.writeheader()
        writer.writerows(_curve_rows(seed))


@pytest.fixture(scope="module")
def models_dir(tmp_path_factory) -> Path:
    """data/models with one model, ``predefined``, of three runs (seeds 10, 0, 2)."""
    root = tmp_path_factory.mktemp("models")
    for seed in SEEDS:
        _write_run(root / "predefined" / f"seed-{seed}", "predefined", seed, "budget_s" if seed == 2 else "timesteps")
    return root


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> tuple[Path, Path, Path]:
    """(params file, scenarios folder, fields folder) for two tiny lattice cells."""
    root = tmp_path_factory.mktemp("inputs")
    config = ScenariosConfig(
        seed=2024, lattice_goals=(1, 2), pachinko_goals=(), three_layer_gaps=(), perturbed_per_variant=1
    )
    (root / "scenarios").mkdir()
    for name, scenario in generate_all(config).items():
        if name.startswith("lattice"):
            save_scenario(scenario, root / "scenarios" / f"{name}.yaml")
            (root / "fields" / name).mkdir(parents=True)
            field = {"alpha": 1.0, "beta": 0.35, "gamma": 21.0, "delta": 0.4}
            (root / "fields" / name / "field.json").write_text(json.dumps(field))
    params = yaml.safe_load((REPO / "params.yaml").read_text())
    e = params["eval"]
    e["scale"] = "laptop"  # the tiny counts below are the laptop ones
    e["workers"] = 1
    e["lattice"]["values"] = [1, 2]
    for name in EXPERIMENTS:
        e[name]["episodes"], e[name]["max_steps"] = EPISODES, MAX_STEPS
    params["record"]["evaluate"] = True
    params["record"]["every"] = 10
    (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    return root / "params.yaml", root / "scenarios", root / "fields"


def _evaluate(inputs, out: Path, *model_args: str) -> list[str]:
    params, scenarios, fields = inputs
    return [
        "evaluate", "--params", str(params), "--out", str(out), "--group", "lattice", "--method", "dqn",
        "--scenarios", str(scenarios), "--fields", str(fields), *model_args,
    ]  # fmt: skip


@pytest.fixture(scope="module")
def evaluated(models_dir, inputs, tmp_path_factory) -> Path:
    """``evaluate --models`` of the three runs on the two lattice cells: its output folder."""
    from typer.testing import CliRunner

    from stages.cli import app

    out = tmp_path_factory.mktemp("eval") / "eval"
    result = CliRunner().invoke(app, _evaluate(inputs, out, "--models", str(models_dir / "predefined")))
    assert result.exit_code == 0, result.output
    return out / "lattice-dqn"


def test_every_seed_plays_the_same_episodes_of_each_cell(evaluated, models_dir):
    cells = sorted((evaluated / "cells").glob("*.json"))
    assert [p.stem for p in cells] == ["lattice-goal1-dqn", "lattice-goal2-dqn"]
    for path in cells:
        doc = json.loads(path.read_text())
        assert [b["run"] for b in doc["seeds"]] == ["seed-0", "seed-2", "seed-10"]  # numeric order
        assert [b["train_seed"] for b in doc["seeds"]] == [0, 2, 10]
        assert [b["model"] for b in doc["seeds"]] == [
            str(models_dir / "predefined" / f"seed-{s}" / "model.zip") for s in (0, 2, 10)
        ]
        episodes = {tuple(run["seed"] for run in b["runs"]) for b in doc["seeds"]}
        assert episodes == {(doc["seed"], doc["seed"] + 1)}  # the same episode seeds for every run
        assert {b["scenario"] for b in doc["seeds"]} == {doc["scenario"]}  # and the same map
        assert doc["episodes"] == EPISODES and doc["seed_count"] == 3 and "runs" not in doc
        rates = [b["success_rate"] for b in doc["seeds"]]
        assert doc["success_rate"] == pytest.approx(sum(rates) / 3)
        assert (doc["success_rate_min"], doc["success_rate_max"]) == (min(rates), max(rates))
        assert doc["seed_success_rates"] == {"seed-0": rates[0], "seed-2": rates[1], "seed-10": rates[2]}
    # Only the first run's episodes are recorded: one recording per cell.
    assert sorted(p.name for p in (evaluated / "recordings").iterdir()) == [p.stem + ".rrd" for p in cells]


def test_metrics_and_summary_carry_the_mean_and_every_seed(evaluated):
    metrics = json.loads((evaluated / "metrics.json").read_text())
    assert set(metrics) == {"lattice-goal1", "lattice-goal2"}
    with (evaluated / "summary.csv").open(newline="") as handle:
        rows = {row["condition"]: row for row in csv.DictReader(handle)}
    for condition, entry in metrics.items():
        doc = json.loads((evaluated / "cells" / f"{condition}-dqn.json").read_text())
        assert entry["success_rate"] == doc["success_rate"] and entry["episodes"] == EPISODES
        assert [entry["ci95_low"], entry["ci95_high"]] == doc["success_ci95"]
        assert entry["per_seed"] == doc["seed_success_rates"] and entry["seed_count"] == 3
        row = rows[condition]
        assert float(row["success_rate"]) == pytest.approx(doc["success_rate"])
        for run, rate in doc["seed_success_rates"].items():
            assert float(row[f"success_rate_{run}"]) == pytest.approx(rate)
        assert int(row["seed_count"]) == 3


def test_one_model_file_is_one_seed(models_dir, inputs, tmp_path, monkeypatch, capsys):
    out = tmp_path / "eval"
    model = models_dir / "predefined" / "seed-0" / "model.zip"
    code, _out, err = run_main(_evaluate(inputs, out, "--model", str(model)), monkeypatch, capsys)
    assert code in (0, None), err
    doc = json.loads((out / "lattice-dqn" / "cells" / "lattice-goal1-dqn.json").read_text())
    assert [b["run"] for b in doc["seeds"]] == ["model"] and doc["seed_count"] == 1
    block = doc["seeds"][0]
    assert doc["success_rate"] == block["success_rate"] and doc["success_ci95"] == block["success_ci95"]


def test_without_models_each_experiment_plays_the_model_eval_dqn_models_names(
    models_dir, inputs, tmp_path, monkeypatch, capsys
):
    import shutil

    shutil.copytree(models_dir / "predefined" / "seed-2", tmp_path / "data/models/predefined/seed-2")
    monkeypatch.chdir(tmp_path)  # the default: data/models/<model> of the current folder
    code, _out, err = run_main(_evaluate(inputs, tmp_path / "eval"), monkeypatch, capsys)
    assert code in (0, None), err
    doc = json.loads((tmp_path / "eval/lattice-dqn/cells/lattice-goal1-dqn.json").read_text())
    assert [(b["run"], b["model"]) for b in doc["seeds"]] == [("seed-2", "data/models/predefined/seed-2/model.zip")]
    params = yaml.safe_load(inputs[0].read_text())
    del params["eval"]["dqn_models"]["lattice"]
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params))
    args = _evaluate(inputs, tmp_path / "other")
    args[args.index("--params") + 1] = str(tmp_path / "params.yaml")
    code, _out, err = run_main(args, monkeypatch, capsys)
    assert code == 2 and "eval.dqn_models names no model for it" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "other").exists()


def _must_not_run(*args, **kwargs):
    raise AssertionError("a rollout ran")


@pytest.mark.parametrize(
    "layout, message",
    [
        ("empty", "no seed-<n> run folders"),
        ("no-model", "no model.zip"),
        ("badly-named", "expected a run folder named seed-<number>"),
        ("a-file", "is a file"),
        ("missing", "does not exist"),
        ("both", "exclude each other"),
        ("all-models", "give one model's folder, e.g."),
    ],
)
def test_a_bad_models_folder_is_one_line_exit_2_before_any_rollout(
    models_dir, inputs, tmp_path, monkeypatch, capsys, layout, message
):
    monkeypatch.setattr("herdflow.evaluate.cells.run_cells", _must_not_run)
    target = tmp_path / "models"
    extra: list[str] = []
    if layout == "a-file":
        target.write_text("not a folder")
    elif layout != "missing":
        target.mkdir()
    if layout == "no-model":
        (target / "seed-0").mkdir()
    if layout == "badly-named":
        (target / "seed-x").mkdir()
    if layout == "all-models":  # data/models itself, not one model's folder
        target = models_dir
    if layout == "both":
        extra = ["--model", str(models_dir / "predefined" / "seed-0" / "model.zip")]
        target = models_dir / "predefined"
    out = tmp_path / "eval"
    code, _out, err = run_main(_evaluate(inputs, out, "--models", str(target), *extra), monkeypatch, capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1 and message in err, err
    assert err.startswith("error: --models") and "Traceback" not in err
    assert not out.exists()


# --------------------------------------------------------------------------------------
# how the runs combine


@given(st.lists(st.floats(0.0, 1.0), min_size=1, max_size=8))
def test_the_spread_is_the_mean_lowest_and_highest_of_the_runs(rates):
    spread = seed_spread(rates)
    assert spread.values == tuple(rates) and spread.count == len(rates)
    assert (spread.low, spread.high) == (min(rates), max(rates))
    assert spread.low <= spread.mean <= spread.high
    assert spread.mean == pytest.approx(math.fsum(rates) / len(rates), abs=1e-12)


def test_no_run_or_a_value_that_is_not_finite_is_refused():
    for values in ([], [0.5, math.nan]):
        with pytest.raises(HerdflowError):
            seed_spread(values)
    with pytest.raises(HerdflowError):
        widest_interval([])


def _episode(seed: int, success: bool, steps: int) -> EpisodeMetrics:
    return EpisodeMetrics(seed, success, steps, 10.0, 2.0, 1.0, "success" if success else "timeout", 0.1, 2.0, 3.0)


@pytest.fixture(scope="module")
def lattice_cell():
    config = load_eval_config(load_params(REPO / "params.yaml"))
    return build_cells(config, experiments=["lattice"], methods=["dqn"])[0]


@settings(max_examples=60, deadline=None)
@given(st.data())
def test_a_cells_document_holds_the_runs_mean_and_each_runs_rate(lattice_cell, data):
    episodes = data.draw(st.integers(1, 12))
    wins = data.draw(st.lists(st.lists(st.booleans(), min_size=episodes, max_size=episodes), min_size=1, max_size=5))
    seeds = []
    for n, won in enumerate(wins):
        records = [_episode(lattice_cell.seed + k, w, 100 + 10 * n + k) for k, w in enumerate(won)]
        result = CellResult("lattice-goal1", "dqn", records, aggregate(records), 1.0, cpu_seconds=0.5)
        seeds.append(SeedResult(f"seed-{n}", n, f"m/seed-{n}/model.zip", result))
    doc = seeded_cell_json(lattice_cell, seeds)
    rates = [sum(won) / episodes for won in wins]
    assert doc["success_rate"] == pytest.approx(sum(rates) / len(rates))
    assert (doc["success_rate_min"], doc["success_rate_max"]) == (min(rates), max(rates))
    assert list(doc["seed_success_rates"].values()) == rates
    assert doc["successes"] == sum(map(sum, wins)) and doc["episodes"] == episodes
    intervals = [wilson_interval(sum(won), episodes) for won in wins]
    assert doc["success_ci95"] == [min(lo for lo, _ in intervals), max(hi for _, hi in intervals)]
    assert doc["success_ci95"][0] <= doc["success_rate"] <= doc["success_ci95"][1]
    assert [b["success_rate"] for b in doc["seeds"]] == rates
    won_steps = [100 + 10 * n + k for n, won in enumerate(wins) for k, w in enumerate(won) if w]
    if won_steps:  # the quality means: over every run's successful episodes
        assert doc["mean_completion_steps"] == pytest.approx(sum(won_steps) / len(won_steps))
    else:
        assert doc["mean_completion_steps"] is None
    # The runs' seconds are in the stage's timings file, not in the document (the same bytes every run).
    assert not {"worker_seconds", "cpu_seconds"} & {*doc, *(key for block in doc["seeds"] for key in block)}


# --------------------------------------------------------------------------------------
# params and DVC


def test_dvc_evaluate_dqn_stages_cover_every_experiment_with_the_model_eval_dqn_models_names():
    params = load_params(REPO / "params.yaml")
    models = load_eval_config(params).dqn_models
    assert models == {
        "lattice": "predefined",
        "pachinko": "predefined",
        "perturbed": "perturbed",
        "fear": "perturbed",
        "alignment": "perturbed",
        "separation-cohesion": "perturbed",
    }
    stage = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]["evaluate-dqn"]
    assert stage["foreach"] == "${eval.dqn_models}"
    for experiment, model in models.items():  # DVC's foreach over a mapping: ${key}, ${item}

        def render(text: str, experiment=experiment, model=model) -> str:
            return text.replace("${key}", experiment).replace("${item}", model)

        cmd = render(stage["do"]["cmd"])
        assert f"--group {experiment} " in cmd and cmd.endswith(f"--models data/models/{model}")
        assert f"data/models/{model}" in [render(d) for d in stage["do"]["deps"]]
        assert f"eval.{experiment}" in [render(p) for p in stage["do"]["params"]]
        assert f"data/eval/{experiment}-dqn/cells" in [render(o) for o in stage["do"]["outs"]]
    assert set(models) == set(params["eval"]["experiments"])


@pytest.mark.parametrize(
    "value, where",
    [
        ({"lattice": "predefined", "maze": "perturbed"}, "eval.dqn_models.maze"),
        ({"lattice": "Pre Defined"}, "eval.dqn_models.lattice"),
        ({"lattice": 3}, "eval.dqn_models.lattice"),
        (["predefined"], "eval.dqn_models"),
    ],
)
def test_bad_eval_dqn_models_name_the_key(value, where):
    params = load_params(REPO / "params.yaml")
    params = json.loads(json.dumps(params))
    params["eval"]["dqn_models"] = value
    with pytest.raises(ParamsError, match=where.replace(".", r"\.")):
        load_eval_config(params)


# --------------------------------------------------------------------------------------
# the report


def test_the_report_shows_the_runs_mean_each_seed_and_every_runs_curve(
    evaluated, models_dir, tmp_path, monkeypatch, capsys
):
    out = tmp_path / "report"
    args = ["report", "--eval", str(evaluated.parent), "--out", str(out), "--model-dir", str(models_dir)]
    (tmp_path / "params.yaml").write_text("report:\n  screenshots: false\n")  # no viewer: not what is tested
    code, _out, err = run_main([*args, "--params", str(tmp_path / "params.yaml")], monkeypatch, capsys)
    assert code in (0, None), err
    text = (out / "report.md").read_text()
    doc = json.loads((evaluated / "cells" / "lattice-goal1-dqn.json").read_text())
    mean = f"{doc['success_rate']:.2f} ({doc['success_rate_min']:.2f}-{doc['success_rate_max']:.2f}, 3 seeds)"
    assert mean in text
    assert "| condition | method | model | seed-0 | seed-2 | seed-10 |" in text  # the per-seed table
    assert "`predefined` 3 seeds, evaluated on lattice" in text
    assert "seed 2: budget_s" in text and "wall-clock cap" in text  # the capped run is said to differ
    assert (out / "learning_curve.png").is_file() and "![learning curve](learning_curve.png)" in text


def test_the_learning_curve_figure_draws_one_line_per_run():
    from herdflow.evaluate.report import figure_learning_curve, pyplot

    rows = [{**row, "model": model, "seed": str(seed)} for model in ("predefined", "perturbed") for seed in (0, 1)
            for row in _curve_rows(seed)]  # fmt: skip
    figure = figure_learning_curve(rows)
    for ax in figure.axes:
        assert [line.get_label() for line in ax.get_lines()] == [
            "predefined seed 0", "predefined seed 1", "perturbed seed 0", "perturbed seed 1"
        ]  # fmt: skip
        assert all(len(line.get_xdata()) == 3 for line in ax.get_lines())
    pyplot().close(figure)


def test_the_report_reads_each_run_folder_without_the_combined_files(models_dir):
    from stages.report import read_training

    runs, curve = read_training(models_dir)  # no data/models/train.json or learning_curves.csv here
    assert [(r["model"], r["seed"]) for r in runs] == [("predefined", 0), ("predefined", 2), ("predefined", 10)]
    assert [(row["model"], row["seed"]) for row in curve][::3] == [("predefined", "0"), ("predefined", "2"),
                                                                  ("predefined", "10")]  # fmt: skip


def test_the_report_reads_data_models_combined_files_first(tmp_path):
    from stages.report import read_training

    runs = [{"model": m, "seed": s, "stopped_by": "timesteps"} for m in ("predefined", "perturbed") for s in (0, 1)]
    (tmp_path / "train.json").write_text(json.dumps(runs))
    with (tmp_path / "learning_curves.csv").open("w", newline="") as handle:
        writer = csv.DictWriter(
            handle, fieldnames=["model", "seed", "timesteps", "success_rate", "mean_reward", "wall_s"]
        )
        writer.writeheader()
        for run in runs:
            writer.writerows({"model": run["model"], "seed": run["seed"], **row} for row in _curve_rows(run["seed"]))
    read_runs, curve = read_training(tmp_path)
    assert read_runs == runs and len(curve) == 3 * len(runs)
    (tmp_path / "train.json").write_text('{"model": "predefined"')
    with pytest.raises(HerdflowError, match="train.json: not valid JSON"):
        read_training(tmp_path)
