"""The learned shepherd (``rollout --method dqn``): it sees what the learner saw and acts as the env acts.

Uses a tiny untrained HerdDQN (its replay buffer small, ``learning_starts`` beyond any
step, so nothing trains): what is tested is the wiring, not the policy.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch as th
from conftest import make_scenario, run_main

from herdflow.env.config import ActionParams, EnvParams
from herdflow.env.herd_env import HerdEnv
from herdflow.errors import HerdflowError
from herdflow.evaluate.controllers import make_controller
from herdflow.rl.dqn import HerdDQN
from herdflow.rl.shepherd import LearnedShepherd
from herdflow.scenario import save_scenario
from herdflow.sim import FlockSimulator

th.set_num_threads(1)

# Never reached: the tiny model is saved untrained.
NO_TRAINING = 10**9
TINY = dict(buffer_size=16, learning_starts=NO_TRAINING, seed=0, device="cpu", policy_kwargs=dict(net_arch=[16]))
SHEEP = 5


@pytest.fixture(scope="module")
def model_path(tmp_path_factory):
    env = HerdEnv.from_scenario(make_scenario(), n_sheep=SHEEP)
    model = HerdDQN("NoisyCnnPolicy", env, **TINY)
    path = tmp_path_factory.mktemp("model") / "model.zip"
    model.save(path)
    return path


def _rollout_state(env: HerdEnv, info: dict, scenario):
    """The rollout runner's state of the episode the env just reset (same simulator seed)."""
    sim = FlockSimulator(env.params.sim)
    return sim, sim.reset(
        scenario, seeds=[info["sim_seed"]], n_sheep=info["n_sheep"], coefficients=env.params.coefficients
    )


def test_first_observation_equals_the_env_observation(model_path):
    scenario = make_scenario()
    shepherd = LearnedShepherd(model_path)
    for seed in (0, 7):
        env = HerdEnv.from_scenario(scenario, n_sheep=SHEEP)
        obs, info = env.reset(seed=seed)
        _sim, state = _rollout_state(env, info, scenario)
        shepherd.reset(state)
        assert shepherd.observations.shape == (1, *obs.shape)
        np.testing.assert_array_equal(shepherd.observations[0], obs)
        assert np.count_nonzero(obs) > 0


def _env_and_shepherd(model_path, params, seed: int = 3):
    """An env episode, a rollout state that mirrors it, and the learned shepherd attached to that state."""
    scenario = make_scenario()
    env = HerdEnv.from_scenario(scenario, n_sheep=SHEEP, params=params)
    obs, info = env.reset(seed=seed)
    sim, state = _rollout_state(env, info, scenario)
    shepherd = LearnedShepherd(model_path, env_params=params)
    shepherd.reset(state)
    return env, obs, sim, state, shepherd


def test_held_action_and_next_observation_follow_the_env(model_path):
    """Without angle noise the env and the shepherd's batch take the same steps: after one
    decision held for frame_skip steps the next observation is the env's, bit for bit."""
    params = dataclasses.replace(EnvParams(), action=ActionParams(angle_noise_std_deg=0.0))
    env, obs, sim, state, shepherd = _env_and_shepherd(model_path, params)
    skip = params.frame_skip
    for step in range(3 * skip):  # the runner's loop with control_interval 1
        command = shepherd.act(state)
        if step % skip == 0:
            action, decided = int(shepherd.actions[0]), command.shepherd_force.copy()
        np.testing.assert_array_equal(command.shepherd_force, decided)
        sim.step(state, command.shepherd_force)
        if step % skip == skip - 1:
            obs, *_ = env.step(action)
            np.testing.assert_array_equal(state.positions, env.state.positions)
    shepherd.act(state)  # the decision at this step pushes the frame the env just drew
    np.testing.assert_array_equal(shepherd.observations[0], obs)


def _follow_the_env(env, sim, state, shepherd, decisions: int) -> np.ndarray:
    """The runner's loop (control interval 1) for ``decisions`` decisions, the env stepped
    with each decision's action; the shepherd and sheep agree with the env's after each.
    Returns the env's last observation."""
    skip = env.params.frame_skip
    for step in range(decisions * skip):
        command = shepherd.act(state)
        if step % skip == 0:
            action = int(shepherd.actions[0])
        sim.step(state, command.shepherd_force)
        if step % skip == skip - 1:
            obs, *_ = env.step(action)
            np.testing.assert_allclose(state.shepherd_position, env.state.shepherd_position, atol=1e-12)
            np.testing.assert_allclose(state.positions, env.state.positions, atol=1e-12)
    return obs


STATE = dataclasses.replace(
    EnvParams(),
    observation=dataclasses.replace(EnvParams().observation, kind="state"),
    action=ActionParams(angle_noise_std_deg=0.0),
)


@pytest.fixture(scope="module")
def state_model_path(tmp_path_factory):
    env = HerdEnv.from_scenario(make_scenario(), n_sheep=SHEEP, params=STATE)
    model = HerdDQN("NoisyMlpPolicy", env, **TINY)
    path = tmp_path_factory.mktemp("state-model") / "model.zip"
    model.save(path)
    return path


def test_on_the_state_observation_the_shepherd_sees_and_steps_as_the_env(state_model_path):
    env, obs, sim, state, shepherd = _env_and_shepherd(state_model_path, STATE)
    assert obs.shape == shepherd.observations.shape[1:] and obs.dtype == np.float32
    np.testing.assert_array_equal(shepherd.observations[0], obs)
    obs = _follow_the_env(env, sim, state, shepherd, decisions=2)
    shepherd.act(state)
    np.testing.assert_array_equal(shepherd.observations[0], obs)


def test_a_model_plays_with_the_observation_it_was_trained_on_whatever_the_params_kind(model_path, state_model_path):
    assert LearnedShepherd(model_path, env_params=STATE).env_params.observation.kind == "frames"
    assert LearnedShepherd(state_model_path).env_params.observation.kind == "state"


def test_a_model_whose_observation_neither_kind_gives_is_refused(state_model_path):
    fewer = dataclasses.replace(STATE, observation=dataclasses.replace(STATE.observation, nearest_sheep=4))
    with pytest.raises(HerdflowError, match=r"^observes \(44,\), but params env gives \(36,\)"):
        LearnedShepherd(state_model_path, env_params=fewer)


def test_waypoint_actions_are_re_aimed_every_step_as_in_the_env(model_path):
    params = dataclasses.replace(EnvParams(), action=ActionParams(angle_noise_std_deg=0.0, waypoint_m=1.5))
    env, obs, sim, state, shepherd = _env_and_shepherd(model_path, params)
    obs = _follow_the_env(env, sim, state, shepherd, decisions=3)
    shepherd.act(state)
    np.testing.assert_array_equal(shepherd.observations[0], obs)


def test_waypoint_actions_need_a_control_interval_of_one(model_path):
    from herdflow.errors import HerdflowError

    params = dataclasses.replace(EnvParams(), action=ActionParams(waypoint_m=1.5))
    _, _, sim, state, shepherd = _env_and_shepherd(model_path, params)
    shepherd.act(state)
    sim.step(state, np.zeros((1, 2)), n_steps=5)
    with pytest.raises(HerdflowError, match="control interval must be 1"):
        shepherd.act(state)


def test_make_controller_dqn_needs_a_model():
    from herdflow.errors import HerdflowError

    with pytest.raises(HerdflowError, match="trained model"):
        make_controller("dqn")


@pytest.fixture
def scenario_file(tmp_path):
    path = tmp_path / "fence.yaml"
    save_scenario(make_scenario(), path)
    return path


def test_rollout_dqn_json_is_reproducible(tmp_path, scenario_file, model_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # no params.yaml: the built-in defaults
    outputs = []
    for name, seed in (("a", "2"), ("b", "2"), ("c", "5")):
        out = tmp_path / f"{name}.json"
        code, stdout, err = run_main(
            [
                "rollout",
                str(scenario_file),
                "--method",
                "dqn",
                "--model",
                str(model_path),
                "--episodes",
                "3",
                "--seed",
                seed,
                "--max-steps",
                "60",
                "--sheep",
                "4",
                "--json",
                str(out),
            ],
            monkeypatch,
            capsys,
        )
        assert code in (0, None), err
        assert "success rate" in stdout
        outputs.append(out.read_bytes())
    assert outputs[0] == outputs[1]
    assert outputs[0] != outputs[2]
    document = json.loads(outputs[0])
    assert document["method"] == "dqn" and document["episodes"] == 3
    assert [run["seed"] for run in document["runs"]] == [2, 3, 4]
    assert all(run["path_length_m"] > 0 for run in document["runs"])  # the shepherd moved


@pytest.mark.parametrize("bad", ["missing.zip", "corrupt.zip"])
def test_bad_model_is_one_line_exit_2(tmp_path, scenario_file, monkeypatch, capsys, bad):
    (tmp_path / "corrupt.zip").write_bytes(b"not a zip at all")
    out = tmp_path / "never.json"
    code, _out, err = run_main(
        [
            "rollout",
            str(scenario_file),
            "--method",
            "dqn",
            "--model",
            str(tmp_path / bad),
            "--episodes",
            "2",
            "--max-steps",
            "10",
            "--json",
            str(out),
        ],
        monkeypatch,
        capsys,
    )
    assert code == 2
    assert err.startswith("error: --model") and len(err.strip().splitlines()) == 1
    assert not out.exists()


def _dqn_cell(model_path, episodes: int, max_steps: int):
    """A lattice cell of the dqn method on a small map, and the context that runs it."""
    from dataclasses import replace
    from pathlib import Path

    from herdflow.evaluate.cells import CellContext
    from herdflow.evaluate.suites import build_cells, load_eval_config
    from herdflow.field.potential import FieldParams
    from herdflow.loader import load_params
    from herdflow.shepherds.params import ShepherdsParams
    from herdflow.sim import SimParams

    config = load_eval_config(load_params(Path(__file__).resolve().parents[1] / "params.yaml"))
    settings = {e: replace(s, episodes=episodes, max_steps=max_steps) for e, s in config.settings.items()}
    cell = build_cells(replace(config, settings=settings), experiments=["lattice"], methods=["dqn"])[0]
    context = CellContext(
        SimParams(),
        ShepherdsParams(),
        {cell.scenario: make_scenario(name=cell.scenario)},
        {cell.field_environment: FieldParams()},
        model=str(model_path),
    )
    return cell, context


def test_dqn_evaluation_cell_chunks_equal_one_batch(model_path):
    """An evaluate cell of dqn runs, and an episode's numbers do not depend on its batch
    (each episode's angle noise comes from its own seeded generator)."""
    from herdflow.evaluate.cells import CellWorker, run_cells

    cell, context = _dqn_cell(model_path, episodes=4, max_steps=40)
    whole = run_cells([cell], context, workers=1)[cell.id]
    worker = CellWorker(context)
    halves = worker.run(cell, 0, 1)[0] + worker.run(cell, 1, 3)[0]
    assert halves == whole.episodes and whole.method == "dqn"


def test_dqn_cell_numbers_do_not_depend_on_workers(model_path):
    """Worker processes run torch with their share of the cores (one thread each here,
    two in this process): the episodes come out the same."""
    from herdflow.evaluate.cells import run_cells

    cell, context = _dqn_cell(model_path, episodes=8, max_steps=60)
    alone = run_cells([cell], context, workers=1)[cell.id]
    spread = run_cells([cell], context, workers=2)[cell.id]
    assert spread.episodes == alone.episodes and len(alone.episodes) == 8


def test_rollout_dqn_record_logs_the_learners_observation(tmp_path, scenario_file, model_path, monkeypatch, capsys):
    from rerun.chunk import RrdReader

    monkeypatch.chdir(tmp_path)
    out = tmp_path / "dqn.rrd"
    code, _stdout, err = run_main(
        [
            "rollout",
            str(scenario_file),
            "--method",
            "dqn",
            "--model",
            str(model_path),
            "--episodes",
            "2",
            "--seed",
            "1",
            "--max-steps",
            "40",
            "--sheep",
            "4",
            "--record",
            str(out),
        ],
        monkeypatch,
        capsys,
    )
    assert code in (0, None), err
    entities = {chunk.entity_path for chunk in RrdReader(out).stream()}
    for episode in ("000", "001"):
        assert f"/episode/{episode}/agent/observation" in entities, sorted(entities)


def test_a_state_models_recording_has_the_episodes_but_no_observation_image(
    tmp_path, scenario_file, state_model_path, monkeypatch, capsys
):
    from rerun.chunk import RrdReader

    monkeypatch.chdir(tmp_path)
    (tmp_path / "params.yaml").write_text("env:\n  observation:\n    kind: state\n")
    out = tmp_path / "state.rrd"
    arguments = ["rollout", str(scenario_file), "--method", "dqn", "--model", str(state_model_path)]
    arguments += ["--episodes", "2", "--max-steps", "40", "--sheep", "4", "--record", str(out)]
    code, _stdout, err = run_main(arguments, monkeypatch, capsys)
    assert code in (0, None), err
    entities = {chunk.entity_path for chunk in RrdReader(out).stream()}
    assert any(path.startswith("/episode/001/world") for path in entities), sorted(entities)
    assert not any(path.endswith("agent/observation") for path in entities)


def test_bench_learned_reports_decisions_per_second(monkeypatch):
    from herdflow.bench import BENCHES
    from herdflow.bench import learned as bench

    monkeypatch.setattr(bench, "LEARNED_BATCHES", (2, 3))
    monkeypatch.setattr(bench, "LEARNED_STEPS", 10)
    rows = BENCHES["learned"](0.1)
    kinds_and_batches = [(r["observation"], r["episodes"]) for r in rows]
    assert kinds_and_batches == [("frames", 2), ("frames", 3), ("state", 2), ("state", 3)]
    assert all(r["decisions_per_s"] > 0 and r["decisions_per_cpu_s"] > 0 and r["steps"] == 10 for r in rows)
