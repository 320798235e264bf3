"""A training run's folder holds one run; SIGINT and SIGTERM stop a run cleanly.

Every run gets a **run id** when it starts (a digest of what it computes, :func:`run_id_for`,
so that the same run writes the same bytes), written in ``OUT/run.json`` before anything
else of the run, in its checkpoints' names (``checkpoints/herd_dqn_<run id>_<steps>_steps.zip``)
and inside every checkpoint (the model attribute :data:`RUN_ID_ATTRIBUTE`, which SB3 saves
in the zip's JSON ``data``), so a folder says whose files it holds even after the run was
killed, and a checkpoint renamed or copied from another run is still told apart.
:func:`plan_run` decides, before any environment or model is built and before anything is
written, what a ``train`` into a folder may do:

* a fresh run needs a folder that does not exist, is empty, or holds no run's results
  (``run.json`` alone is no result: it is what is left once DVC has removed the stage's
  outputs). ``overwrite`` first removes the files a run writes there, and only those;
* ``resume`` needs the folder's ``run.json`` and a checkpoint of that run id, by name and
  inside: the checkpoints of any other run are refused, not continued.

This module imports neither torch nor stable-baselines3: the CLI checks a run folder
without them.
"""

from __future__ import annotations

import hashlib
import json
import re
import secrets
import shutil
import signal
import threading
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from herdflow.atomic import atomic_file, check_folder_writable
from herdflow.errors import FieldError

RUN_RECORD = "run.json"
CHECKPOINTS = "checkpoints"
CHECKPOINT_PREFIX = "herd_dqn"
# Bytes of a run id: it names a run (it draws nothing of the computation), and 64 bits
# keep two different runs' ids apart in practice while the checkpoint names stay readable.
RUN_ID_BYTES = 8
# What a run writes in its folder besides run.json. A fresh run refuses a folder that holds
# any of them (a folder only when it is not empty); --overwrite removes exactly these.
RUN_RESULTS = (
    "train.json",
    "model.zip",
    "best_model.zip",
    CHECKPOINTS,
    "logs",
    "monitor.csv",
    "learning_curve.csv",
    "eval",
)
# The model attribute that carries the run id into every checkpoint (SB3 saves a model's
# attributes; a string stays plain JSON in the zip's "data", readable without unpickling).
RUN_ID_ATTRIBUTE = "herdflow_run_id"
# Folders every run creates at its start (DVC expects them even from a run with no agent step).
RUN_FOLDERS = (CHECKPOINTS, "eval")
# herd_dqn_<run id>_<steps>_steps.zip; herdflow before run ids wrote herd_dqn_<steps>_steps.zip.
_CHECKPOINT_NAME = re.compile(
    rf"^{CHECKPOINT_PREFIX}_(?:(?P<run>[0-9a-f]{{{2 * RUN_ID_BYTES}}})_)?(?P<steps>\d+)_steps\.zip$"
)
# The signals that stop a run with a checkpoint, and the exit status each asks for (128 + N).
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def new_run_id() -> str:
    """A random run id: ``2 * RUN_ID_BYTES`` hex digits from the operating system's randomness."""
    return secrets.token_hex(RUN_ID_BYTES)


def run_id_for(recipe: Any) -> str:
    """The run id of a fresh run of ``recipe``: ``2 * RUN_ID_BYTES`` hex digits of the SHA-256
    of its JSON (keys sorted). The same recipe (params, seed, steps, model) gets the same id,
    so a re-run writes the same ``run.json``, checkpoint names and checkpoints; another
    recipe gets another id, so its checkpoints are still told apart.

    :param recipe: what the run computes, JSON-serialisable (``str`` of anything else)
    """
    text = json.dumps(recipe, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[: 2 * RUN_ID_BYTES]


def checkpoint_prefix(run_id: str) -> str:
    """The name every checkpoint of run ``run_id`` starts with (SB3's ``name_prefix``)."""
    return f"{CHECKPOINT_PREFIX}_{run_id}"


def checkpoint_name(run_id: str, steps: int) -> str:
    """The file name of run ``run_id``'s checkpoint after ``steps`` agent steps."""
    return f"{checkpoint_prefix(run_id)}_{int(steps)}_steps.zip"


def checkpoints_in(directory: Path) -> list[tuple[str | None, int, Path]]:
    """Every checkpoint in ``directory``: (run id, or None for a name without one; agent steps; path)."""
    if not Path(directory).is_dir():
        return []
    found = []
    for path in Path(directory).glob("*.zip"):
        match = _CHECKPOINT_NAME.match(path.name)
        if match:
            found.append((match.group("run"), int(match.group("steps")), path))
    return found


def last_checkpoint(directory: Path, run_id: str | None = None) -> Path | None:
    """The checkpoint with the most agent steps in ``directory`` (None when there is none).

    :param directory: the run's ``checkpoints`` folder
    :param run_id: only this run's checkpoints (None: every checkpoint herdflow names)
    """
    found = [(steps, path) for run, steps, path in checkpoints_in(directory) if run_id is None or run == run_id]
    return max(found)[1] if found else None


def checkpoint_run_id(path: Path) -> str | None:
    """The run id saved inside the checkpoint ``path`` (None when it has none), read from the
    zip's JSON ``data`` entry alone: nothing in the file is unpickled or run.

    :raises FieldError: for a file that is not an SB3 model zip
    """
    try:
        with zipfile.ZipFile(path) as archive:
            data = json.loads(archive.read("data").decode("utf-8"))
    except (OSError, KeyError, UnicodeDecodeError, zipfile.BadZipFile, json.JSONDecodeError) as exc:
        raise FieldError(str(path), "--resume", f"not a checkpoint herdflow wrote (an SB3 model zip): {exc}") from exc
    run_id = data.get(RUN_ID_ATTRIBUTE) if isinstance(data, dict) else None
    return run_id if isinstance(run_id, str) else None


@dataclass(frozen=True)
class RunRecord:
    """``OUT/run.json``: which run a folder holds (no start time: the same run writes the
    same record; herdflow before this wrote a ``started_at``, which reading ignores).

    :param run_id: the run's id (:func:`run_id_for`)
    """

    run_id: str

    @classmethod
    def new(cls, run_id: str | None = None) -> RunRecord:
        """The record of a run starting now.

        :param run_id: its id (None: a random one, :func:`new_run_id`)
        """
        return cls(run_id if run_id is not None else new_run_id())


def read_run_record(out: Path) -> RunRecord | None:
    """``out/run.json`` (None when there is none).

    :raises FieldError: for a file that is not a run record
    """
    path = Path(out) / RUN_RECORD
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise FieldError(str(path), "run_id", f"cannot read the run record: {exc}") from exc
    run_id = data.get("run_id") if isinstance(data, dict) else None
    if not isinstance(run_id, str) or not re.fullmatch(rf"[0-9a-f]{{{2 * RUN_ID_BYTES}}}", run_id):
        raise FieldError(str(path), "run_id", f"expected {2 * RUN_ID_BYTES} hex digits, got {run_id!r}")
    return RunRecord(run_id)


def write_run_record(out: Path, record: RunRecord) -> None:
    """Write ``out/run.json`` whole (the folder must exist)."""
    with atomic_file(Path(out) / RUN_RECORD, "w") as stream:
        stream.write(json.dumps(asdict(record), indent=2) + "\n")


def run_results(out: Path) -> list[str]:
    """The names of :data:`RUN_RESULTS` that ``out`` holds (an empty folder does not count)."""
    held = []
    for name in RUN_RESULTS:
        path = Path(out) / name
        if path.is_dir() and not path.is_symlink():
            if any(path.iterdir()):
                held.append(name)
        elif path.exists() or path.is_symlink():
            held.append(name)
    return held


@dataclass(frozen=True)
class RunPlan:
    """What :func:`plan_run` found a run may do in its folder; :func:`begin_run` does it.

    :param out: the run folder, as the user named it
    :param record: the run's record (a resumed run's own, or a fresh one's new one)
    :param start: the checkpoint a resumed run continues from (None for a fresh run)
    :param remove: what ``overwrite`` removes before the fresh run starts
    """

    out: Path
    record: RunRecord
    start: Path | None = None
    remove: tuple[str, ...] = field(default_factory=tuple)

    @property
    def resumed(self) -> bool:
        """Whether the run continues one of its checkpoints."""
        return self.start is not None


def plan_run(out: Path, *, resume: bool = False, overwrite: bool = False, run_id: str | None = None) -> RunPlan:
    """Check the run folder ``out`` for a fresh or a resumed run; read only, write nothing.

    :param out: the run folder (``--out``)
    :param resume: continue the folder's own run from its last checkpoint
    :param overwrite: a fresh run may first remove the results of the run the folder holds
    :param run_id: a fresh run's id (:func:`run_id_for`; None: a random one)
    :raises FieldError: one line naming the folder and what to do
    """
    out = Path(out)
    if resume and overwrite:
        raise FieldError(str(out), "--overwrite", "starts a fresh run; --resume continues one: give one of them")
    check_folder_writable(out, "--out")  # a folder files can be made in: before reading it
    if resume:
        record = read_run_record(out)
        if record is None:
            raise FieldError(
                str(out),
                "--resume",
                f"no {RUN_RECORD}: not the folder of a herdflow training run (or of one written before runs "
                "had ids), so there is no run of its own to continue; start a fresh run without --resume",
            )
        start = last_checkpoint(out / CHECKPOINTS, record.run_id)
        if start is None:
            others = sorted({run or "none" for run, _, _ in checkpoints_in(out / CHECKPOINTS)})
            whose = (
                f"its checkpoints belong to another run (run id {', '.join(others)}), not to this folder's"
                if others
                else "no checkpoint of"
            )
            raise FieldError(
                str(out / CHECKPOINTS),
                "--resume",
                f"{whose} run {record.run_id} ({out / RUN_RECORD}): nothing to continue; start a fresh run "
                "with --overwrite or another --out",
            )
        saved = checkpoint_run_id(start)
        if saved != record.run_id:
            whose = f"run {saved}" if saved is not None else "no run (it has no run id)"
            raise FieldError(
                str(start),
                "--resume",
                f"a checkpoint of {whose} under the name of this folder's run {record.run_id} "
                f"({out / RUN_RECORD}): a stale or copied file; remove it, or start a fresh run with --overwrite",
            )
        return RunPlan(out, record, start)
    held = run_results(out) if out.is_dir() else []
    if held and not overwrite:
        names = ", ".join(f"{name}/" if (out / name).is_dir() else name for name in held)
        raise FieldError(
            str(out),
            "--out",
            f"holds another training run ({names}): continue it with --resume, remove its files with "
            "--overwrite, or give another --out",
        )
    stale = tuple(held) + ((RUN_RECORD,) if (out / RUN_RECORD).exists() else ())
    return RunPlan(out, RunRecord.new(run_id), None, stale)


def begin_run(plan: RunPlan) -> None:
    """Make the run folder of ``plan``: remove what ``overwrite`` removes, create the folders,
    and write a fresh run's ``run.json``, so an interrupted or killed run is identifiable."""
    for name in plan.remove:
        path = plan.out / name
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        else:
            path.unlink(missing_ok=True)
    plan.out.mkdir(parents=True, exist_ok=True)
    for name in RUN_FOLDERS:
        (plan.out / name).mkdir(exist_ok=True)
    if not plan.resumed:
        write_run_record(plan.out, plan.record)


class StopSignals:
    """SIGINT and SIGTERM as a request to stop: the handler only notes the signal, and the
    training loop (a callback, the pre-training loop) stops at its next check, saves, and
    returns. A second SIGINT while the first is pending raises ``KeyboardInterrupt`` as
    usual, for a user who will not wait for the save.

    Handlers are installed by :meth:`installed` (main thread only: Python delivers signals
    there) and the previous ones restored after it.
    """

    def __init__(self) -> None:
        self.received: int | None = None

    @property
    def requested(self) -> bool:
        """Whether a stop was asked for."""
        return self.received is not None

    @property
    def exit_code(self) -> int:
        """The shell's status for a process ended by the received signal (130 for SIGINT, 143 for SIGTERM)."""
        return 128 + int(self.received) if self.received is not None else 0

    @property
    def name(self) -> str:
        """The received signal's name (``SIGINT``), or an empty string."""
        return signal.Signals(self.received).name if self.received is not None else ""

    def request(self, signum: int = signal.SIGINT) -> None:
        """Ask the run to stop as if ``signum`` had arrived (what the handler does)."""
        if self.received is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt
        if self.received is None:
            self.received = int(signum)

    def _handle(self, signum: int, _frame: Any) -> None:
        self.request(signum)

    @contextmanager
    def installed(self) -> Iterator[StopSignals]:
        """Install the handlers for the ``with`` block, then put the previous ones back."""
        if threading.current_thread() is not threading.main_thread():
            yield self  # signals reach the main thread only: nothing to install here
            return
        previous = {signum: signal.signal(signum, self._handle) for signum in STOP_SIGNALS}
        try:
            yield self
        finally:
            for signum, handler in previous.items():
                signal.signal(signum, handler)
