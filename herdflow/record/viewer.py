"""The Rerun viewer, on a screen or headless: open a recording, or render it to a PNG.

:func:`open_viewer` starts the viewer that ships with rerun-sdk (``rerun FILE``) and
returns when the viewer is closed. :func:`screenshot` runs the same viewer
without a screen (``--headless --renderer vulkan``; on a machine without a GPU that
needs a software Vulkan driver such as Debian's ``mesa-vulkan-drivers``), lets it render
the recording with its blueprint and writes a PNG. ``HOME`` and ``XDG_RUNTIME_DIR`` point
to a temporary folder there, so the viewer writes no settings or analytics state anywhere
else.

Both check the file first (:func:`check_recording`: it must start with the ``.rrd`` header),
so a file that is not a recording is refused before any viewer starts. The viewer's server
(rerun listens on 0.0.0.0 unless told otherwise) is bound to 127.0.0.1, and the viewer runs
in a process group of its own that is stopped as a whole when herdflow returns, fails, is
interrupted or is terminated.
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
import threading
import time
from contextlib import contextmanager
from importlib.util import find_spec
from pathlib import Path
from typing import Iterator

import numpy as np

from herdflow.atomic import atomic_file
from herdflow.errors import HerdflowError

DEFAULT_WINDOW_SIZE = "1200x800"
# Rendering on a software rasteriser takes seconds; a viewer still running after this
# long is stuck (e.g. a driver that never presents a frame).
SCREENSHOT_TIMEOUT_S = 120.0
# A viewer that answers but still has no recording this long after it started has found
# nothing it can load in the file (the header was right, the rest is not).
LOAD_TIMEOUT_S = 30.0
# The first bytes of an .rrd file of rerun-sdk 0.41 (its encoder's file header: these four,
# then the writer's version and the encoding options, 12 bytes in all); older releases wrote
# RRF0 and RRF1, which `rerun rrd migrate` converts.
RRD_MAGIC = b"RRF2"
OLD_RRD_MAGICS = (b"RRF0", b"RRF1")
RRD_HEADER_BYTES = 12
# The viewer's servers listen here only: a recording is for this machine's user.
BIND_ADDRESS = "127.0.0.1"
# Waiting for the viewer: how often to ask whether it has loaded, how long between two
# screenshots compared, and when two count as the same picture (the notification toasts
# fade and the data arrive on demand, so a picture is final once it stops changing).
POLL_INTERVAL_S = 0.2
SETTLE_INTERVAL_S = 1.0
SETTLE_PIXEL_DELTA = 8  # per-channel difference below which a pixel is unchanged
SETTLE_CHANGED_FRACTION = 0.002  # at most this share of pixels may differ
# A window size the viewer takes: WIDTHxHEIGHT in pixels (the report section checks it too).
WINDOW_SIZE_PATTERN = re.compile(r"^[1-9][0-9]{1,4}x[1-9][0-9]{1,4}$")


def rerun_executable() -> str:
    """The ``rerun`` CLI of the environment herdflow runs in.

    The binary inside the ``rerun_cli`` package comes first: the ``rerun`` script beside the
    interpreter is a Python wrapper that starts it as a child, one more process to stop.
    """
    spec = find_spec("rerun_cli")
    if spec is not None and spec.origin is not None:
        binary = Path(spec.origin).with_name("rerun")
        if binary.is_file() and os.access(binary, os.X_OK):
            return str(binary)
    beside = Path(sys.executable).with_name("rerun")
    if beside.exists():
        return str(beside)
    found = shutil.which("rerun")
    if found is None:
        raise HerdflowError("rerun: the Rerun viewer executable is not installed (pip install rerun-sdk)")
    return found


def check_recording(path: Path) -> None:
    """Refuse ``path`` unless it is a file that starts like a Rerun recording.

    Only the header is read, so this takes no time whatever the file's size; a file with
    the right header and broken contents is left to the viewer (and the screenshot's
    timeouts).

    :param path: the ``.rrd`` to open
    :raises HerdflowError: one line naming the file, when it is missing, a folder,
        unreadable, not a recording, one of an older format, or a header with nothing after it
    """
    path = Path(path)
    if path.is_dir():
        raise HerdflowError(f"{path}: is a folder, not a recording (.rrd file)")
    if not path.is_file():
        raise HerdflowError(f"{path}: no such recording")
    try:
        with path.open("rb") as stream:
            head = stream.read(RRD_HEADER_BYTES + 1)
    except OSError as exc:
        raise HerdflowError(f"{path}: cannot read: {exc.strerror or exc}") from None
    magic = head[:4]
    if magic in OLD_RRD_MAGICS:
        raise HerdflowError(
            f"{path}: a recording of an older Rerun format ({magic.decode()}); `rerun rrd migrate` converts it"
        )
    if magic != RRD_MAGIC or len(head) < RRD_HEADER_BYTES:
        what = "an empty file" if not head else "it does not start with the .rrd header"
        raise HerdflowError(f"{path}: not a Rerun recording ({what})")
    if len(head) == RRD_HEADER_BYTES:
        raise HerdflowError(f"{path}: a Rerun recording with nothing in it (only the header)")


def viewer_command(
    rerun: str, recording: Path, *, headless: bool = False, port: int | None = None, window_size: str | None = None
) -> list[str]:
    """The command line of a viewer of ``recording``, its servers bound to :data:`BIND_ADDRESS`.

    :param rerun: the ``rerun`` executable
    :param recording: the ``.rrd`` to show
    :param headless: no window, software Vulkan (for :func:`screenshot`)
    :param port: the viewer server's port (rerun's default, 9876, when None)
    :param window_size: ``WIDTHxHEIGHT`` in logical points, or None for rerun's default
    """
    command = [rerun, str(Path(recording).resolve()), "--bind", BIND_ADDRESS]
    if port is not None:
        command += ["--port", str(port)]
    if headless:
        command += ["--headless", "--renderer", "vulkan"]
    if window_size is not None:
        command += ["--window-size", window_size]
    if headless:
        command.append("--hide-welcome-screen")
    return command


def spawn_viewer(command: list[str], **popen: object) -> subprocess.Popen:
    """Start ``command`` in a session (and process group) of its own, so that
    :func:`stop_viewer` can stop it with everything it started.

    :param command: the viewer's command line (:func:`viewer_command`)
    :param popen: further :class:`subprocess.Popen` arguments (env, stdout, ...)
    :raises HerdflowError: when the executable cannot be started
    """
    try:
        return subprocess.Popen(command, start_new_session=True, **popen)  # type: ignore[arg-type]
    except OSError as exc:
        raise HerdflowError(f"{command[0]}: cannot start the Rerun viewer: {exc.strerror or exc}") from None


class _Terminated(BaseException):
    """SIGTERM or SIGHUP arrived while a viewer ran (raised so that the viewer is stopped)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


@contextmanager
def _stopped_on_exit(viewer: subprocess.Popen) -> Iterator[None]:
    """Stop ``viewer`` however the block ends: normally, by an error, by Ctrl-C, or by
    SIGTERM/SIGHUP (which would otherwise end herdflow at once and leave the viewer, in a
    session of its own, running). After a signal, herdflow exits with 128 + its number."""
    handled = (signal.SIGTERM, signal.SIGHUP)
    previous = {}
    if threading.current_thread() is threading.main_thread():

        def terminate(signum: int, _frame: object) -> None:
            raise _Terminated(signum)

        previous = {signum: signal.signal(signum, terminate) for signum in handled}
    try:
        yield
    except _Terminated as exc:
        raise SystemExit(128 + exc.signum) from None
    finally:
        stop_viewer(viewer)
        for signum, handler in previous.items():
            if handler is not None:  # None: a handler not set from Python, left as it is
                signal.signal(signum, handler)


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
    check_recording(recording)
    if not WINDOW_SIZE_PATTERN.match(window_size):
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
        try:
            subprocess.run([rerun, "analytics", "disable"], env=env, capture_output=True, check=False, timeout=30)
        except (OSError, subprocess.TimeoutExpired) as exc:
            raise HerdflowError(f"{rerun}: cannot run the Rerun CLI: {exc}") from None
        port = _free_port()
        log_path = Path(home) / "viewer.log"
        command = viewer_command(rerun, recording, headless=True, port=port, window_size=window_size)
        with log_path.open("w") as log:
            viewer = spawn_viewer(command, env=env, stdout=log, stderr=subprocess.STDOUT)
        with _stopped_on_exit(viewer):
            try:
                png = _capture(viewer, f"rerun+http://{BIND_ADDRESS}:{port}/proxy", deadline, home)
            except HerdflowError as exc:
                detail = _last_error_line(log_path.read_text(errors="replace")) if viewer.poll() is not None else ""
                if "adapter" in detail.lower():
                    detail += " (needs a Vulkan driver; without a GPU: apt-get install mesa-vulkan-drivers)"
                raise HerdflowError(f"{recording}: {exc}" + (f": {detail}" if detail else "")) from None
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(out, "wb") as stream:
        stream.write(png)
    return out


def stop_viewer(viewer: subprocess.Popen, grace_s: float = 5.0) -> None:
    """Stop the viewer's process group: SIGTERM, then SIGKILL for whatever is left after
    ``grace_s`` (a wrapper's child too, when the ``rerun`` script was started).

    :param viewer: a process of :func:`spawn_viewer`
    :param grace_s: how long the group has to exit on SIGTERM
    """
    try:
        os.killpg(viewer.pid, signal.SIGTERM)
    except ProcessLookupError:
        pass
    try:
        viewer.wait(timeout=grace_s)
    except subprocess.TimeoutExpired:
        pass
    try:
        # The group outlives its leader when a child of it ignored SIGTERM.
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
    load_deadline = min(deadline, time.monotonic() + LOAD_TIMEOUT_S)
    while time.monotonic() < load_deadline:
        if viewer.poll() is not None:
            raise HerdflowError(f"the headless viewer exited with status {viewer.returncode}")
        try:
            client = client or ViewerClient.connect(url)
            state = client.get_state()
            if state.recordings and not state.loading:
                break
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
    """Open ``recording`` in the Rerun viewer and return when the viewer is closed.

    :param recording: the ``.rrd`` to show
    :raises HerdflowError: when the file is not a recording (:func:`check_recording`; no
        viewer is started then) or the viewer fails
    """
    check_recording(recording)
    viewer = spawn_viewer(viewer_command(rerun_executable(), recording))
    with _stopped_on_exit(viewer):
        status = viewer.wait()
    if status != 0:
        raise HerdflowError(f"{recording}: the Rerun viewer exited with status {status}")
