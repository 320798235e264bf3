"""Policy distillation: the frames student fits a state teacher's Q-values on the states its own
play reaches. The loss, the data path from one simulator to two observations and into the
replay, the stage's params, and the student playing as any model does."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest
import torch as th
from hypothesis import given, settings
from hypothesis import strategies as st
from test_rl import _tiny_train_params
from test_train_runs import fields_folder, one_line, run_cli, write_params

from herdflow.env.vec_env import HerdVecEnv
from herdflow.errors import ModelError, ParamsError
from herdflow.rl.buffers import TeacherReplayBuffer
from herdflow.rl.distill import EXECUTED_ACTION, TEACHER_Q, TeacherQValues, distillation_loss
from herdflow.rl.dqn import HerdDQN
from herdflow.rl.noisy import noise_disabled
from herdflow.training.distill import student_params

# Short episodes of the default training distribution (perturbed three-layer maps).
STEPS = 40
q_values = st.lists(st.floats(-50, 50), min_size=8, max_size=8)


@settings(max_examples=50, deadline=None)
@given(student=q_values, teacher=q_values, temperature=st.floats(0.005, 5.0))
def test_the_distillation_loss_is_never_negative_and_vanishes_where_the_student_gives_the_teachers_softmax(
    student, teacher, temperature
):
    s, t = th.tensor([student]), th.tensor([teacher])
    assert distillation_loss(s, t, temperature).item() >= -1e-5
    matched = t / temperature  # softmax(q_S) = softmax(q_T / tau)
    assert distillation_loss(matched, t, temperature).item() == pytest.approx(0.0, abs=1e-4)


def test_fitting_the_loss_makes_the_teachers_greedy_action_the_students():
    teacher = th.tensor([[0.0, 1.0, 0.9, -1.0], [2.0, 0.0, 0.0, 0.0]])
    student = th.zeros(2, 4, requires_grad=True)
    optimizer = th.optim.SGD([student], lr=0.5)
    for _ in range(200):
        optimizer.zero_grad()
        distillation_loss(student, teacher, 0.01).mean().backward()
        optimizer.step()
    assert student.argmax(dim=1).tolist() == [1, 0]


def _frames_and_state_params():
    frames = _tiny_train_params(max_steps=STEPS)
    state = copy.deepcopy(frames)
    state["env"]["observation"]["kind"] = "state"
    return frames, state


def _teacher(state_params) -> HerdDQN:
    venv = HerdVecEnv.from_options(2, family="three-layer", perturb=True, params=state_params, max_steps=STEPS)
    return HerdDQN("NoisyMlpPolicy", venv, seed=3, device="cpu")


def test_the_teacher_sees_the_students_episodes_as_a_state_env_would_and_its_q_values_ride_in_the_infos():
    frames, state = _frames_and_state_params()
    options = dict(family="three-layer", perturb=True, max_steps=STEPS)
    student_env = HerdVecEnv.from_options(2, params=frames, **options)
    state_env = HerdVecEnv.from_options(2, params=state, **options)  # the same episodes, seen as numbers
    teacher = _teacher(state)
    wrapped = TeacherQValues(student_env, teacher, student_env.params.observation)
    wrapped.seed(5), state_env.seed(5)
    assert wrapped.reset().shape == (2, 4, 84, 84)
    rows = state_env.reset()
    rng = np.random.default_rng(0)
    for _ in range(12):  # through the automatic resets of 8-decision episodes
        with th.no_grad(), noise_disabled(teacher.q_net):  # the teacher's greedy values: its noise off
            expected_q = teacher.q_net(th.as_tensor(rows)).numpy()
        assert np.array_equal(wrapped.teacher_rows(), rows)
        actions = rng.integers(8, size=2)
        _, _, dones, infos = wrapped.step(actions)
        rows, _, state_dones, _ = state_env.step(actions)
        assert np.array_equal(dones, state_dones)
        assert np.allclose(np.stack([info[TEACHER_Q] for info in infos]), expected_q, atol=1e-6)
        assert [info[EXECUTED_ACTION] for info in infos] == actions.tolist()


def test_where_the_teacher_drives_the_env_and_the_replay_get_its_greedy_action():
    frames, state = _frames_and_state_params()
    student_env = HerdVecEnv.from_options(2, family="three-layer", perturb=True, params=frames, max_steps=STEPS)
    wrapped = TeacherQValues(student_env, _teacher(state), student_env.params.observation, drive_fraction=1.0)
    wrapped.seed(0)
    obs = wrapped.reset()
    buffer = TeacherReplayBuffer(32, wrapped.observation_space, wrapped.action_space, device="cpu", n_envs=2)
    greedy = wrapped.q_values.argmax(axis=1)
    student_choice = (greedy + 1) % 8  # never the teacher's
    next_obs, rewards, dones, infos = wrapped.step(student_choice)
    assert [info[EXECUTED_ACTION] for info in infos] == greedy.tolist()
    buffer.add(obs, next_obs, student_choice, rewards, dones, infos)
    assert buffer.actions[0, :, 0].tolist() == greedy.tolist()
    samples = buffer.sample(4)
    leaves = samples.indices
    stored = buffer.teacher_q[leaves // 2, leaves % 2]
    assert np.array_equal(samples.teacher_q_values.numpy(), stored)
    assert np.array_equal(buffer.teacher_q[0], np.stack([info[TEACHER_Q] for info in infos]))


def test_a_replay_without_teacher_q_values_in_the_infos_refuses_the_transition():
    frames, _ = _frames_and_state_params()
    env = HerdVecEnv.from_options(1, family="three-layer", perturb=True, params=frames, max_steps=STEPS)
    buffer = TeacherReplayBuffer(8, env.observation_space, env.action_space, device="cpu")
    obs = np.zeros((1, 4, 84, 84), np.uint8)
    with pytest.raises(ValueError, match="TeacherQValues"):
        buffer.add(obs, obs, np.zeros(1), np.zeros(1), np.zeros(1), [{}])


def test_a_teacher_that_does_not_observe_the_state_rows_is_refused():
    frames, _ = _frames_and_state_params()
    env = HerdVecEnv.from_options(1, family="three-layer", perturb=True, params=frames, max_steps=STEPS)
    frames_model = HerdDQN("NoisyCnnPolicy", env, buffer_size=8, device="cpu")
    with pytest.raises(ModelError, match="teacher observes"):
        TeacherQValues(env, frames_model, env.params.observation)


def test_the_students_params_are_the_pipelines_on_the_frames_with_its_own_train_keys():
    params = {"train": {"learning_rate": 1e-4, "expert": "complex-rule", "seeds": [0, 1]}}
    params["distill"] = {"workers": 1, "train": {"learning_rate": 3e-4, "stop_steps": 100}}
    student = student_params(params, Path("data/models"))
    train = student["train"]
    assert student["env"]["observation"]["kind"] == "frames"
    assert train["learning_rate"] == 3e-4 and train["stop_steps"] == 100 and train["seeds"] == [0, 1]
    assert train["expert"] == "none" and train["demos"] == "none" and train["workers"] == 1
    assert train["teacher"] == str(Path("data/models/{model}/seed-{seed}/model.zip"))
    assert params["train"]["expert"] == "complex-rule"  # the pipeline's own params are untouched


@pytest.mark.parametrize(
    "changes, field",
    [
        ({"learning_rat": 1e-4}, "distill.train.learning_rat"),
        ({"expert": "complex-rule"}, "distill.train.expert"),
        ({"seeds": [0]}, "distill.train.seeds"),
        ({"learning_rate": -1.0}, "distill.train.learning_rate"),
        ({"teacher_drive_fraction": 2.0}, "distill.train.teacher_drive_fraction"),
    ],
)
def test_a_bad_key_of_the_students_train_keys_is_named_where_it_is_written(changes, field):
    with pytest.raises(ParamsError) as error:
        student_params({"distill": {"train": changes}}, Path("data/models"), "p.yaml")
    assert error.value.field == field


def test_distill_without_the_teachers_is_one_line_naming_the_missing_model_before_anything_is_written(tmp_path):
    params = write_params(tmp_path / "p.yaml", _tiny_train_params())
    out = tmp_path / "students"
    result = run_cli(
        "distill", "--params", str(params), "--teachers", str(tmp_path / "none"), "--out", str(out),
        "--fields", str(fields_folder(tmp_path)), "--model", "perturbed", "--seed", "0", cwd=tmp_path,
    )  # fmt: skip
    assert result.returncode == 2
    line = one_line(result)
    assert "train.teacher" in line and "none/perturbed/seed-0/model.zip: no such file" in line
    assert not out.exists()


def test_a_frames_model_plays_with_the_pipelines_state_params():
    from herdflow.env.config import env_params_from_params
    from herdflow.rl.shepherd import LearnedShepherd

    frames, state = _frames_and_state_params()
    env = HerdVecEnv.from_options(1, family="three-layer", perturb=True, params=frames, max_steps=STEPS)
    model = HerdDQN("NoisyCnnPolicy", env, buffer_size=8, device="cpu")
    shepherd = LearnedShepherd(model, env_params_from_params(state))  # the pipeline's: the state observation
    assert shepherd.env_params.observation.kind == "frames"


def test_distill_without_models_to_distil_writes_empty_summaries_for_the_report(tmp_path):
    params = _tiny_train_params()
    params["distill"] = {"models": []}
    out = tmp_path / "students"
    result = run_cli(
        "distill", "--params", str(write_params(tmp_path / "p.yaml", params)), "--out", str(out), cwd=tmp_path
    )
    assert result.returncode == 0, result.stderr
    assert json.loads((out / "train.json").read_text()) == {"runs": {}, "models": {}}
    assert (out / "learning_curves.csv").read_text().strip() == "model,seed"


def test_bfloat16_on_a_cpu_that_emulates_it_is_refused_by_the_stage_and_warned_of_by_the_learner(monkeypatch):
    from herdflow.errors import HerdflowError
    from herdflow.rl import dqn
    from herdflow.training import settings

    monkeypatch.setattr(settings, "native_bfloat16", lambda: False)
    with pytest.raises(HerdflowError, match=r"p.yaml: train.precision: bfloat16 on this CPU is emulated"):
        settings.check_precision("bfloat16", "cpu", "p.yaml")
    settings.check_precision("float32", "cpu", "p.yaml")  # float32 always goes
    monkeypatch.setattr(dqn, "native_bfloat16", lambda: False)
    frames, _ = _frames_and_state_params()
    env = HerdVecEnv.from_options(1, family="three-layer", perturb=True, params=frames, max_steps=STEPS)
    with pytest.warns(dqn.SlowPrecisionWarning, match="emulated"):
        HerdDQN("NoisyCnnPolicy", env, buffer_size=8, precision="bfloat16", device="cpu")
