"""Model files: a zip of JSON settings and torch tensors, loaded without running code from the file.

The models are tiny and (but for one) untrained: what is tested is the file, not the policy.
"""

from __future__ import annotations

import base64
import dataclasses
import io
import json
import os
import pickle
import shlex
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch as th
from conftest import make_scenario, run_main
from gymnasium import spaces
from hypothesis import given, settings
from hypothesis import strategies as st
from stable_baselines3 import DQN
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.env_util import make_vec_env

from herdflow.bench.cue_env import CueEnv
from herdflow.env.config import EnvParams
from herdflow.env.herd_env import HerdEnv
from herdflow.errors import FieldError, HerdflowError
from herdflow.rl import model_file
from herdflow.rl.buffers import PrioritizedReplayBuffer
from herdflow.rl.dqn import HerdDQN
from herdflow.rl.shepherd import ModelError, load_model
from herdflow.scenario import save_scenario

th.set_num_threads(1)

REPO = Path(__file__).resolve().parents[1]
# Never reached: these models are saved untrained.
NO_TRAINING = 10**9
TINY = dict(buffer_size=16, learning_starts=NO_TRAINING, seed=0, device="cpu", policy_kwargs=dict(net_arch=[16]))
STATE = dataclasses.replace(EnvParams(), observation=dataclasses.replace(EnvParams().observation, kind="state"))
SHEEP = 5


def sb3_load(path, **kwargs) -> HerdDQN:
    """SB3's own ``load`` for a HerdDQN: the one that unpickles ``data`` (the reference)."""
    return super(HerdDQN, HerdDQN).load(path, **kwargs)


def sb3_save(model: HerdDQN, path) -> None:
    """SB3's own ``save``: a file without herdflow's JSON settings, as herdflow wrote before it had them."""
    BaseAlgorithm.save(model, path)


def herd_model(params: EnvParams | None = None) -> HerdDQN:
    env = HerdEnv.from_scenario(make_scenario(), n_sheep=SHEEP, params=params)
    policy = "NoisyMlpPolicy" if params is not None and params.observation.kind == "state" else "NoisyCnnPolicy"
    return HerdDQN(policy, env, **TINY)


@pytest.fixture(scope="module")
def cue_model():
    """A HerdDQN that has learned a few steps: optimizer state, counters and episode windows are set."""
    env = make_vec_env(lambda: CueEnv(), n_envs=1, seed=0)
    model = HerdDQN(
        "NoisyCnnPolicy", env, learning_starts=8, train_freq=(2, "step"), buffer_size=64, seed=0, device="cpu",
        policy_kwargs=dict(net_arch=[16]), precision="bfloat16", per_beta_initial=0.3,
    )  # fmt: skip
    model.learn(total_timesteps=24)
    return model


@pytest.fixture(scope="module")
def frames_model():
    return herd_model()


@pytest.fixture(scope="module")
def state_model():
    return herd_model(STATE)


SETTINGS_COMPARED = (
    "policy_class", "replay_buffer_class", "replay_buffer_kwargs", "policy_kwargs", "train_freq", "learning_rate",
    "gamma", "batch_size", "buffer_size", "learning_starts", "gradient_steps", "target_update_interval",
    "exploration_rate", "per_beta_initial", "per_beta_final", "margin_loss_weight", "margin", "expert_loss",
    "precision", "num_timesteps", "_n_updates", "_n_calls", "_episode_num", "seed",
)  # fmt: skip


def assert_same_model(loaded: HerdDQN, reference: HerdDQN, skip: tuple[str, ...] = ()) -> None:
    """Same settings, spaces, weights, optimizer state and greedy actions."""
    for key in SETTINGS_COMPARED:
        if key not in skip:
            assert getattr(loaded, key) == getattr(reference, key), key
    for key in ("observation_space", "action_space"):
        mine, theirs = getattr(loaded, key), getattr(reference, key)
        assert type(mine) is type(theirs) and mine == theirs and mine.dtype == theirs.dtype, key
        if isinstance(theirs, spaces.Box):
            assert np.array_equal(mine.low, theirs.low) and np.array_equal(mine.high, theirs.high), key
    weights, reference_weights = loaded.policy.state_dict(), reference.policy.state_dict()
    assert weights.keys() == reference_weights.keys()
    for name, weight in reference_weights.items():
        assert th.equal(weights[name], weight), name
    assert repr(loaded.policy.optimizer.state_dict()) == repr(reference.policy.optimizer.state_dict())
    obs = np.stack([reference.observation_space.sample() for _ in range(6)])
    assert np.array_equal(loaded.predict(obs, deterministic=True)[0], reference.predict(obs, deterministic=True)[0])


# --------------------------------------------------------------------------- herdflow's own files


@pytest.mark.parametrize("which", ["cue_model", "frames_model", "state_model"])
def test_a_model_herdflow_saved_loads_as_sb3_loads_it(tmp_path, request, which):
    model = request.getfixturevalue(which)
    path = tmp_path / "model.zip"
    model.save(path)
    with zipfile.ZipFile(path) as archive:
        written = json.loads(archive.read(model_file.SETTINGS_ENTRY))
    assert {"policy_class", "observation_space", "action_space", "replay_buffer_class", "train_freq"} <= set(written)
    loaded = HerdDQN.load(path, device="cpu")
    assert_same_model(loaded, sb3_load(path, device="cpu"))
    assert_same_model(loaded, model)
    assert loaded.ep_info_buffer == sb3_load(path, device="cpu").ep_info_buffer


@pytest.mark.parametrize("which", ["cue_model", "frames_model", "state_model"])
def test_a_file_sb3_saved_without_herdflow_settings_loads_from_its_readable_fields(tmp_path, request, which):
    """Files written before herdflow added its JSON settings: the spaces and classes are rebuilt
    from what SB3 prints beside each pickle (the frames' bounds are elided, the state's are not)."""
    model = request.getfixturevalue(which)
    path = tmp_path / "model.zip"
    sb3_save(model, path)
    with zipfile.ZipFile(path) as archive:
        assert model_file.SETTINGS_ENTRY not in archive.namelist()
    loaded = HerdDQN.load(path, device="cpu")
    # SB3 prints nothing of train_freq: acting does not need it (the constructor's value).
    assert_same_model(loaded, sb3_load(path, device="cpu"), skip=("train_freq",))
    assert loaded.ep_info_buffer is None  # pickled only: the window starts empty


def test_a_file_without_herdflow_settings_trains_on_only_with_train_freq_given(tmp_path, cue_model):
    path = tmp_path / "checkpoint.zip"
    sb3_save(cue_model, path)
    env = make_vec_env(lambda: CueEnv(), n_envs=1, seed=1)
    with pytest.raises(FieldError, match=r"checkpoint\.zip: data\.train_freq: .*pass train_freq"):
        HerdDQN.load(path, env=env, device="cpu")
    resumed = HerdDQN.load(path, env=env, device="cpu", train_freq=(2, "step"))
    assert resumed.train_freq == cue_model.train_freq
    resumed.learn(8, reset_num_timesteps=False)
    assert resumed.num_timesteps == cue_model.num_timesteps + 8


def test_a_checkpoint_resumes_with_the_callers_replay_settings(tmp_path, cue_model):
    """What ``train --resume`` does: the env, the replay class and its settings are the run's."""
    path = tmp_path / "checkpoint.zip"
    cue_model.save(path)
    env = make_vec_env(lambda: CueEnv(), n_envs=1, seed=1)
    resumed = HerdDQN.load(
        path, env=env, device="cpu", replay_buffer_class=PrioritizedReplayBuffer, replay_buffer_kwargs=dict(alpha=0.5)
    )
    assert resumed.replay_buffer.alpha == 0.5 and resumed.train_freq == cue_model.train_freq
    resumed.learn(8, reset_num_timesteps=False)
    assert resumed.num_timesteps == cue_model.num_timesteps + 8


def test_save_keeps_sb3s_suffix_rule_and_streams(tmp_path, frames_model):
    frames_model.save(tmp_path / "model")  # SB3 appends .zip to a name without a suffix
    assert HerdDQN.load(tmp_path / "model.zip", device="cpu").observation_space == frames_model.observation_space
    stream = io.BytesIO()
    frames_model.save(stream)
    stream.seek(0)
    assert HerdDQN.load(stream, device="cpu").action_space == frames_model.action_space


# --------------------------------------------------------------------------- spaces as plain JSON

FINITE = st.floats(-1e6, 1e6, allow_nan=False, width=32)
BOUND = st.one_of(FINITE, st.sampled_from([-np.inf, np.inf]))


@st.composite
def boxes(draw) -> spaces.Box:
    shape = tuple(draw(st.lists(st.integers(1, 4), min_size=1, max_size=3)))
    dtype = draw(st.sampled_from([np.float32, np.float64, np.uint8, np.int64]))
    size = int(np.prod(shape))
    if np.issubdtype(dtype, np.floating):
        low = np.array(draw(st.lists(BOUND, min_size=size, max_size=size)), dtype=dtype).reshape(shape)
        other = np.array(draw(st.lists(BOUND, min_size=size, max_size=size)), dtype=dtype).reshape(shape)
        high = np.maximum(low, other)
    else:
        info = np.iinfo(dtype) if dtype is np.uint8 else np.iinfo(np.int32)
        low = np.array(draw(st.lists(st.integers(info.min, info.max), min_size=size, max_size=size)), dtype=dtype)
        high = np.maximum(
            low, np.array(draw(st.lists(st.integers(info.min, info.max), min_size=size, max_size=size)), dtype=dtype)
        )
        low, high = low.reshape(shape), high.reshape(shape)
    if draw(st.booleans()):  # constant bounds, as the env's frames have
        low, high = np.full(shape, low.flat[0], dtype=dtype), np.full(shape, high.flat[0], dtype=dtype)
    return spaces.Box(low=low, high=high, shape=shape, dtype=dtype)


@given(space=st.one_of(boxes(), st.builds(spaces.Discrete, st.integers(1, 50), start=st.integers(-5, 5))))
@settings(max_examples=60, deadline=None)
def test_every_box_and_discrete_space_survives_standard_json(space):
    text = json.dumps(model_file.space_to_json(space), allow_nan=False)
    back = model_file.space_from_json(json.loads(text))
    assert type(back) is type(space) and back == space and back.dtype == space.dtype
    if isinstance(space, spaces.Box):
        assert np.array_equal(back.low, space.low) and np.array_equal(back.high, space.high)


@given(space=boxes())
@settings(max_examples=60, deadline=None)
def test_a_box_sb3_printed_in_full_is_rebuilt_exactly(space):
    """SB3 writes ``str(low)``; numpy prints every number of a small array (integers and
    infinities exactly; finite floats to numpy's printing precision)."""
    readable = {":type:": str(type(space)), "dtype": space.dtype.name, "_shape": list(space.shape)}
    readable.update(low=str(space.low), high=str(space.high))
    back = model_file.space_from_readable(readable)
    assert back == space and back.dtype == space.dtype
    if not np.issubdtype(space.dtype, np.floating):
        assert np.array_equal(back.low, space.low) and np.array_equal(back.high, space.high)


def test_an_elided_bound_is_rebuilt_only_when_constant():
    shape = [4, 84, 84]
    ramp = np.arange(np.prod(shape)).reshape(shape) % 256
    readable = {":type:": "<class 'gymnasium.spaces.box.Box'>", "dtype": "uint8", "_shape": shape}
    readable.update(low=str(np.zeros(shape, np.uint8)), high=str(ramp.astype(np.uint8)))
    assert "..." in readable["low"]
    with pytest.raises(ValueError, match="constant"):
        model_file.space_from_readable(readable)


# --------------------------------------------------------------------------- files that carry code

MARKER = "model-ran-code"


class RunsCode:
    """Unpickling this runs a shell command that creates the marker file."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {shlex.quote(str(self.marker))}",)


def payload(marker: Path) -> str:
    return base64.b64encode(pickle.dumps(RunsCode(marker))).decode()


def rewrite(path: Path, out: Path, change) -> Path:
    """A copy of the model zip ``path`` whose ``data`` JSON (and herdflow.json) ``change(data, settings)`` edits."""
    with zipfile.ZipFile(path) as archive:
        entries = {name: archive.read(name) for name in archive.namelist()}
    data = json.loads(entries["data"])
    settings = json.loads(entries.pop(model_file.SETTINGS_ENTRY, b"null"))
    settings = change(data, settings)
    entries["data"] = json.dumps(data).encode()
    if settings is not None:
        entries[model_file.SETTINGS_ENTRY] = json.dumps(settings).encode()
    with zipfile.ZipFile(out, "w") as archive:
        for name, raw in entries.items():
            archive.writestr(name, raw)
    return out


def every_pickle_runs_code(marker: Path, keep_settings: bool):
    """Every pickled value of ``data`` replaced by one that runs code (the readable attributes stay)."""

    def change(data, settings):
        for value in data.values():
            if model_file.is_serialized(value):
                value[model_file.SERIALIZED] = payload(marker)
        return settings if keep_settings else None

    return change


def an_extra_pickle_runs_code(marker: Path):
    def change(data, settings):
        data["extra"] = {":type:": "<class 'RunsCode'>", model_file.SERIALIZED: payload(marker)}
        return settings

    return change


def an_unreadable_policy_runs_code(marker: Path):
    def change(data, settings):
        data["policy_class"] = {":type:": "<class 'abc.ABCMeta'>", model_file.SERIALIZED: payload(marker)}
        return None

    return change


@pytest.fixture(scope="module")
def model_files(tmp_path_factory):
    """Tiny HerdDQNs, saved by herdflow and by SB3 alone: of the default env (rollout's, with no
    params file), of the repository params' env (evaluate's), and of another observation size
    (the cue task's 36-px frames)."""
    from herdflow.params import read_params

    folder = tmp_path_factory.mktemp("models")
    herd_model().save(folder / "model.zip")
    sb3_save(herd_model(), folder / "sb3.zip")
    repo_env = read_params(REPO / "params.yaml").env
    herd_model(repo_env).save(folder / "repo-model.zip")
    sb3_save(herd_model(repo_env), folder / "repo-sb3.zip")
    env = make_vec_env(lambda: CueEnv(), n_envs=1, seed=0)
    HerdDQN("NoisyCnnPolicy", env, **TINY).save(folder / "cue.zip")
    return folder


# name: (the file it is a copy of, its edit)
EVIL = {
    "every-pickle": ("model", lambda marker: every_pickle_runs_code(marker, True)),
    "every-pickle-sb3-file": ("sb3", lambda marker: every_pickle_runs_code(marker, False)),
    "extra-pickle": ("model", an_extra_pickle_runs_code),
    "unreadable-policy": ("sb3", an_unreadable_policy_runs_code),
    "other-env-every-pickle": ("cue", lambda marker: every_pickle_runs_code(marker, True)),
}
# The evil copies herdflow can load (the payloads are ignored) and the ones it refuses.
LOADABLE = ("every-pickle", "every-pickle-sb3-file", "other-env-every-pickle")
# The loadable ones whose model fits the env it is used with.
FITTING = ("every-pickle", "every-pickle-sb3-file")


def evil_copy(files: Path, name: str, marker: Path, prefix: str = "") -> Path:
    base, change = EVIL[name]
    source = files / (f"{prefix}{base}.zip" if base != "cue" else "cue.zip")
    return rewrite(source, marker.parent / "evil.zip", change(marker))


@pytest.fixture(params=sorted(EVIL))
def evil(request, model_files, tmp_path):
    """(name, the evil copy of a default-env model, the marker its payloads would create)."""
    marker = tmp_path / MARKER
    return request.param, evil_copy(model_files, request.param, marker), marker


@pytest.fixture(params=sorted(EVIL))
def evil_for_params(request, model_files, tmp_path):
    """The same copies, made from models of the repository params' env."""
    marker = tmp_path / MARKER
    return request.param, evil_copy(model_files, request.param, marker, prefix="repo-"), marker


def test_the_evil_files_do_run_code_when_unpickled(evil):
    """The payload is real: SB3's json_to_data (what SB3's own load calls) creates the marker."""
    from stable_baselines3.common.save_util import json_to_data

    _, path, marker = evil
    with zipfile.ZipFile(path) as archive:
        json_to_data(archive.read("data").decode())
    assert marker.exists()


def test_loading_never_runs_code_from_the_file(evil):
    name, path, marker = evil
    if name in LOADABLE:
        assert HerdDQN.load(path, device="cpu").action_space.n >= 1
        assert load_model(path).observation_space.shape
    else:
        with pytest.raises(FieldError, match=r"evil\.zip: data\.(extra|policy_class): "):
            HerdDQN.load(path, device="cpu")
        with pytest.raises(ModelError, match=r"evil\.zip: data\.") as refused:
            load_model(path)
        assert "\n" not in str(refused.value)
    assert not marker.exists()


@pytest.fixture
def read_models(monkeypatch) -> list[str]:
    """The model files read (by name), so that a test knows its evil file was loaded, not skipped."""
    seen: list[str] = []
    original = model_file.read_entries

    def spy(contents, source):
        seen.append(source)
        return original(contents, source)

    monkeypatch.setattr(model_file, "read_entries", spy)
    return seen


def _rollout(scenario: Path, model: Path, json_out: Path, *extra: str) -> list[str]:
    return ["rollout", str(scenario), "--method", "dqn", "--model", str(model), "--episodes", "1", "--max-steps", "10",
            "--sheep", "3", "--json", str(json_out), *extra]  # fmt: skip


def _evaluate(model: Path, out: Path) -> list[str]:
    return ["evaluate", "--params", str(REPO / "params.yaml"), "--out", str(out), "--method", "dqn", "--group", "fear",
            "--model", str(model)]  # fmt: skip


@pytest.fixture
def scenario_file(tmp_path):
    path = tmp_path / "fence.yaml"
    save_scenario(make_scenario(), path)
    return path


def test_rollout_with_an_evil_model_runs_no_code(evil, read_models, scenario_file, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)  # no params.yaml: the built-in defaults
    name, path, marker = evil
    out = tmp_path / "rollout.json"
    code, _stdout, err = run_main(_rollout(scenario_file, path, out), monkeypatch, capsys)
    if name in FITTING:
        assert code in (0, None), err
        assert json.loads(out.read_text())["method"] == "dqn"
    else:  # refused, or of another env: one line, nothing written
        assert code == 2 and err.startswith("error: --model: ") and len(err.strip().splitlines()) == 1, err
        assert "Traceback" not in err and not out.exists()
    assert str(path) in read_models
    assert not marker.exists()


def test_evaluate_with_an_evil_model_runs_no_code(evil_for_params, read_models, tmp_path, monkeypatch, capsys):
    """evaluate loads the model before any episode; a missing scenarios folder then stops it
    (an evil copy that loads and fits would otherwise run the whole group)."""
    name, path, marker = evil_for_params
    out = tmp_path / "eval"
    args = [*_evaluate(path, out), "--scenarios", str(tmp_path / "no-scenarios")]
    code, _stdout, err = run_main(args, monkeypatch, capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    if name in FITTING:  # loaded: the next input is missing
        assert "no-scenarios" in err and "--model" not in err, err
    else:
        assert err.startswith("error: --model: "), err
    assert str(path) in read_models
    assert "Traceback" not in err and not out.exists()
    assert not marker.exists()


# --------------------------------------------------------------------------- what the CLI names


def test_rollout_names_a_bad_field_file_as_field_not_model(model_files, scenario_file, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "rollout.json"
    args = _rollout(scenario_file, model_files / "model.zip", out, "--field", str(tmp_path / "nothere.json"))
    code, _stdout, err = run_main(args, monkeypatch, capsys)
    assert code == 2 and len(err.strip().splitlines()) == 1
    assert err.startswith("error: --field: ") and "nothere.json" in err and "--model" not in err
    assert not out.exists()


@pytest.fixture(scope="module")
def other_env_sb3_model(tmp_path_factory):
    """A plain SB3 DQN of another env (the cue task's 36-px frames), saved by SB3."""
    path = tmp_path_factory.mktemp("sb3-dqn") / "dqn.zip"
    env = make_vec_env(lambda: CueEnv(), n_envs=1, seed=0)
    DQN("MlpPolicy", env, **TINY).save(path)
    return path


def test_a_model_of_another_env_is_named_once(other_env_sb3_model, scenario_file, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    for args in (
        _rollout(scenario_file, other_env_sb3_model, tmp_path / "r.json"),
        _evaluate(other_env_sb3_model, tmp_path / "e"),
    ):
        code, _stdout, err = run_main(args, monkeypatch, capsys)
        assert code == 2 and len(err.strip().splitlines()) == 1, err
        assert err.startswith("error: --model: observes (4, 36, 36), but params env gives ("), err
        assert err.count("--model") == 1


def test_rollout_dqn_without_a_model_names_the_option(scenario_file, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    code, _stdout, err = run_main(["rollout", str(scenario_file), "--method", "dqn"], monkeypatch, capsys)
    assert code == 2 and err.startswith("error: --model: ") and "trained model" in err


def test_a_file_that_is_not_a_model_zip_is_one_line(tmp_path):
    (tmp_path / "notes.zip").write_bytes(b"not a zip")
    with zipfile.ZipFile(tmp_path / "empty.zip", "w") as archive:
        archive.writestr("readme.txt", "hello")
    with pytest.raises(HerdflowError, match=r"notes\.zip: not a zip file"):
        HerdDQN.load(tmp_path / "notes.zip")
    with pytest.raises(ModelError, match=r"empty\.zip: data: missing"):
        load_model(tmp_path / "empty.zip")


@pytest.mark.parametrize("name", ["every-pickle", "every-pickle-sb3-file", "extra-pickle"])
def test_resume_loads_a_checkpoint_without_running_its_pickles(tmp_path, name):
    """``train --resume``'s loader: an evil checkpoint of the run's own settings loads with
    nothing run (a file SB3 wrote takes the run's train_freq), or is refused in one line."""
    from herdflow.env.vec_env import HerdVecEnv
    from herdflow.loader import load_params
    from herdflow.rl.config import learner_params_from
    from herdflow.training.run import load_checkpoint
    from herdflow.training.settings import env_options

    params = load_params(REPO / "experiments" / "params" / "frames.yaml")  # the CNN's checkpoints
    kwargs = learner_params_from(params).herd_dqn_kwargs()
    env = HerdVecEnv.from_options(1, **env_options(params, None))
    small = {"buffer_size": 16, "learning_starts": NO_TRAINING}
    model = HerdDQN("NoisyCnnPolicy", env, device="cpu", **{**kwargs, **small})
    model.save(tmp_path / "model.zip")
    sb3_save(model, tmp_path / "sb3.zip")
    marker = tmp_path / MARKER
    path = evil_copy(tmp_path, name, marker)
    if name in FITTING:
        resumed = load_checkpoint(path, env, kwargs, "cpu")
        assert resumed.train_freq == model.train_freq and resumed.observation_space == model.observation_space
    else:
        with pytest.raises(HerdflowError, match=r"evil\.zip: data\.extra: kept only in pickled form"):
            load_checkpoint(path, env, kwargs, "cpu")
    assert not marker.exists()
    env.close()


def test_a_weights_entry_that_carries_code_is_refused_in_one_line(model_files, tmp_path):
    """The tensors are read with torch's weights-only unpickler: a ``.pth`` holding anything
    else is refused, and its payload never runs."""
    marker = tmp_path / MARKER
    with zipfile.ZipFile(model_files / "model.zip") as archive:
        entries = {name: archive.read(name) for name in archive.namelist()}
    weights = io.BytesIO()
    th.save({"q_net.weight": RunsCode(marker)}, weights)
    entries["policy.pth"] = weights.getvalue()
    path = tmp_path / "evil.zip"
    with zipfile.ZipFile(path, "w") as archive:
        for name, raw in entries.items():
            archive.writestr(name, raw)
    with pytest.raises(ModelError, match=r"evil\.zip: a \.pth entry holds more than tensors") as refused:
        load_model(path)
    assert "\n" not in str(refused.value)
    assert not marker.exists()
