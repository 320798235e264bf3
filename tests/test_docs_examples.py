"""The files that users run or copy: the example maps of docs/maps/, and the scripts of
experiments/ that reproduce docs/benchmarks.md (experiments/authors-cpp/) and the ablation
of docs/learning.md. These tests keep them loadable and runnable as the code changes."""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from herdflow.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
EXPERIMENTS = ROOT / "experiments"
MAPS = sorted((DOCS / "maps").glob("*.yaml"))
SCRIPTS = sorted(EXPERIMENTS.glob("**/*.sh"))


def test_the_docs_have_example_maps_and_experiments_have_scripts():
    assert MAPS, "docs/maps/ has no example maps"
    assert {p.name for p in SCRIPTS} >= {"run.sh", "side_by_side.sh", "time_runs.sh"}


def test_docs_hold_documents_not_scripts():
    scripts = [p for p in DOCS.rglob("*") if p.suffix in {".py", ".sh"}]
    assert not scripts, f"scripts belong in experiments/: {scripts}"


@pytest.mark.parametrize("path", sorted(EXPERIMENTS.glob("**/*.py")), ids=lambda p: str(p.relative_to(EXPERIMENTS)))
def test_experiments_import_only_public_names_of_the_library(path):
    private = [
        f"{node.module}.{alias.name}"
        for node in ast.walk(ast.parse(path.read_text()))
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] in ("herdflow", "stages")
        for alias in node.names
        if alias.name.startswith("_")
    ]
    assert not private, f"{path.name} imports private names: {private}"


@pytest.mark.parametrize("path", MAPS, ids=lambda p: p.name)
def test_every_example_map_passes_the_scenario_check(path):
    # As `herdflow scenario check` does: schema, geometry, reachable goal, herdable.
    scenario = load_scenario(path, herdable=True)
    assert scenario.name and scenario.obstacles and scenario.summary()


@pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")
@pytest.mark.parametrize("path", SCRIPTS, ids=lambda p: str(p.relative_to(EXPERIMENTS)))
def test_every_experiments_script_parses(path):
    result = subprocess.run(["bash", "-n", str(path)], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr


def test_to_authors_env_writes_an_environment_of_an_example_map(tmp_path):
    out_sh, out_obj = tmp_path / "map.sh", tmp_path / "map.obj"
    subprocess.run(
        [
            sys.executable,
            str(EXPERIMENTS / "authors-cpp" / "to_authors_env.py"),
            str(MAPS[0]),
            str(out_sh),
            str(out_obj),
            "env/objs/map.obj",
        ],
        check=True,
    )
    assert "geo = env/objs/map.obj" in out_sh.read_text()
    assert any(line.startswith("v ") for line in out_obj.read_text().splitlines())


def test_ablation_params_for_writes_a_row_of_the_repository_params(tmp_path):
    target = tmp_path / "params.yaml"
    subprocess.run(
        [
            sys.executable,
            str(EXPERIMENTS / "params_for.py"),
            str(ROOT / "params.yaml"),
            str(target),
            "480",
            "20",
            "expert=none",
            "torch_threads=null",
        ],
        check=True,
    )
    params = yaml.safe_load(target.read_text())
    assert params["train"]["budget_s"] == 480.0 and params["train"]["expert"] == "none"
    assert params["eval"]["perturbed"]["sheep"] == [7] and params["eval"]["perturbed"]["episodes"] == 20


@pytest.mark.slow  # a probe of docs/learning.md end to end (pytest -m slow): the suite's time limit
@pytest.mark.parametrize(
    "script, arguments",
    [
        (
            "action_scale.py",
            ["--demos", "1", "--bc-steps", "2", "--rounds", "1", "--round-decisions", "2", "--round-steps", "2"]
            + ["--batch", "4", "--eval-episodes", "2", "--eval-steps", "10", "--waypoint-m", "3", "--stop"]
            + ["--labels", "geometry", "--from-goal", "5"],
        ),
        (
            "privileged_clone.py",
            ["--rule-decisions", "3", "--rounds", "1", "--round-decisions", "2", "--steps", "2", "--eval-steps", "10"]
            + ["--obstacle-rays", "4"],
        ),
        (
            "label_ceiling.py",
            ["--decisions", "2", "--rule-episodes", "2", "--eval-steps", "10", "--roadmap-nodes", "40"],
        ),
        ("flock_side_probe.py", ["--mode", "rule", "--episodes", "2", "--eval-steps", "10"]),
    ],
)
def test_the_cloning_experiments_run_end_to_end_on_tiny_settings(script, arguments, tmp_path):
    out = ["--out", str(tmp_path)] if script == "action_scale.py" else []
    result = subprocess.run(
        [sys.executable, str(EXPERIMENTS / script), "tiny", *arguments, *out],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    stages = [line for line in result.stdout.splitlines() if line.startswith("{")]
    assert '"final"' in stages[-1] and '"held_out"' in stages[-1]


@pytest.mark.slow  # a probe of docs/learning.md end to end (pytest -m slow): the suite's time limit
@pytest.mark.parametrize("shepherd", ["model", "complex-rule"])
def test_the_head_start_probe_runs_a_model_or_a_rule_from_head_starts(shepherd, tmp_path):
    from herdflow.env.vec_env import HerdVecEnv
    from herdflow.loader import load_params
    from herdflow.rl.dqn import HerdDQN
    from herdflow.training.settings import env_options

    env = HerdVecEnv.from_options(1, **env_options(load_params(ROOT / "experiments" / "params" / "frames.yaml"), None))
    HerdDQN("NoisyCnnPolicy", env, buffer_size=16, device="cpu").save(tmp_path / "model.zip")
    # The model from head starts, the rule counting back from the goal's edge.
    who = [str(tmp_path / "model.zip")] if shepherd == "model" else ["--rule", shepherd, "--from-goal"]
    result = subprocess.run(
        [sys.executable, str(EXPERIMENTS / "head_start_eval.py"), *who]
        + ["--advance", "0", "90", "--episodes", "2", "--decisions", "3"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    lines = [yaml.safe_load(line) for line in result.stdout.splitlines() if line.startswith("{")]
    assert [line["advance_m"] for line in lines] == [0.0, 90.0] and lines[0]["shepherd"] == shepherd
    assert all(sum(line["ends"].values()) == 2 for line in lines)
    assert all("mean_success_steps" in line for line in lines)


def _probe_lines(script: str, arguments: list[str]) -> list[dict]:
    """The JSON lines an experiments/ probe prints, after checking that it exits 0."""
    result = subprocess.run(
        [sys.executable, str(EXPERIMENTS / script), "tiny", *arguments],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    return [yaml.safe_load(line) for line in result.stdout.splitlines() if line.startswith("{")]


@pytest.mark.slow  # a probe of docs/learning.md end to end (pytest -m slow): the suite's time limit
@pytest.mark.parametrize(
    "arguments",
    [
        ["--set", "buffer_size=64", "gradient_steps=1", "--goal-curriculum-m", "10", "--expert", "complex-rule"],
        [
            "--scenario",
            "experiments/open-sanity.yaml",
            "--n-sheep",
            "3",
            "--progress-scale",
            "1",
            "--judge-every",
            "16",
        ],
    ],
)
def test_the_privileged_rl_probe_learns_and_judges_on_tiny_settings(arguments, tmp_path):
    model = tmp_path / "model.zip"
    lines = _probe_lines(
        "privileged_rl.py", ["--budget-s", "1", "--eval-steps", "10", "--save", str(model), *arguments]
    )
    learned, final = lines[-2], lines[-1]
    assert learned["stage"] == "learned" and learned["agent_steps"] > 0
    assert (learned["reach_m"] is not None) == ("--goal-curriculum-m" in arguments)
    assert final["stage"] == "final" and final["held_out"][1] == 16 and 0 <= final["held_out"][0] <= 16
    judged = [line for line in lines if line["stage"] == "judged"]
    assert bool(judged) == ("--judge-every" in arguments)
    assert all(line["held_out"][1] == 16 for line in judged)
    assert model.is_file()


@pytest.mark.slow  # a probe of docs/learning.md end to end (pytest -m slow): the suite's time limit
def test_the_reward_terms_probe_plays_the_rule_random_and_a_model(tmp_path):
    from herdflow.env.vec_env import HerdVecEnv
    from herdflow.loader import load_params
    from herdflow.rl.dqn import HerdDQN
    from herdflow.training.settings import env_options

    env = HerdVecEnv.from_options(1, **env_options(load_params(ROOT / "experiments" / "params" / "frames.yaml"), None))
    HerdDQN("NoisyCnnPolicy", env, buffer_size=16, device="cpu").save(tmp_path / "model.zip")
    lines = _probe_lines("reward_terms.py", ["--decisions", "3", "--model", str(tmp_path / "model.zip")])
    policies = [line["policy"] for line in lines]
    assert policies[:3] == ["complex-rule", "random", "action 0"] and len(lines) == 5
    assert [line["deterministic"] for line in lines[3:]] == [True, False]
