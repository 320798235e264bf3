"""Evaluation: Wilson intervals and aggregates, the experiment suites, the cell
runner, ``herdflow evaluate`` / ``herdflow report``, and a tiny end-to-end ``dvc repro``."""

from __future__ import annotations

import difflib
import json
import math
import os
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import make_scenario, needs_vulkan
from typer.testing import CliRunner

from herdflow.errors import ParamsError
from herdflow.evaluate.cells import CellContext, CellWorker, chunks, run_cells
from herdflow.evaluate.metrics import wilson_interval
from herdflow.evaluate.suites import EXPERIMENTS, build_cells, load_eval_config, perturbed_maps
from herdflow.loader import load_params
from herdflow.scenario.layouts import ScenariosConfig, generate_all
from herdflow.shepherds.params import ShepherdsParams
from herdflow.sim import Coefficients, SimParams
from stages.cli import app

REPO = Path(__file__).resolve().parents[1]
VENV_BIN = Path(sys.executable).parent


# --------------------------------------------------------------------------------------
# Wilson intervals (hand-computed values and aggregates: tests/test_metrics.py)


def _binomial_pmf(k: int, n: int, p: float) -> float:
    return math.comb(n, k) * p**k * (1 - p) ** (n - k)


def test_wilson_interval_symmetry_and_narrowing():
    for n in (7, 50, 200):
        for k in range(n + 1):
            lo, hi = wilson_interval(k, n)
            mirror_lo, mirror_hi = wilson_interval(n - k, n)
            assert 0.0 <= lo <= k / n <= hi <= 1.0
            assert lo == pytest.approx(1 - mirror_hi, abs=1e-12) and hi == pytest.approx(1 - mirror_lo, abs=1e-12)
    widths = [np.subtract(*wilson_interval(n // 2, n)[::-1]) for n in (10, 50, 200)]
    assert widths[0] > widths[1] > widths[2]


@pytest.mark.parametrize("p", [0.1, 0.5, 0.8])
def test_wilson_interval_covers_about_95_percent(p):
    # Exact coverage (sum of binomial probabilities of the k whose interval holds p).
    n = 50
    coverage = sum(
        _binomial_pmf(k, n, p) for k in range(n + 1) if wilson_interval(k, n)[0] <= p <= wilson_interval(k, n)[1]
    )
    assert 0.92 <= coverage <= 0.99


# --------------------------------------------------------------------------------------
# suites


@pytest.fixture(scope="module")
def repo_params() -> dict:
    return load_params(REPO / "params.yaml")


def test_suites_build_every_cell_of_the_papers_experiments(repo_params):
    config = load_eval_config(repo_params)
    cells = build_cells(config, Coefficients())
    s = config.settings
    conditions = (
        len(s["lattice"].values)
        + len(s["pachinko"].values)
        + len(s["perturbed"].values) * len(s["perturbed"].sheep)
        + len(s["fear"].values)
        + len(s["alignment"].values)
        + len(s["separation-cohesion"].values)
    )
    assert len(cells) == conditions * len(config.methods)
    assert len({c.id for c in cells}) == len(cells)
    by_id = {c.id: c for c in cells}
    lattice = by_id["lattice-goal3-complex-rule"]
    assert (lattice.group, lattice.scenario, lattice.sheep, lattice.field_environment) == (
        1,
        "lattice-goal3",
        7,
        "lattice-goal3",
    )
    assert lattice.coefficients.uniform == (("alignment", 8.0, 12.0),)
    perturbed = by_id["perturbed-2gap-8sheep-simple-rule"]
    assert (perturbed.group, perturbed.scenario, perturbed.gaps, perturbed.sheep) == (2, None, 2, 8)
    assert perturbed.field_environment == "three-layer-3gap"
    assert {c.sheep for c in cells if c.experiment == "perturbed"} == {7, 8}
    fear = [c for c in cells if c.experiment == "fear"]
    assert {c.sheep for c in fear} == {3} and all(c.scenario == "three-layer-3gap" for c in fear)
    assert all(c.coefficients.base.fear == c.x_value for c in fear)
    pairs = [c for c in cells if c.experiment == "separation-cohesion"]
    assert all(
        (c.coefficients.base.separation, c.coefficients.base.cohesion) == tuple(map(float, c.x_value.split("/")))
        for c in pairs
    )
    assert all(c.group == 3 and c.sheep == 8 for c in pairs)


def test_methods_of_one_condition_share_seeds_and_draws(repo_params):
    cells = build_cells(load_eval_config(repo_params))
    rows: dict = {}
    for c in cells:
        rows.setdefault(c.condition, []).append(c)
    for group in rows.values():
        assert len({(c.seed, c.draw_seed, c.map_seed, c.episodes) for c in group}) == 1
        first = group[0].draw_coefficients()
        assert all(c.draw_coefficients() == first for c in group)
    draws = rows["perturbed-1gap-7sheep"][0].draw_coefficients()
    assert all(13.0 <= c.alignment <= 17.0 for c in draws)
    assert len({c.alignment for c in draws}) == len(draws)  # drawn per episode
    assert rows["perturbed-1gap-7sheep"][0].draw_seed != rows["perturbed-1gap-8sheep"][0].draw_seed


def test_an_experiment_may_give_one_step_limit_per_value(repo_params):
    params = json.loads(json.dumps(repo_params))
    params["eval"]["scale"] = "laptop"  # the laptop counts are the ones this test edits
    params["eval"]["lattice"]["max_steps"] = [1000, 2000, 3000, 4000, 5000]
    cells = build_cells(load_eval_config(params), experiments=["lattice"], methods=["simple-rule"])
    assert [c.max_steps for c in cells] == [1000, 2000, 3000, 4000, 5000]
    params["eval"]["lattice"]["max_steps"] = [1000, 2000]
    with pytest.raises(ParamsError, match="eval.lattice.max_steps"):
        load_eval_config(params)


def test_scale_paper_is_one_switch(repo_params):
    params = json.loads(json.dumps(repo_params))
    params["eval"]["scale"] = "paper"
    config = load_eval_config(params)
    assert config.settings["lattice"].episodes == 50
    assert config.settings["lattice"].max_steps == (2500, 3500, 3500, 4500, 4500)  # one per goal
    assert (config.settings["perturbed"].episodes, config.settings["perturbed"].max_steps) == (200, 11000)
    assert config.settings["fear"].max_steps == 8000


@pytest.mark.parametrize(
    "path, value, message",
    [
        (("scale",), "huge", "eval.scale"),
        (("methods",), ["complex-rule", "magic"], "eval.methods[1]"),
        (("lattice", "values"), [1, 9], "eval.lattice.values[1]"),
        (("perturbed", "ranges"), {"alignment": [17.0, 13.0]}, "eval.perturbed.ranges.alignment"),
        (("fear", "episodes"), 0, "eval.fear.episodes"),
        (("fear", "bogus"), 1, "eval.fear.bogus"),
    ],
)
def test_bad_eval_params_name_the_key(repo_params, path, value, message):
    params = json.loads(json.dumps(repo_params))
    target = params["eval"]
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = value
    with pytest.raises(ParamsError, match=message.replace("[", r"\[").replace("]", r"\]")):
        load_eval_config(params)


def test_perturbed_maps_follow_the_scenarios_stage_recipe():
    cfg = ScenariosConfig(
        seed=2024, lattice_goals=(), pachinko_goals=(), three_layer_gaps=(2,), perturbed_per_variant=2
    )
    stage = generate_all(cfg)
    ours = perturbed_maps(2, 2, 2024, cfg.perturbation, cfg.max_steps.three_layer, cfg.geometry)
    for k, scenario in enumerate(ours):
        assert scenario == stage[f"three-layer-2gap-p{k:03d}"]
        assert scenario.meta["gaps"] == 2  # keep_gap_count
    assert perturbed_maps(2, 1, 2024, cfg.perturbation, cfg.max_steps.three_layer, first=1)[0] == ours[1]


# --------------------------------------------------------------------------------------
# the cell runner


def test_chunks_cover_every_episode_once():
    for episodes in (1, 3, 4, 9, 200):
        for workers in (1, 2, 3):
            parts = chunks(episodes, workers)
            assert sum(n for _, n in parts) == episodes
            assert [f for f, _ in parts] == list(np.cumsum([0] + [n for _, n in parts[:-1]]))


def _tiny_cells(repo_params, methods=("complex-rule",), experiments=("lattice",), episodes=8, max_steps=60):
    config = load_eval_config(repo_params)
    settings = {e: replace(s, episodes=episodes, max_steps=max_steps) for e, s in config.settings.items()}
    config = replace(config, settings=settings)
    return [c for c in build_cells(config, experiments=experiments, methods=methods)][:2]


def _context(cells) -> CellContext:
    fixed = {c.scenario: make_scenario(name=c.scenario) for c in cells if c.scenario}
    return CellContext(SimParams(), ShepherdsParams(), fixed, {})


def test_chunked_episodes_equal_one_batch(repo_params):
    cells = _tiny_cells(repo_params)
    context = _context(cells)
    whole = run_cells(cells, context, workers=1)
    worker = CellWorker(context)
    for cell in cells:
        halves = worker.run(cell, 0, 3)[0] + worker.run(cell, 3, 5)[0]
        assert halves == whole[cell.id].episodes
        assert [ep.seed for ep in halves] == list(range(cell.seed, cell.seed + cell.episodes))


def test_worker_processes_give_the_same_numbers(repo_params):
    """eval.workers spreads chunks over spawned processes; every episode is unchanged."""
    cells = _tiny_cells(repo_params, episodes=8, max_steps=30)
    context = _context(cells)
    alone = run_cells(cells, context, workers=1)
    spread = run_cells(cells, context, workers=2)
    assert chunks(8, 2) == [(0, 4), (4, 4)]
    for cell in cells:
        assert spread[cell.id].episodes == alone[cell.id].episodes
        assert spread[cell.id].summary == alone[cell.id].summary


def test_perturbed_cell_runs_one_map_per_episode(repo_params):
    cells = _tiny_cells(repo_params, methods=("simple-rule",), experiments=("perturbed",), episodes=3, max_steps=30)
    result = run_cells(cells[:1], _context(cells), workers=1)[cells[0].id]
    assert len(result.episodes) == 3 and result.scenario == "three-layer-0gap-p000..p002"


# --------------------------------------------------------------------------------------
# the commands

runner = CliRunner()


def test_evaluate_rejects_bad_options_and_writes_nothing(tmp_path):
    out = tmp_path / "eval"
    for args, message in (
        (["--cell", "no-such-cell"], "--cell"),
        (["--group", "9"], "--group"),
        (["--method", "magic"], "--method"),
        (["--method", "dqn", "--group", "fear", "--model", str(tmp_path / "none.zip")], "dqn"),
    ):
        result = runner.invoke(app, ["evaluate", "--params", str(REPO / "params.yaml"), "--out", str(out), *args])
        assert result.exit_code != 0 and message in str(result.exception or result.output)
    assert not out.exists()


def _cell_document(experiment, method, condition, x_name, x_value, sheep, rate, episodes=10):
    successes = round(rate * episodes)
    lo, hi = wilson_interval(successes, episodes)
    quality = None if successes == 0 else 1.0
    return {
        "cell": f"{condition}-{method}",
        "experiment": experiment,
        "group": 1,
        "method": method,
        "condition": condition,
        "scenario": condition,
        "gaps": None,
        "field_environment": condition,
        "sheep": sheep,
        "coefficients": "S 1, A 8-12, C 5, O 10, Fe 10",
        "max_steps": 100,
        "seed": 0,
        "map_seed": None,
        "x_name": x_name,
        "x_value": x_value,
        "episodes": episodes,
        "success_rate": successes / episodes,
        "success_ci95": [lo, hi],
        "successes": successes,
        "mean_completion_steps": quality and 50.0,
        "std_completion_steps": quality and 5.0,
        "mean_path_length_m": quality and 20.0,
        "std_path_length_m": quality and 2.0,
        "mean_max_radius_m": quality and 3.0,
        "std_max_radius_m": quality and 0.5,
        "mean_energy_per_s": quality and 2.0,
        "std_energy_per_s": quality and 0.2,
        "worker_seconds": 1.0,
        "cpu_seconds": 0.5,
        "scale": "laptop",
        "runs": [],
    }


def test_report_draws_every_figure_and_the_paper_side_by_side(tmp_path):
    eval_dir = tmp_path / "eval"
    docs = [
        _cell_document("lattice", m, f"lattice-goal{g}", "goal", g, 7, 0.5)
        for g in (1, 2)
        for m in ("complex-rule", "field-flow")
    ]
    docs += [
        _cell_document("fear", "complex-rule", f"fear-{v:g}", "fear", v, 3, r) for v, r in ((5.0, 0.0), (25.0, 0.8))
    ]
    docs += [
        _cell_document(
            "separation-cohesion", "simple-rule", "separation-cohesion-1-5", "separation/cohesion", "1/5", 8, 0.3
        )
    ]
    for d in docs:
        folder = eval_dir / f"{d['experiment']}-{d['method']}" / "cells"
        folder.mkdir(parents=True, exist_ok=True)
        (folder / f"{d['cell']}.json").write_text(json.dumps(d))
    out = tmp_path / "report"
    result = runner.invoke(app, ["report", "--eval", str(eval_dir), "--out", str(out)])
    assert result.exit_code == 0, result.output
    names = {p.name for p in out.iterdir()}
    assert {
        "report.md",
        "fig5_goals.png",
        "fig6_perturbed.png",
        "fig7_fear.png",
        "fig8_alignment.png",
        "fig9_separation_cohesion.png",
        "fig10_quality.png",
    } <= names
    text = (out / "report.md").read_text()
    assert "0.84" in text and "0.68" in text  # the paper's lattice goal 1 (DRL+PF, simple rule)
    assert "0.50 [" in text and "dvc repro evaluate@" in text and "fear > 20" in text


def test_pick_recordings_takes_the_preferred_method_of_each_group():
    from herdflow.evaluate.markdown import pick_recordings

    docs = [
        {**_cell_document("lattice", m, f"lattice-goal{g}", "goal", g, 7, 0.5), "group": 1}
        for g in (2, 1)
        for m in ("field-flow", "simple-rule", "complex-rule")
    ]
    docs += [
        {**_cell_document("fear", m, f"fear-{v:g}", "fear", v, 3, 0.5), "group": 3}
        for v in (25.0, 5.0)
        for m in ("field-flow", "simple-rule")
    ]
    recorded = {d["cell"] for d in docs} - {"lattice-goal1-complex-rule"}
    chosen = pick_recordings(docs, ("complex-rule", "simple-rule"), lambda d: d["cell"] in recorded)
    # Group 1: complex rule's first recorded cell (goal 1 has none); group 3: no complex rule, so simple.
    assert {g: d["cell"] for g, d in chosen.items()} == {1: "lattice-goal2-complex-rule", 3: "fear-5-simple-rule"}
    assert pick_recordings(docs, ("strombom",), lambda d: True) == {}


def _recorded_eval_dir(tmp_path: Path) -> Path:
    """An evaluate folder with two groups' cells and a real recording for each."""
    from herdflow.evaluate.runner import run_rollout
    from herdflow.record import write_recording
    from herdflow.shepherds import make_shepherd

    eval_dir = tmp_path / "eval"
    scenario = make_scenario()
    for experiment, group, condition in (("lattice", 1, "lattice-goal1"), ("fear", 3, "fear-5")):
        doc = {**_cell_document(experiment, "complex-rule", condition, "x", 1, 5, 0.5), "group": group}
        folder = eval_dir / f"{experiment}-complex-rule"
        (folder / "cells").mkdir(parents=True)
        (folder / "cells" / f"{doc['cell']}.json").write_text(json.dumps(doc))
        result = run_rollout(
            scenario, make_shepherd("complex-rule"), episodes=2, n_sheep=5, max_steps=40, record_every=5
        )
        write_recording(folder / "recordings" / f"{doc['cell']}.rrd", scenario, result.traces)
    return eval_dir


def _report_params(tmp_path: Path, **report) -> Path:
    params = yaml.safe_load((REPO / "params.yaml").read_text())
    params["report"].update(report)
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params, sort_keys=False))
    return path


@needs_vulkan
def test_report_embeds_one_viewer_picture_per_group(tmp_path):
    from PIL import Image

    eval_dir, out = _recorded_eval_dir(tmp_path), tmp_path / "report"
    result = runner.invoke(
        app,
        [
            "report",
            "--eval",
            str(eval_dir),
            "--out",
            str(out),
            "--params",
            str(_report_params(tmp_path, window_size="640x400")),
        ],
    )
    assert result.exit_code == 0, result.output
    text = (out / "report.md").read_text()
    for group, cell in ((1, "lattice-goal1-complex-rule"), (3, "fear-5-complex-rule")):
        pixels = np.asarray(Image.open(out / f"viewer-group{group}.png").convert("RGB"), dtype=float)
        assert pixels.shape[1] >= 640 and pixels.std() > 10.0  # a real picture, not blank
        assert f"](viewer-group{group}.png)" in text and f"`{cell}`" in text
    assert "viewer-group2.png" not in text  # no group 2 cells here


def test_report_finds_the_recordings_under_recordings_and_else_beside_their_cells(tmp_path, monkeypatch):
    from herdflow.record import viewer as view

    shown = []

    def fake_screenshot(recording, out, window_size="1200x800", timeout_s=1.0):
        shown.append(Path(recording))
        Path(out).write_bytes(b"a picture")

    monkeypatch.setattr(view, "screenshot", fake_screenshot)
    eval_dir, recordings = tmp_path / "eval", tmp_path / "recordings"
    for experiment, group, condition in (("lattice", 1, "lattice-goal1"), ("fear", 3, "fear-5")):
        doc = {**_cell_document(experiment, "complex-rule", condition, "x", 1, 5, 0.5), "group": group}
        (eval_dir / f"{experiment}-complex-rule" / "cells").mkdir(parents=True)
        (eval_dir / f"{experiment}-complex-rule" / "cells" / f"{doc['cell']}.json").write_text(json.dumps(doc))
    moved = recordings / "lattice-complex-rule" / "lattice-goal1-complex-rule.rrd"  # evaluate --recordings
    beside = eval_dir / "fear-complex-rule" / "recordings" / "fear-5-complex-rule.rrd"  # evaluate without it
    for path in (moved, beside):
        path.parent.mkdir(parents=True)
        path.write_bytes(b"RRF2")
    out = tmp_path / "report"
    args = ["report", "--eval", str(eval_dir), "--out", str(out), "--params", str(_report_params(tmp_path))]
    result = runner.invoke(app, [*args, "--recordings", str(recordings)])
    assert result.exit_code == 0, result.output
    assert shown == [moved, beside]
    text = (out / "report.md").read_text()
    assert f"Recording: `{moved}`" in text and f"Recording: `{beside}`" in text


def test_report_without_a_working_viewer_says_why_and_still_writes(tmp_path, monkeypatch):
    from herdflow.errors import HerdflowError
    from herdflow.record import viewer as view

    def no_viewer(recording, out, window_size="1200x800", timeout_s=1.0):
        raise HerdflowError(f"{recording}: no Vulkan adapter")

    monkeypatch.setattr(view, "screenshot", no_viewer)
    eval_dir, out = _recorded_eval_dir(tmp_path), tmp_path / "report"
    result = runner.invoke(
        app, ["report", "--eval", str(eval_dir), "--out", str(out), "--params", str(_report_params(tmp_path))]
    )
    assert result.exit_code == 0, result.output
    text = (out / "report.md").read_text()
    assert text.count("_No picture: the headless viewer failed") == 2 and "make viewer-deps" in text
    assert not list(out.glob("viewer-group*.png"))
    off = runner.invoke(
        app,
        [
            "report",
            "--eval",
            str(eval_dir),
            "--out",
            str(out),
            "--params",
            str(_report_params(tmp_path, screenshots=False)),
        ],
    )
    assert off.exit_code == 0 and "viewer" not in (out / "report.md").read_text().split("## Figures")[1]


def test_report_without_evaluation_is_one_error(tmp_path):
    result = runner.invoke(app, ["report", "--eval", str(tmp_path / "missing"), "--out", str(tmp_path / "r")])
    assert result.exit_code != 0 and not (tmp_path / "r").exists()


# --------------------------------------------------------------------------------------
# the whole pipeline on minute parameters


def _minute_params(params: dict) -> dict:
    """Every stage at the smallest size that still exercises it."""
    s = params["scenarios"]
    s["lattice_goals"], s["pachinko_goals"] = [1, 2, 3, 4, 5], [1, 2, 3]  # the field stage's foreach needs them
    s["perturbed_per_variant"] = 1
    s["max_steps"] = {"lattice": 200, "pachinko": 200, "three_layer": 200}
    f = params["field"]["optimize"]
    f.update(
        {
            "runs": 1,
            "beta_grid": [0.0, 1.0, 0.5],
            "gamma_grid": [1.0, 6.0, 5.0],
            "delta_grid": [0.0, 1.0, 1.0],
            "max_steps": 100,
            "workers": 1,
        }
    )
    if "train" in params:
        params["train"].update(
            {
                "timesteps": 64,
                "learning_starts": 16,
                "buffer_size": 256,
                "batch_size": 8,
                "target_update_interval": 32,
                "n_envs": 2,
                "checkpoint_every": 64,
                "eval_every": 64,
                "eval_episodes": 1,
                "budget_s": None,
                "gradient_steps": 1,
                # Rule labels on the learner's transitions; rule demonstrations
                # need won episodes, which 200-step maps do not give (their
                # collection has its own test).
                "demos": "none",
                "expert": "complex-rule",
                "pretrain_steps": 0,
            }
        )
    params["report"]["screenshots"] = False
    e = params["eval"]
    e["experiments"] = ["lattice", "perturbed"]  # groups 1 and 2 (group 3's cells: the suite tests)
    # The evaluate-dqn stages: one per experiment eval.dqn_models names (both models).
    e["dqn_models"] = {name: e["dqn_models"][name] for name in e["experiments"]}
    e["methods"] = [m for m in e["methods"] if m in ("complex-rule", "field-flow")]
    e["scale"] = "laptop"  # the tiny counts below are the laptop ones
    e["workers"] = 1
    e["lattice"]["values"] = [1]
    e["perturbed"]["values"], e["perturbed"]["sheep"] = [1], [7]
    e["fear"]["values"] = [5.0, 25.0]
    for name in EXPERIMENTS:
        e[name]["episodes"], e[name]["max_steps"] = 2, 200
    if "distill" in params:  # the perturbed model's frames student, as tiny as the state runs, on its experiment
        params["distill"]["models"] = ["perturbed"]
        params["distill"]["experiments"] = ["perturbed"]
        params["distill"]["workers"] = 1
        params["distill"]["train"].update(
            {
                "buffer_size": 256,
                "batch_size": 8,
                "eval_every": 64,
                "stop_steps": 64,
                "budget_s": None,
                "teacher_drive_steps": 32,
            }
        )
    return params


def test_pipeline_end_to_end_in_a_copy(tmp_path):
    """`dvc repro` of every stage on minute parameters in a copy of the tracked files; then
    stages forced again (evaluate cells with their recordings, a learned
    shepherd's cells) leave `dvc.lock` byte for byte as it was."""
    files = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, capture_output=True, check=True).stdout.split(b"\0")
    copy = tmp_path / "repo"
    for name in filter(None, (f.decode() for f in files)):
        source = REPO / name
        if source.is_file():
            (copy / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, copy / name)
    (copy / "dvc.lock").unlink(missing_ok=True)  # the main tree's state means nothing here
    params = _minute_params(yaml.safe_load((copy / "params.yaml").read_text()))
    (copy / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    env = {
        **os.environ,
        "PATH": f"{VENV_BIN}{os.pathsep}{os.environ.get('PATH', '')}",
        "DVC_NO_ANALYTICS": "1",
        "GIT_AUTHOR_NAME": "t",
        "GIT_AUTHOR_EMAIL": "t@t",
        "GIT_COMMITTER_NAME": "t",
        "GIT_COMMITTER_EMAIL": "t@t",
    }
    env.setdefault("NUMBA_CACHE_DIR", str(VENV_BIN.parent / "numba-cache"))
    subprocess.run(["git", "init", "-q"], cwd=copy, check=True, env=env)

    def dvc(*args: str) -> str:
        done = subprocess.run([str(VENV_BIN / "dvc"), *args], cwd=copy, env=env, capture_output=True, text=True)
        assert done.returncode == 0, f"dvc {' '.join(args)} failed:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
        return done.stdout

    dvc("repro")
    stages = yaml.safe_load((copy / "dvc.yaml").read_text())["stages"]
    assert {"scenarios", "field", "evaluate", "report"} <= set(stages)
    assert (copy / "data/scenarios/lattice-goal1.yaml").is_file()
    assert (copy / "data/fields/three-layer-3gap/field.json").is_file()
    if "train" in stages:
        # One run folder per model and seed (data/models/<model>/seed-<n>/), each with its periodic evaluation.
        runs = sorted(copy.glob("data/models/*/seed-*/model.zip"))
        assert {p.parent.parent.name for p in runs} == set(params["eval"]["dqn_models"].values())
        # Each run's evaluation recordings: in data/recordings, which no stage declares.
        assert all(
            list((copy / "data/recordings/train" / p.parent.parent.name / p.parent.name).glob("eval-*.rrd"))
            for p in runs
        )
    # Every recording the pipeline wrote (evaluate cells, train evaluations) is in data/recordings
    # and passes the viewer's check.
    recordings = sorted(copy.glob("data/**/*.rrd"))
    assert recordings and all(r.is_relative_to(copy / "data/recordings") for r in recordings)
    assert (copy / "data/recordings/lattice-complex-rule/lattice-goal1-complex-rule.rrd") in recordings
    home = tmp_path / "home"
    (home / "run").mkdir(parents=True, mode=0o700)
    rerun_env = {**env, "HOME": str(home), "XDG_RUNTIME_DIR": str(home / "run")}
    checked = subprocess.run(
        [str(VENV_BIN / "rerun"), "rrd", "verify", *map(str, recordings)], env=rerun_env, capture_output=True, text=True
    )
    assert checked.returncode == 0, checked.stdout[-3000:] + checked.stderr[-3000:]
    for experiment in params["eval"]["experiments"]:
        for method in params["eval"]["methods"]:
            folder = copy / "data/eval" / f"{experiment}-{method}"
            metrics = json.loads((folder / "metrics.json").read_text())
            assert metrics and all(0.0 <= m["success_rate"] <= 1.0 for m in metrics.values())
            assert (folder / "summary.csv").is_file() and any((folder / "cells").iterdir())
    played = {"dqn": list(params["eval"]["dqn_models"]), "dqn-frames": params.get("distill", {}).get("experiments", [])}
    for (
        method,
        experiments,
    ) in played.items():  # the learned shepherds: every seed of their model, their mean and each seed
        for experiment in experiments:
            metrics = json.loads((copy / "data/eval" / f"{experiment}-{method}/metrics.json").read_text())
            assert metrics and all(m["seed_count"] == len(m["per_seed"]) >= 1 for m in metrics.values())
    if "distill" in stages:  # the students see the frames; the report names them beside the state models
        summary = json.loads((copy / "data/models-frames/perturbed/seed-0/train.json").read_text())
        assert summary["observation"] == "frames" and summary["stage"]["teacher"].endswith("seed-0/model.zip")
        text = (copy / "data/report/report.md").read_text()
        assert "DRL+PF (frames, distilled) (ours)" in text and "DRL+PF (state) (ours)" in text
    report = copy / "data/report"
    assert (report / "report.md").is_file() and len(list(report.glob("fig*.png"))) == 6
    # No viewer pictures asked (they have their own test: each costs seconds where a Vulkan driver is).
    assert not list(report.glob("viewer-group*.png"))
    assert "Data and pipelines are up to date" in dvc("status")
    shown = dvc("metrics", "show")
    assert "data/eval/perturbed-complex-rule/metrics.json" in shown and "success_rate" in shown
    # A re-run on the same machine leaves dvc.lock as it was: the outputs are the same bytes
    # (the recordings, whose bytes differ, are rewritten outside them).
    lock = (copy / "dvc.lock").read_bytes()
    recording = copy / "data/recordings/lattice-complex-rule/lattice-goal1-complex-rule.rrd"
    before = recording.stat().st_mtime_ns
    # (The train stage's runs again leave their outputs as they were: tests/test_deterministic_outputs.py.)
    again = ["scenarios", "evaluate@lattice-complex-rule"]
    again += ["evaluate-dqn@lattice"] if "train" in stages else []
    dvc("repro", "--force", "--single-item", *again)  # these stages only, not every stage before them
    assert recording.stat().st_mtime_ns != before  # written again
    changed = difflib.unified_diff(
        lock.decode().splitlines(), (copy / "dvc.lock").read_text().splitlines(), lineterm=""
    )
    assert (copy / "dvc.lock").read_bytes() == lock, "\n".join(list(changed)[:60])
    assert "Data and pipelines are up to date" in dvc("status")


def test_the_reports_learner_section_names_the_labelling_rule_and_its_roadmap():
    from herdflow.evaluate.markdown import learner_section

    training = {
        "observation": "state",
        "timesteps": 10,
        "stage": {"expert": "complex-rule", "expert_roadmap_nodes": 400},
    }
    text = "\n".join(learner_section(training, [], []))
    assert "`complex-rule` on a 400-node roadmap." in text
    training["stage"]["expert_roadmap_nodes"] = None  # the rules' own roadmap: nothing to add
    text = "\n".join(learner_section(training, [], []))
    assert "`complex-rule`. " in text and "roadmap" not in text


def test_the_reports_learner_section_says_which_model_the_rows_come_from():
    from herdflow.evaluate.markdown import learner_section

    training = {"observation": "state", "timesteps": 10, "stage": {"expert": "complex-rule"}}
    assert "The rows' model" not in "\n".join(learner_section(training, [], []))  # an older summary
    training["model"] = {"keep": "best", "timesteps": 8, "eval_success_rate": 0.75, "eval_mean_reward": 3.5}
    text = "\n".join(learner_section(training, [], []))
    assert "model is the best one (`train.keep`): 8 agent steps, success 0.75 and mean return 3.5 on those" in text


def test_the_reports_text_names_the_pipelines_files_only_where_the_stage_gives_them():
    from herdflow.evaluate.markdown import report_markdown
    from stages.report import PIPELINE_TEXT

    docs = [_cell_document("lattice", "complex-rule", "lattice-goal1", "goal", 1, 7, 0.5)]
    runs = [{"model": "predefined", "seed": 0}, {"model": "predefined", "seed": 1}]
    bare = report_markdown(docs, ["fig5_goals.png"], training=runs, ablation=[{"row": "a"}])
    assert "data/" not in bare and "dvc" not in bare and "## Re-running" not in bare
    text = report_markdown(docs, ["fig5_goals.png"], training=runs, ablation=[{"row": "a"}], pipeline=PIPELINE_TEXT)
    assert "2 training runs (`herdflow train`; each row one run folder `data/models/<model>/seed-<n>/`):" in text
    assert "e.g. `herdflow evaluate --cell lattice-goal1-complex-rule`." in text and "`experiments/run.sh`" in text


def test_a_summary_row_leaves_a_missing_mean_empty():
    from herdflow.evaluate.summary import SUMMARY_COLUMNS, folder_metrics, summary_rows

    failed = _cell_document("lattice", "complex-rule", "lattice-goal1", "goal", 1, 7, 0.0)  # no success: no means
    played = _cell_document("lattice", "complex-rule", "lattice-goal2", "goal", 2, 7, 0.5)
    played["mean_energy_per_s"] = float("nan")
    rows = summary_rows([failed, played])
    assert [list(row)[: len(SUMMARY_COLUMNS)] for row in rows] == [list(SUMMARY_COLUMNS)] * 2
    assert rows[0]["mean_completion_steps"] == "" and rows[1]["mean_energy_per_s"] == ""
    assert rows[1]["mean_completion_steps"] == 50.0 and rows[1]["ci95_low"] == played["success_ci95"][0]
    assert folder_metrics([failed, played])["lattice-goal2"]["success_rate"] == 0.5
