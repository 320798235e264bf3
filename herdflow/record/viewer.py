"""The Rerun viewer, on a screen or headless: open a recording, or render it to a PNG.

:func:`open_viewer` starts the viewer that ships with rerun-sdk (``rerun FILE``) and
returns when the viewer is closed. :func:`screenshot` runs the same viewer
without a screen (``--headless --renderer vulkan``; on a machine without a GPU that
needs a software Vulkan driver such as Debian's ``mesa-vulkan-drivers``), lets it render
the recording with its blueprint and writes a PNG. ``HOME`` and ``XDG_RUNTIME_DIR`` point
to a temporary folder there, so the viewer writes no settings or analytics state anywhere
else.
"""

from __future__ import annotations

import io
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from herdflow.atomic import atomic_file
from herdflow.errors import HerdflowError

DEFAULT_WINDOW_SIZE = "1200x800"
# Rendering on a software rasteriser takes seconds; a viewer still running after this
# long is stuck (e.g. a driver that never presents a frame).
SCREENSHOT_TIMEOUT_S = 120.0
# Waiting for the viewer: how often to ask whether it has loaded, how long between two
# screenshots compared, and when two count as the same picture (the notification toasts
# fade and the data arrive on demand, so a picture is final once it stops changing).
POLL_INTERVAL_S = 0.2
SETTLE_INTERVAL_S = 1.0
SETTLE_PIXEL_DELTA = 8  # per-channel difference below which a pixel is unchanged
SETTLE_CHANGED_FRACTION = 0.002  # at most this share of pixels may differ
_WINDOW_SIZE = re.compile(r"^[1-9][0-9]{1,4}x[1-9][0-9]{1,4}$")


def rerun_executable() -> str:
    """The ``rerun`` CLI of the environment herdflow runs in (the venv's first)."""
    beside = Path(sys.executable).with_name("rerun")
    if beside.exists():
        return str(beside)
    found = shutil.which("rerun")
    if found is None:
        raise HerdflowError("rerun: the Rerun viewer executable is not installed (pip install rerun-sdk)")
    return found


def _check_recording(path: Path) -> None:
    if not path.is_file():
        raise HerdflowError(f"{path}: no such recording")


def _last_error_line(text: str) -> str:
    """The most telling line of the viewer's log: its last ERROR/panic line, else its last line."""
    lines = [re.sub(r"\x1b\[[0-9;]*m", "", line).strip() for line in text.splitlines()]
    lines = [line for line in lines if line]
    for line in reversed(lines):
        if "ERROR" in line or "panicked" in line or "error" in line.lower():
            return line
    return lines[-1] if lines else "no output"


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def _pixels(png: bytes) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int16)


def _settled(previous: np.ndarray | None, current: np.ndarray) -> bool:
    """Two consecutive frames (nearly) equal: the lazily fetched data has all been drawn."""
    if previous is None or previous.shape != current.shape:
        return False
    changed = np.abs(previous - current).max(axis=-1) > SETTLE_PIXEL_DELTA
    return float(changed.mean()) <= SETTLE_CHANGED_FRACTION


def screenshot(
    recording: Path, out: Path, window_size: str = DEFAULT_WINDOW_SIZE, timeout_s: float = SCREENSHOT_TIMEOUT_S
) -> Path:
    """Render ``recording`` in the headless Rerun viewer and save the window as ``out`` (PNG).

    The viewer runs as ``rerun FILE --headless --renderer vulkan --window-size WxH`` on a
    free local port. Its own ``--screenshot-to`` is not used: rerun 0.41 registers a file
    with its local catalog and fetches chunks on demand, so that flag's screenshot often
    shows the map without the (not yet fetched) flock. Instead this asks the viewer, over
    its control API, until it reports nothing left loading, then takes screenshots until
    two consecutive ones agree and saves the last.

    :param recording: the ``.rrd`` to show
    :param out: the PNG to write
    :param window_size: ``WIDTHxHEIGHT`` in logical points
    :param timeout_s: give up after this many seconds
    :raises HerdflowError: when the file is missing, the size is malformed, or the viewer
        (or its graphics driver) fails
    """
    _check_recording(recording)
    if not _WINDOW_SIZE.match(window_size):
        raise HerdflowError(f"window size: expected WIDTHxHEIGHT such as {DEFAULT_WINDOW_SIZE}, got {window_size!r}")
    out = Path(out)
    rerun = rerun_executable()
    deadline = time.monotonic() + timeout_s
    with tempfile.TemporaryDirectory(prefix="herdflow-view-") as home:
        runtime = Path(home) / "run"
        runtime.mkdir(mode=0o700)
        env = dict(
            os.environ,
            HOME=home,
            XDG_RUNTIME_DIR=str(runtime),
            XDG_CONFIG_HOME=str(Path(home) / ".config"),
            XDG_DATA_HOME=str(Path(home) / ".local" / "share"),
            XDG_CACHE_HOME=str(Path(home) / ".cache"),
        )
        subprocess.run([rerun, "analytics", "disable"], env=env, capture_output=True, check=False)
        port = _free_port()
        log_path = Path(home) / "viewer.log"
        command = [
            rerun,
            str(recording.resolve()),
            "--headless",
            "--renderer",
            "vulkan",
            "--bind",
            "127.0.0.1",
            "--port",
            str(port),
            "--window-size",
            window_size,
            "--hide-welcome-screen",
        ]
        with log_path.open("w") as log:
            # Its own session: the `rerun` entry point is a Python wrapper around the real
            # binary, so stopping the viewer means signalling the whole process group.
            viewer = subprocess.Popen(command, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
        try:
            png = _capture(viewer, f"rerun+http://127.0.0.1:{port}/proxy", deadline, home)
        except HerdflowError as exc:
            detail = _last_error_line(log_path.read_text(errors="replace")) if viewer.poll() is not None else ""
            if "adapter" in detail.lower():
                detail += " (needs a Vulkan driver; without a GPU: apt-get install mesa-vulkan-drivers)"
            raise HerdflowError(f"{recording}: {exc}" + (f": {detail}" if detail else "")) from None
        finally:
            _stop(viewer)
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(out, "wb") as stream:
        stream.write(png)
    return out


def _stop(viewer: subprocess.Popen) -> None:
    """Stop the viewer's process group (the wrapper and the binary it started)."""
    try:
        os.killpg(viewer.pid, signal.SIGTERM)
    except ProcessLookupError:
        return
    try:
        viewer.wait(timeout=10)
    except subprocess.TimeoutExpired:
        pass
    try:
        # Whatever of the group is left (the binary, when only the wrapper honoured SIGTERM).
        os.killpg(viewer.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    viewer.wait()


def _capture(viewer: subprocess.Popen, url: str, deadline: float, scratch: str) -> bytes:
    """Connect to the headless viewer at ``url``, wait for the load, return a settled PNG
    (frames are written into the folder ``scratch``)."""
    from rerun.experimental import ViewerClient

    client = None
    state = None
    while time.monotonic() < deadline:
        if viewer.poll() is not None:
            raise HerdflowError(f"the headless viewer exited with status {viewer.returncode}")
        try:
            client = client or ViewerClient.connect(url)
            state = client.get_state()
            if state.recordings and not state.loading:
                break
        except HerdflowError:
            raise
        except Exception:  # noqa: BLE001 - not listening yet; the viewer is still starting
            client = None
        time.sleep(POLL_INTERVAL_S)
    else:
        raise HerdflowError("the headless viewer did not load the recording in time")
    previous = None
    frame = Path(scratch) / "frame.png"
    # The last step of the active timeline: the blueprint already follows it; seeking there
    # before each screenshot also wakes the viewer, which paints only when something changes.
    recording = next((r for r in state.recordings if r.store_id == state.active_recording), state.recordings[0])
    timeline = next(
        (t for t in recording.timelines if t.name == recording.current_timeline and t.time_type == "sequence"), None
    )
    failure = None
    while time.monotonic() < deadline:
        if viewer.poll() is not None:
            raise HerdflowError(f"the headless viewer exited with status {viewer.returncode}")
        try:
            if timeline is not None:
                client.set_time(timeline.name, sequence=int(timeline.end), play_state="paused")
            # Saved by the viewer itself: returning large PNGs over the control API stalls.
            client.save_screenshot(str(frame))
            png = frame.read_bytes()
        except Exception as exc:  # noqa: BLE001 - retried: see below
            # The first frame on a software rasteriser compiles every shader and can outlast
            # the control API's 15 s deadline on a loaded machine; ask again until ours.
            failure = exc
            continue
        current = _pixels(png)
        if _settled(previous, current):
            return png
        previous = current
        time.sleep(SETTLE_INTERVAL_S)
    if failure is not None and previous is None:
        raise HerdflowError(f"the headless viewer failed to render: {failure}")
    raise HerdflowError("the headless viewer's picture did not settle in time")


def open_viewer(recording: Path) -> None:
    """Open ``recording`` in the Rerun viewer and return when the viewer is closed."""
    _check_recording(recording)
    try:
        done = subprocess.run([rerun_executable(), str(recording)], check=False)
    except OSError as exc:
        raise HerdflowError(f"{recording}: cannot start the Rerun viewer: {exc}") from None
    if done.returncode != 0:
        raise HerdflowError(f"{recording}: the Rerun viewer exited with status {done.returncode}")
