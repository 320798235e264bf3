"""Recordings wired into the commands: ``rollout --record`` and the
``evaluate`` stage's one ``.rrd`` per cell. Every file written must pass ``rerun rrd
verify`` and read back with the episodes' entities and steps."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from conftest import make_scenario

from herdflow.evaluate.suites import EXPERIMENTS
from herdflow.record import episode_path
from herdflow.record.rrd import TIMELINE
from herdflow.scenario import save_scenario
from herdflow.scenario.layouts import ScenariosConfig, generate_all
from stages.cli import app

REPO = Path(__file__).resolve().parents[1]
RERUN = str(Path(sys.executable).with_name("rerun"))
EPISODES = 3
MAX_STEPS = 60
EVERY = 5


@pytest.fixture(scope="module")
def rerun_env(tmp_path_factory):
    """HOME and runtime folders in a temporary place, analytics off (the CLI writes nothing elsewhere)."""
    home = tmp_path_factory.mktemp("home")
    (home / "run").mkdir(mode=0o700)
    env = dict(os.environ, HOME=str(home), XDG_RUNTIME_DIR=str(home / "run"), XDG_CONFIG_HOME=str(home / ".config"))
    subprocess.run([RERUN, "analytics", "disable"], env=env, capture_output=True, check=False)
    return env


def verify(paths, env) -> None:
    done = subprocess.run([RERUN, "rrd", "verify", *map(str, paths)], env=env, capture_output=True, text=True)
    assert done.returncode == 0, done.stdout + done.stderr


def read_back(path: Path) -> tuple[set[str], dict[str, list[int]]]:
    """(static entity paths, steps logged per temporal entity) of a recording."""
    from rerun.chunk import RrdReader

    static, steps = set(), {}
    for chunk in RrdReader(path).stream():
        if chunk.is_static:
            static.add(chunk.entity_path)
        else:
            steps.setdefault(chunk.entity_path, []).extend(chunk.to_record_batch().column(TIMELINE).to_pylist())
    return static, steps


def expected_steps(final: int, every: int) -> list[int]:
    steps = list(range(0, final + 1, every))
    return steps if steps[-1] == final else steps + [final]


def params_file(tmp_path: Path, **record) -> Path:
    """The repo's params with ``record`` overrides and tiny evaluation cells."""
    params = yaml.safe_load((REPO / "params.yaml").read_text())
    params["record"].update(record)
    e = params["eval"]
    e["scale"] = "laptop"  # the tiny counts below are the laptop ones
    e["workers"] = 1
    e["lattice"]["values"] = [1]
    e["perturbed"]["values"], e["perturbed"]["sheep"] = [1], [7]
    for name in EXPERIMENTS:
        e[name]["episodes"], e[name]["max_steps"] = 2, MAX_STEPS
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params, sort_keys=False))
    return path


def invoke(args):
    from typer.testing import CliRunner

    return CliRunner().invoke(app, args)


def test_rollout_record_writes_the_whole_batch(tmp_path, rerun_env):
    scenario = tmp_path / "fence.yaml"
    save_scenario(make_scenario(), scenario)
    out = tmp_path / "sub" / "batch.rrd"
    result = invoke(
        [
            "rollout",
            str(scenario),
            "--method",
            "complex-rule",
            "--episodes",
            str(EPISODES),
            "--max-steps",
            str(MAX_STEPS),
            "--record",
            str(out),
            "--json",
            str(tmp_path / "r.json"),
            "--params",
            str(params_file(tmp_path, every=EVERY)),
        ]
    )
    assert result.exit_code == 0, result.output
    assert out.is_file() and not list(out.parent.glob(".*tmp*"))
    verify([out], rerun_env)
    static, steps = read_back(out)
    assert {"/world/obstacles", "/world/goal", "/world/start"} <= static
    for episode in range(EPISODES):
        base = "/" + episode_path(episode)
        # Every episode hits the step limit here: samples every EVERY steps and the last.
        for entity in ("world/sheep", "world/shepherd", "world/flock/center", "metrics/radius"):
            assert sorted(steps[f"{base}/{entity}"]) == expected_steps(MAX_STEPS, EVERY), entity
        assert sorted(steps[f"{base}/events"]) == [0, MAX_STEPS]
    assert "/" + episode_path(EPISODES) + "/world/sheep" not in steps


@pytest.mark.parametrize("bad", ["out.txt", "dir", "file.rrd/x.rrd"])
def test_rollout_record_bad_path_is_one_line_exit_2(tmp_path, monkeypatch, capsys, bad):
    from stages import cli

    scenario = tmp_path / "fence.yaml"
    save_scenario(make_scenario(), scenario)
    (tmp_path / "dir").mkdir()
    (tmp_path / "file.rrd").write_text("")
    target = tmp_path / bad
    if bad == "dir":
        target = tmp_path / "dir.rrd"
        target.mkdir()
    monkeypatch.setattr(
        sys,
        "argv",
        ["herdflow", "rollout", str(scenario), "--method", "complex-rule", "--episodes", "1", "--record", str(target)],
    )
    with pytest.raises(SystemExit) as exc:
        cli.main()
    err = capsys.readouterr().err
    assert exc.value.code == 2 and err.startswith(f"error: {target}: --record: ") and len(err.strip().splitlines()) == 1


@pytest.fixture(scope="module")
def scenarios_dir(tmp_path_factory):
    """The one fixed map the tiny cells need (the scenarios stage's recipe)."""
    out = tmp_path_factory.mktemp("scenarios")
    config = ScenariosConfig(
        seed=2024, lattice_goals=(1,), pachinko_goals=(), three_layer_gaps=(), perturbed_per_variant=1
    )
    for name, scenario in generate_all(config).items():
        if name.startswith("lattice"):
            save_scenario(scenario, out / f"{name}.yaml")
    return out


def test_evaluate_records_every_cell_and_every_file_verifies(tmp_path, scenarios_dir, rerun_env):
    """A tiny lattice cell (one shared map) and a perturbed cell (one map per episode)."""
    out = tmp_path / "eval"
    params = params_file(tmp_path, every=EVERY)
    for group in ("lattice", "perturbed"):
        result = invoke(
            [
                "evaluate",
                "--params",
                str(params),
                "--out",
                str(out),
                "--group",
                group,
                "--method",
                "complex-rule",
                "--scenarios",
                str(scenarios_dir),
            ]
        )
        assert result.exit_code == 0, result.output
    written = sorted(out.rglob("*.rrd"))
    assert [p.relative_to(out).as_posix() for p in written] == [
        "lattice-complex-rule/recordings/lattice-goal1-complex-rule.rrd",
        "perturbed-complex-rule/recordings/perturbed-1gap-complex-rule.rrd",
    ]
    verify(written, rerun_env)
    static, steps = read_back(written[0])
    assert "/world/obstacles" in static and "/" + episode_path(1) + "/world/sheep" in steps
    # Perturbed: each episode carries its own map under its subtree.
    static, steps = read_back(written[1])
    assert "/world/obstacles" not in static
    for episode in range(2):
        assert "/" + episode_path(episode) + "/world/map/obstacles" in static
        assert max(steps["/" + episode_path(episode) + "/world/sheep"]) <= MAX_STEPS


def test_evaluate_record_switch_off_leaves_an_empty_folder(tmp_path, scenarios_dir):
    out = tmp_path / "eval"
    result = invoke(
        [
            "evaluate",
            "--params",
            str(params_file(tmp_path, evaluate=False)),
            "--out",
            str(out),
            "--group",
            "lattice",
            "--method",
            "complex-rule",
            "--scenarios",
            str(scenarios_dir),
        ]
    )
    assert result.exit_code == 0, result.output
    folder = out / "lattice-complex-rule" / "recordings"
    assert folder.is_dir() and not any(folder.iterdir())
    assert (out / "lattice-complex-rule" / "cells" / "lattice-goal1-complex-rule.json").is_file()


def test_evaluate_with_recordings_replaces_its_recordings_folder_whole(tmp_path, scenarios_dir):
    out, recordings = tmp_path / "eval", tmp_path / "recordings"
    args = ["evaluate", "--params", str(params_file(tmp_path, every=EVERY)), "--out", str(out)]
    args += ["--group", "lattice", "--method", "complex-rule", "--scenarios", str(scenarios_dir)]
    assert invoke([*args, "--recordings", str(recordings)]).exit_code == 0
    folder = recordings / "lattice-complex-rule"
    (folder / "an-earlier-cell.rrd").write_bytes(b"RRF2")
    result = invoke([*args, "--cell", "lattice-goal1-complex-rule", "--recordings", str(recordings)])
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in folder.iterdir()) == [".herdflow-output", "lattice-goal1-complex-rule.rrd"]
    assert not list(out.rglob("*.rrd")) and not (out / "lattice-complex-rule" / "recordings").exists()


def test_cell_traces_do_not_depend_on_workers():
    """Chunks traced in worker processes come back numbered by their episode in the cell."""
    from dataclasses import replace

    import numpy as np

    from herdflow.evaluate.cells import CellContext, run_cells
    from herdflow.evaluate.suites import build_cells, load_eval_config
    from herdflow.loader import load_params
    from herdflow.shepherds.params import ShepherdsParams
    from herdflow.sim import SimParams

    config = load_eval_config(load_params(REPO / "params.yaml"))
    config = replace(config, settings={e: replace(s, episodes=8, max_steps=30) for e, s in config.settings.items()})
    cell = build_cells(config, experiments=("lattice",), methods=("complex-rule",))[0]
    context = CellContext(
        SimParams(), ShepherdsParams(), {cell.scenario: make_scenario(name=cell.scenario)}, {}, record_every=EVERY
    )
    alone = run_cells([cell], context, workers=1)[cell.id].traces
    spread = run_cells([cell], context, workers=2)[cell.id].traces
    assert [t.episode for t in spread] == list(range(8)) == [t.episode for t in alone]
    assert [t.seed for t in spread] == [cell.seed + k for k in range(8)]
    for a, b in zip(alone, spread):
        assert np.array_equal(a.steps, b.steps) and np.array_equal(a.sheep, b.sheep)


class _RandomPolicy:
    """Stands in for a model in SB3's evaluate_policy: seeded random directions."""

    def __init__(self, seed: int = 0) -> None:
        import numpy as np

        self.rng = np.random.default_rng(seed)

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        return self.rng.integers(8, size=len(observation)), None


def test_recording_vec_env_traces_each_slots_first_episode_to_its_end(tmp_path, rerun_env):
    """The train stage's evaluations: episodes that end (and auto-reset) at different
    agent steps are each recorded from reset to their own last step, with the learner's view."""
    from stable_baselines3.common.evaluation import evaluate_policy

    from herdflow.env.vec_env import HerdVecEnv
    from herdflow.record.vec_env import RecordingVecEnv

    slots = 3
    # 400 steps: a random shepherd strays too far (the env's "distance" failure at the paper's
    # 16 m, which the simulator knows nothing of) at a different step in each slot (seed 5).
    venv = HerdVecEnv.from_family(
        slots,
        "three-layer",
        perturb=True,
        randomize_coefficients=True,
        max_steps=400,
        reward={"distance_penalty_m": 12.0, "distance_terminate_m": 16.0},
    )
    recorder = RecordingVecEnv(venv, every=EVERY)
    recorder.seed(5)
    first_end: dict[int, int] = {}
    causes: dict[int, str] = {}

    def on_step(local, _globals) -> None:
        # The simulation step each slot's first episode ended at (before its automatic reset).
        if local["done"] and local["i"] not in first_end:
            first_end[local["i"]] = local["info"]["sim_step"]
            causes[local["i"]] = local["info"]["termination"]

    evaluate_policy(_RandomPolicy(), recorder, n_eval_episodes=slots, callback=on_step, warn=False)
    assert recorder.all_ended and set(first_end) == set(range(slots))
    traces = recorder.traces()
    assert [t.final_step for t in traces] == [first_end[e] for e in range(slots)]
    assert len(set(first_end.values())) > 1  # the slots really ended apart
    assert [t.termination for t in traces] == [causes[e] for e in range(slots)]
    out = recorder.write(tmp_path / "eval-000000016.rrd")
    verify([out], rerun_env)
    static, steps = read_back(out)
    for e in range(slots):
        base = "/" + episode_path(e)
        assert f"{base}/world/map/obstacles" in static  # every episode ran on its own perturbed map
        assert max(steps[f"{base}/world/sheep"]) == first_end[e]
        assert sorted(steps[f"{base}/world/sheep"]) == sorted(steps[f"{base}/agent/observation"])
