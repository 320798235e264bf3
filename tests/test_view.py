"""``herdflow view`` (docs/recordings.md): what it refuses before a viewer starts, where the
viewer listens, and that no viewer process outlives it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from herdflow.errors import HerdflowError
from herdflow.record import viewer
from herdflow.record.viewer import BIND_ADDRESS, RRD_MAGIC, check_recording, viewer_command

# The header rerun-sdk 0.41 writes (magic, version 0.41.0, LZ4 + protobuf), then some bytes.
HEADER = RRD_MAGIC + bytes([0, 41, 0, 0, 1, 2, 0, 0])
NOT_RECORDINGS = {
    "map.yaml": b"name: room\nworld: [50, 50]\nstart: {center: [5, 5], radius: 2}\n",
    "fake.rrd": b"",
    "random.rrd": bytes(range(7, 250, 3)),
    "header-only.rrd": HEADER,
    "old.rrd": b"RRF1" + bytes(64),
}


def _never_spawned(*_args, **_kwargs):
    raise AssertionError("a viewer was started for a file that is not a recording")


def _run_cli(monkeypatch, argv: list[str]) -> int:
    from stages import cli

    monkeypatch.setattr(sys, "argv", ["herdflow", *argv])
    with pytest.raises(SystemExit) as exited:
        cli.main()
    return exited.value.code


@pytest.mark.parametrize("name", sorted(NOT_RECORDINGS))
@pytest.mark.parametrize("screenshot", [False, True])
def test_view_of_a_file_that_is_not_a_recording_starts_no_viewer(tmp_path, monkeypatch, capsys, name, screenshot):
    path = tmp_path / name
    path.write_bytes(NOT_RECORDINGS[name])
    monkeypatch.setattr(viewer, "spawn_viewer", _never_spawned)
    monkeypatch.setattr(subprocess, "run", _never_spawned)  # not even `rerun analytics disable`
    out = tmp_path / "shot.png"
    code = _run_cli(monkeypatch, ["view", str(path)] + (["--screenshot", str(out)] if screenshot else []))
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err.count("\n") == 0 and err.startswith(f"error: {path}:")
    assert not out.exists()


def test_view_of_a_folder_is_a_one_line_error(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(viewer, "spawn_viewer", _never_spawned)
    assert _run_cli(monkeypatch, ["view", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "is a folder" in err


@settings(max_examples=200, deadline=None)
@given(head=st.binary(max_size=64).filter(lambda data: not data.startswith(RRD_MAGIC)))
def test_any_file_without_the_rrd_header_is_refused(tmp_path_factory, head):
    path = tmp_path_factory.mktemp("bytes") / "x.rrd"
    path.write_bytes(head)
    with pytest.raises(HerdflowError, match="x.rrd"):
        check_recording(path)


def test_a_recording_written_by_rerun_passes_the_check(tmp_path):
    import rerun as rr

    path = tmp_path / "real.rrd"
    stream = rr.RecordingStream("herdflow-test")
    stream.save(str(path))
    stream.log("point", rr.Points2D([[0.0, 0.0]]))
    stream.flush()
    del stream
    check_recording(path)  # no error: the header of rerun-sdk's own writer


@pytest.mark.parametrize("headless", [False, True])
def test_the_viewer_listens_on_localhost_only(tmp_path, headless):
    command = viewer_command("rerun", tmp_path / "a.rrd", headless=headless, port=9999, window_size="640x400")
    assert command[command.index("--bind") + 1] == BIND_ADDRESS == "127.0.0.1"
    assert command.count("--bind") == 1


def test_open_viewer_starts_the_bound_command(tmp_path, monkeypatch):
    path = tmp_path / "a.rrd"
    path.write_bytes(HEADER + b"\0" * 16)
    started = []

    def spawn(command, **popen):
        started.append(command)
        return subprocess.Popen([sys.executable, "-c", "pass"], start_new_session=True)

    monkeypatch.setattr(viewer, "spawn_viewer", spawn)
    monkeypatch.setattr(viewer, "rerun_executable", lambda: "rerun")
    viewer.open_viewer(path)
    (command,) = started
    assert command[command.index("--bind") + 1] == "127.0.0.1"


# A stand-in for `rerun`: answers `analytics` at once; as a viewer, starts a child (as the
# `rerun` script starts the binary), writes both ids and never serves anything.
FAKE_RERUN = """#!/bin/sh
[ "$1" = analytics ] && exit 0
sleep 300 &
echo "$$ $!" > "{pids}"
wait
"""


def _fake_rerun(tmp_path: Path) -> tuple[Path, Path]:
    pids = tmp_path / "pids"
    script = tmp_path / "rerun"
    script.write_text(FAKE_RERUN.format(pids=pids))
    script.chmod(0o755)
    return script, pids


def _alive(pid: int) -> bool:
    """True while ``pid`` runs (a zombie, waiting for a reaper, counts as gone)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state != "Z"


def _read_pids(pids: Path, timeout_s: float = 20.0) -> list[int]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pids.exists() and pids.read_text().strip().count(" ") == 1:
            return [int(p) for p in pids.read_text().split()]
        time.sleep(0.05)
    raise AssertionError("the fake viewer never started")


def _gone(pid_list: list[int], timeout_s: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if not any(_alive(pid) for pid in pid_list):
            return True
        time.sleep(0.05)
    return False


def test_screenshot_that_times_out_leaves_no_viewer_process(tmp_path, monkeypatch):
    script, pids = _fake_rerun(tmp_path)
    recording = tmp_path / "broken.rrd"
    recording.write_bytes(HEADER + b"\xff" * 64)  # the right header, nothing a viewer can load
    monkeypatch.setattr(viewer, "rerun_executable", lambda: str(script))
    with pytest.raises(HerdflowError, match="in time"):
        viewer.screenshot(recording, tmp_path / "shot.png", timeout_s=2.0)
    started = [int(p) for p in pids.read_text().split()]
    assert _gone(started), "a viewer process outlived the screenshot"
    assert not (tmp_path / "shot.png").exists()


def test_sigterm_during_a_screenshot_stops_the_viewer(tmp_path):
    script, pids = _fake_rerun(tmp_path)
    recording = tmp_path / "broken.rrd"
    recording.write_bytes(HEADER + b"\xff" * 64)
    code = (
        "import sys; from herdflow.record import viewer; "
        f"viewer.rerun_executable = lambda: {str(script)!r}; "
        f"viewer.screenshot(viewer.Path({str(recording)!r}), viewer.Path({str(tmp_path / 'shot.png')!r}), "
        "timeout_s=120)"
    )
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(Path(__file__).resolve().parents[1]), *sys.path]))
    herdflow = subprocess.Popen([sys.executable, "-c", code], env=env, stderr=subprocess.PIPE)
    started = _read_pids(pids)
    herdflow.send_signal(signal.SIGTERM)
    _, stderr = herdflow.communicate(timeout=30)
    assert herdflow.returncode == 128 + signal.SIGTERM
    assert b"Traceback" not in stderr
    assert _gone(started), "a viewer process outlived herdflow"
