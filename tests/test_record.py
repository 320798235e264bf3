"""Recordings (docs/recordings.md): trace collection, the .rrd file, its read-back, the viewer.

A short batched rollout is driven here with a plain "push from behind" shepherd force, so
the tests depend on nothing but the simulator.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import needs_vulkan

from herdflow.errors import HerdflowError
from herdflow.field.potential import FieldParams, PotentialField
from herdflow.record import RecordParams, TraceCollector, episode_path, write_recording
from herdflow.record.rrd import OBSTACLE_COLOR, TIMELINE
from herdflow.sim import FlockSimulator, SimParams

RERUN = str(Path(sys.executable).with_name("rerun"))
EPISODE_LIMITS = [100, 73, 88]  # different lengths: each episode must stop at its own end
EVERY = 4
OBS_SHAPE = (84, 84)


def push_from_behind(state) -> np.ndarray:
    """Shepherd force towards a point 3 m behind the flock, away from the goal."""
    center = state.flock_center()
    away = center - state.goal_center
    away /= np.maximum(np.linalg.norm(away, axis=1, keepdims=True), 1e-9)
    return 2.0 * (center + 3.0 * away - state.shepherd_position)


def run_batch(scenario, every: int, with_learner: bool = False, frame_skip: int = 1):
    """(final state, traces) of a 3-episode batch recorded with ``every``."""
    simulator = FlockSimulator(SimParams())
    seeds = [11, 12, 13]
    state = simulator.reset(scenario, seeds=seeds, n_sheep=[7, 5, 6], max_steps=EPISODE_LIMITS)
    collector = TraceCollector(len(seeds), seeds=seeds, every=every)
    rng = np.random.default_rng(0)

    def learner_inputs(reward: float = -0.1):
        if not with_learner:
            return {}
        obs = np.zeros((len(seeds),) + OBS_SHAPE, dtype=np.uint8)
        obs[:, 30:50, 30:50] = rng.integers(100, 255, size=(len(seeds), 1, 1))
        return {"reward": np.full(len(seeds), reward), "observation": obs}

    collector.record(state, **learner_inputs(reward=0.0))  # no reward before the first step
    while not state.done.all():
        simulator.step(state, push_from_behind(state), n_steps=frame_skip)
        collector.record(state, **learner_inputs())
    return state, collector.traces(state)


def expected_steps(final: int, every: int) -> list[int]:
    steps = list(range(0, final + 1, every))
    return steps if steps[-1] == final else steps + [final]


@pytest.fixture(scope="module")
def batch(request):
    from conftest import make_scenario

    return run_batch(make_scenario(), EVERY, with_learner=True)


@pytest.fixture(scope="module")
def recording(batch, tmp_path_factory):
    from conftest import make_scenario

    scenario = make_scenario()
    _, traces = batch
    field = PotentialField.build(scenario, FieldParams(beta=0.4, gamma=20.0, delta=0.4))
    path = tmp_path_factory.mktemp("rec") / "batch.rrd"
    # every=1: write every collected sample (they are already EVERY apart).
    write_recording(path, scenario, traces, field=field, every=1)
    return path, traces


@pytest.fixture(scope="module")
def rerun_env(tmp_path_factory):
    """An environment whose HOME is a temporary folder, analytics off."""
    home = tmp_path_factory.mktemp("home")
    runtime = home / "run"
    runtime.mkdir(mode=0o700)
    env = dict(os.environ, HOME=str(home), XDG_RUNTIME_DIR=str(runtime), XDG_CONFIG_HOME=str(home / ".config"))
    subprocess.run([RERUN, "analytics", "disable"], env=env, capture_output=True, check=False)
    return env


# -- collection -----------------------------------------------------------------------------


def test_collector_samples_every_k_steps_and_the_final_one(batch):
    state, traces = batch
    assert [t.final_step for t in traces] == EPISODE_LIMITS  # nobody reaches the goal in 100 steps
    for trace, n_sheep in zip(traces, [7, 5, 6]):
        assert trace.steps.tolist() == expected_steps(trace.final_step, EVERY)
        T = len(trace)
        assert trace.sheep.shape == (T, 7, 2) and trace.alive.shape == (T, 7)
        assert (trace.alive.sum(axis=1) == n_sheep).all()
        assert trace.shepherd.shape == (T, 2) and trace.flock_center.shape == (T, 2)
        assert trace.flock_radius.shape == trace.goal_distance.shape == (T,)
        assert trace.observation.shape == (T,) + OBS_SHAPE and trace.observation.dtype == np.uint8
        assert trace.termination == "timeout" and not trace.success
    # The last sample is the final state.
    last = traces[0]
    np.testing.assert_allclose(last.sheep[-1][last.alive[-1]], state.positions[0][state.alive[0]], atol=1e-5)
    np.testing.assert_allclose(last.flock_radius[-1], state.flock_radius()[0], atol=1e-5)
    # The return sums the reward of every step, sampled or not.
    np.testing.assert_allclose(traces[1].episode_return[-1], -0.1 * EPISODE_LIMITS[1], rtol=1e-5)


def test_collector_with_frame_skip_keeps_spacing_and_final_step(fence_scenario):
    _, traces = run_batch(fence_scenario, every=7, frame_skip=5)
    for trace in traces:
        gaps = np.diff(trace.steps)
        assert (gaps[:-1] == 10).all()  # smallest multiple of the skip >= every
        assert trace.final_step == EPISODE_LIMITS[trace.episode]
        assert trace.reward is None and trace.observation is None


def test_subsample_thins_and_keeps_the_final_step(batch):
    _, traces = batch
    thinned = traces[1].subsample(3 * EVERY)
    assert thinned.steps.tolist() == expected_steps(traces[1].final_step, 3 * EVERY)
    assert len(thinned.observation) == len(thinned)


def test_collector_rejects_bad_arguments(fence_scenario):
    with pytest.raises(HerdflowError):
        TraceCollector(0)
    with pytest.raises(HerdflowError):
        TraceCollector(2, every=0)
    with pytest.raises(HerdflowError):
        TraceCollector(2, seeds=[1])
    with pytest.raises(HerdflowError):
        RecordParams(every=0)


# -- the file -------------------------------------------------------------------------------


def test_rrd_verify_passes(recording, rerun_env):
    path, _ = recording
    done = subprocess.run([RERUN, "rrd", "verify", str(path)], env=rerun_env, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr


def test_read_back_shows_entities_and_every_sampled_step(recording):
    from rerun.chunk import RrdReader

    path, traces = recording
    temporal_steps: dict[str, list[int]] = {}
    static_entities = set()
    for chunk in RrdReader(path).stream():
        if chunk.is_static:
            static_entities.add(chunk.entity_path)
            continue
        batch = chunk.to_record_batch()
        temporal_steps.setdefault(chunk.entity_path, []).extend(batch.column(TIMELINE).to_pylist())
    for name in (
        "/world",
        "/world/border",
        "/world/obstacles",
        "/world/goal",
        "/world/start",
        "/world/field/potential",
        "/world/field/gradient",
    ):
        assert name in static_entities, name
    for trace in traces:
        base = "/" + episode_path(trace.episode)
        steps = trace.steps.tolist()
        for entity in (
            "world/sheep",
            "world/shepherd",
            "world/flock/center",
            "world/flock/circle",
            "agent/observation",
            "metrics/radius",
            "metrics/goal_distance",
            "metrics/reward",
            "metrics/return",
        ):
            assert sorted(temporal_steps[f"{base}/{entity}"]) == steps, entity
        # Trails start at the second sample (a segment needs a previous one).
        assert sorted(temporal_steps[f"{base}/world/trails/sheep"]) == steps[1:]
        assert sorted(temporal_steps[f"{base}/events"]) == [0, trace.final_step]
    # The blueprint travels with the recording.
    assert RrdReader(path).blueprints()


def test_same_rollout_gives_an_equal_recording(recording, rerun_env, tmp_path, fence_scenario):
    """Bytes and chunk order differ run to run; `rerun rrd compare --unordered` says the data match."""
    path, _ = recording
    _, traces = run_batch(fence_scenario, EVERY, with_learner=True)
    field = PotentialField.build(fence_scenario, FieldParams(beta=0.4, gamma=20.0, delta=0.4))
    again = write_recording(tmp_path / "again.rrd", fence_scenario, traces, field=field, every=1)
    done = subprocess.run(
        [RERUN, "rrd", "compare", "--unordered", str(path), str(again)], env=rerun_env, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stdout + done.stderr


def test_write_recording_thins_with_every(batch, tmp_path, fence_scenario):
    from rerun.chunk import RrdReader

    _, traces = batch
    path = write_recording(tmp_path / "thin.rrd", fence_scenario, traces, every=3 * EVERY)
    steps = []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path == "/" + episode_path(0) + "/world/sheep" and not chunk.is_static:
            steps.extend(chunk.to_record_batch().column(TIMELINE).to_pylist())
    assert sorted(steps) == expected_steps(traces[0].final_step, 3 * EVERY)
    assert not list(tmp_path.glob(".*tmp*"))  # the temporary file was renamed into place


def test_write_recording_needs_traces(tmp_path, fence_scenario):
    with pytest.raises(HerdflowError):
        write_recording(tmp_path / "none.rrd", fence_scenario, [])


# -- the viewer -----------------------------------------------------------------------------


def test_view_missing_file_is_a_one_line_error(tmp_path, monkeypatch, capsys):
    from stages import cli

    monkeypatch.setattr(
        sys, "argv", ["herdflow", "view", str(tmp_path / "missing.rrd"), "--screenshot", str(tmp_path / "x.png")]
    )
    with pytest.raises(SystemExit) as exited:
        cli.main()
    assert exited.value.code == 2
    err = capsys.readouterr().err
    assert err.strip().count("\n") == 0 and "no such recording" in err
    assert not (tmp_path / "x.png").exists()


@needs_vulkan
def test_headless_screenshot_shows_the_map(recording, tmp_path):
    from PIL import Image

    from herdflow.record.viewer import screenshot

    path, _ = recording
    png = screenshot(path, tmp_path / "shot.png", window_size="640x400")  # small: software rendering
    pixels = np.asarray(Image.open(png).convert("RGB"), dtype=float)
    assert pixels.shape[0] >= 400 and pixels.shape[1] >= 640
    assert pixels.std() > 10.0  # not blank
    near_obstacle = np.linalg.norm(pixels - np.array(OBSTACLE_COLOR, dtype=float), axis=-1) < 40.0
    assert near_obstacle.sum() > 200  # the fence (outline and field cells) is drawn
