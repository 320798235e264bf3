"""Outputs that appear whole or not at all.

Every file and folder that herdflow writes in one go goes through one of three context
managers (logs that grow during a run, such as the learning curve, are appended to instead).
Each hands out a temporary sibling of the output (same folder, so the final rename stays on one
file system and is atomic), and puts it in place only when the ``with`` block finishes.
On any exception — ``KeyboardInterrupt`` included — the temporary is removed and the
exception re-raised, so an older output is left exactly as it was and no partial file is
left behind.

* :func:`atomic_file` opens the temporary file as a stream (``"w"`` or ``"wb"``);
* :func:`atomic_path` yields the temporary's path, for third-party writers that take a
  path (``np.savez``, ``Figure.savefig``, Rerun's ``RecordingStream.save``, SB3's ``save``);
* :func:`atomic_dir` creates a temporary folder and swaps it in for the output folder.

Temporaries are hidden and unique per process and call: ``.NAME.tmp-PID-RANDOM`` for a
folder, ``.STEM.tmp-PID-RANDOM.SUFFIX`` for a file. A file's temporary keeps a suffix
last, because some writers look at it: ``np.savez`` appends ``.npz`` to a name without
it and ``savefig`` picks the image format from it.

The guarantee is against a failing or interrupted process, not against a power cut: the
data are not fsync'ed before the rename.

**A folder is replaced only when herdflow wrote it.** :func:`atomic_dir` leaves a marker
file, :data:`OWNER_MARKER` (a small JSON naming the command that wrote the folder), in every
folder it puts in place, and refuses, with an :class:`~herdflow.errors.OutputError`, to
replace anything else: a file, a link, a folder without the marker or with another
command's, the filesystem root, the user's home, the current folder or any folder holding
it, and a folder holding one of the command's inputs. An empty folder is safe to fill.

**Outputs are checked before the work.** :func:`check_writable` (one file),
:func:`check_output_dir` (one folder replaced as a whole) and :func:`check_folder_writable`
(one folder written into) raise the same error for an output that cannot be put
in place — its nearest existing ancestor a file, or a folder nothing can be created in —
so a command calls them before any rollout or training starts.
"""

from __future__ import annotations

import errno
import json
import os
import secrets
import shutil
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

from herdflow.errors import OutputError

# Random hex digits in a temporary's name: with the process id they keep two writers of
# the same output (threads, or a leftover of a killed run) from ever sharing a name.
_TOKEN_BYTES = 4

# The file inside every folder atomic_dir puts in place: it marks the folder as herdflow's
# to replace. Hidden, so listings and globs of the outputs (``*.yaml``, ``*/cells/*.json``)
# never see it.
OWNER_MARKER = ".herdflow-output"
# The marker's key naming the command that wrote the folder.
_WRITTEN_BY = "written_by"
# What a folder's writer is called when the caller does not say (library use).
DEFAULT_WRITER = "herdflow"


def _sibling(path: Path, kind: str, suffix: str = "") -> Path:
    """A hidden name next to ``path``, unique to this process and call: ``.STEM.KIND-PID-RANDOM[SUFFIX]``.

    :param path: the output the name stands beside
    :param kind: ``tmp`` for a temporary being written, ``old`` for an output moved aside
    :param suffix: appended last (with its dot); the stem then drops ``path``'s own suffix
    """
    stem = path.stem if suffix else path.name
    return path.with_name(f".{stem}.{kind}-{os.getpid()}-{secrets.token_hex(_TOKEN_BYTES)}{suffix}")


def _remove(path: Path) -> None:
    """Delete ``path`` whatever it is (file, link or folder); a missing path is fine."""
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


@contextmanager
def atomic_path(path: str | os.PathLike[str], suffix: str | None = None) -> Iterator[Path]:
    """Yield the path of a temporary file to write ``path`` through; rename it into place.

    The temporary does not exist yet: the block's writer creates it. When the block
    finishes, the temporary replaces ``path`` (``os.replace``); when it raises, whatever
    the writer left there is removed and ``path`` is untouched. The parent folder must
    exist.

    :param path: the output file
    :param suffix: the temporary's last suffix, dot included (default: ``path``'s own).
        Give it where the writer depends on it whatever the output is called, e.g.
        ``".npz"`` for ``np.savez`` (which would otherwise append one) or ``".png"`` for
        ``savefig`` without a ``format``.
    :raises FileNotFoundError: when the block wrote nothing at the temporary path
    """
    path = Path(path)
    tmp = _sibling(path, "tmp", path.suffix if suffix is None else suffix)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        _remove(tmp)
        raise


@contextmanager
def atomic_file(
    path: str | os.PathLike[str], mode: str = "w", *, encoding: str = "utf-8", newline: str | None = None
) -> Iterator[IO[Any]]:
    """Open a temporary file to write ``path`` through; close it and rename it into place.

    :param path: the output file (its parent folder must exist)
    :param mode: ``"w"`` for text, ``"wb"`` for bytes
    :param encoding: the text encoding (text mode only)
    :param newline: as for :func:`open` (text mode only); ``""`` for the ``csv`` module
    :raises ValueError: on another mode
    """
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_file writes with mode 'w' or 'wb', not {mode!r}")
    with atomic_path(path) as tmp:
        # "x": the temporary is created here and nowhere else, so a clash would be an error.
        if mode == "w":
            stream: IO[Any] = open(tmp, "x", encoding=encoding, newline=newline)
        else:
            stream = open(tmp, "xb")
        with stream:
            yield stream


@contextmanager
def atomic_dir(path: str | os.PathLike[str], *, writer: str = DEFAULT_WRITER, option: str = "--out") -> Iterator[Path]:
    """Create a temporary folder to build the folder ``path`` in; swap it into place.

    ``path`` is checked first with :func:`check_output_dir`: it must be absent, an empty
    folder, or a folder ``writer`` wrote before. The temporary is created empty, with
    ordinary permissions (those of ``mkdir``). When the block finishes, the marker
    :data:`OWNER_MARKER` is written into it, an older ``path`` is moved aside, the
    temporary renamed to ``path``, and only then the older one deleted; if the rename
    fails the older one is put back. When the block raises, the temporary is removed and
    ``path`` is untouched. The parent folder must exist.

    :param path: the output folder
    :param writer: the command writing it (recorded in the marker; a folder another
        command wrote is refused), e.g. ``"herdflow scenarios generate"``
    :param option: what names ``path`` in an error (an option, a params key)
    :raises OutputError: when ``path`` may not be replaced or nothing can be written beside it
    """
    path = Path(path)
    check_output_dir(path, option, writer)
    tmp = _sibling(path, "tmp")
    tmp.mkdir()
    try:
        yield tmp
        (tmp / OWNER_MARKER).write_text(json.dumps({_WRITTEN_BY: writer}) + "\n", encoding="utf-8")
        # The block may have run for minutes: the folder must still be ours to replace.
        _check_owned(path, option, writer)
        _swap_in(tmp, path)
    except BaseException:
        _remove(tmp)
        raise


def check_output_dir(
    path: str | os.PathLike[str],
    option: str,
    writer: str = DEFAULT_WRITER,
    inputs: Iterable[str | os.PathLike[str] | None] = (),
) -> None:
    """Refuse, before any work, a folder that :func:`atomic_dir` may not or cannot replace.

    Allowed: a path that does not exist (its missing parents are created at write time), an
    empty folder, or a folder whose :data:`OWNER_MARKER` names ``writer``. Refused: the
    filesystem root, the user's home or a folder holding it, the current folder or a folder
    holding it, a folder holding one of ``inputs``, a link, a file, a folder without the
    marker (an output of a herdflow older than the marker has none: remove it) or with
    another command's; and a path beside which nothing can be created.

    :param path: the output folder, as the user gave it
    :param option: what names it in the error, e.g. ``"--out"``
    :param writer: the command that will write it (see :func:`atomic_dir`)
    :param inputs: files or folders the command reads (None entries are skipped): the output
        must not hold them, since replacing it would delete them
    :raises OutputError: naming ``path`` and ``option``, saying what to do
    """
    path = Path(path)
    with output_errors(path, option):  # a name too long, a loop of links: one line too
        _refuse_protected(path, option, inputs)
        _check_owned(path, option, writer)
        _check_creatable(path, option)


def check_writable(path: str | os.PathLike[str], option: str) -> None:
    """Refuse, before any work, a file output that cannot be written.

    The path must not be a folder, and its nearest existing ancestor must be a folder
    in which a file can be created (checked by creating and removing a probe; missing
    folders in between are created at write time).

    :param path: the output file, as the user gave it
    :param option: what names it in the error, e.g. ``"--json"``
    :raises OutputError: naming ``path`` and ``option``
    """
    path = Path(path)
    with output_errors(path, option):
        if path.is_dir():
            raise OutputError(str(path), option, "is a folder; give the name of a file to write")
        _check_creatable(path, option)


def check_folder_writable(path: str | os.PathLike[str], option: str) -> None:
    """Refuse, before any work, a folder that files are written into (not replaced as a
    whole, e.g. a training run's folder) when it cannot take them.

    The path must be absent or a folder (not a file, nor a link to one); files must be
    creatable in it, or, when it is absent, in its nearest existing ancestor (checked by
    creating and removing a probe; missing folders are created at write time). Whether
    the folder's contents may be reused is the caller's business.

    :param path: the output folder, as the user gave it
    :param option: what names it in the error, e.g. ``"--out"``
    :raises OutputError: naming ``path`` and ``option``
    """
    path = Path(path)
    with output_errors(path, option):
        if path.is_dir():
            _probe(path / f".herdflow-probe-{os.getpid()}-{secrets.token_hex(_TOKEN_BYTES)}", path, option)
        elif path.exists() or path.is_symlink():
            raise OutputError(str(path), option, f"is a file, not a folder: remove it, or give another {option}")
        else:
            _check_creatable(path, option)


@contextmanager
def output_errors(path: str | os.PathLike[str], option: str) -> Iterator[None]:
    """Turn an operating-system failure of the block (disk full, permissions) into an
    :class:`OutputError` naming the output: the one-line error instead of a traceback.

    :param path: the output the block writes
    :param option: what names it in the error
    """
    try:
        yield
    except OSError as exc:
        raise OutputError(str(path), option, f"cannot write it: {exc.strerror or exc}") from exc


def write_json(path: str | os.PathLike[str], data: Any, option: str) -> None:
    """Write ``data`` as indented JSON to ``path`` (atomically, parents created); an
    operating-system failure is one line naming ``path`` and ``option``."""
    path = Path(path)
    with output_errors(path, option):
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_file(path, "w", encoding="utf-8") as stream:
            stream.write(json.dumps(data, indent=2) + "\n")


def _refuse_protected(path: Path, option: str, inputs: Iterable[str | os.PathLike[str] | None]) -> None:
    """Refuse a folder whose replacement would delete what is not an output of this command."""
    where = path.resolve()
    if where == Path(where.anchor):
        raise OutputError(str(path), option, "is the filesystem root; give a folder of its own for the output")
    for name, folder in (("your home folder", _home()), ("the current folder", _cwd())):
        if folder is not None and folder.is_relative_to(where):
            raise OutputError(str(path), option, f"holds {name} {folder}; give a folder of its own for the output")
    for given in inputs:
        if given is None:
            continue
        read = Path(given).resolve()
        if read == where:
            raise OutputError(str(path), option, f"is an input of this command; give another {option}")
        if read.is_relative_to(where):
            raise OutputError(
                str(path), option, f"holds the input {given}, which replacing it would delete; give another {option}"
            )


def _home() -> Path | None:
    """The user's home folder, resolved; None when the system knows of none."""
    try:
        return Path.home().resolve()
    except (RuntimeError, KeyError, OSError):
        return None


def _cwd() -> Path | None:
    """The current folder, resolved; None when it was deleted under the process."""
    try:
        return Path.cwd().resolve()
    except OSError:
        return None


def _check_owned(path: Path, option: str, writer: str) -> None:
    """Refuse an existing ``path`` that is not an empty folder nor one ``writer`` wrote."""
    what_to_do = f"remove it, or give another {option}"
    if path.is_symlink():
        raise OutputError(str(path), option, f"is a link, and herdflow replaces only folders it wrote: {what_to_do}")
    if not path.exists():
        return
    if not path.is_dir():
        raise OutputError(str(path), option, f"is a file, and herdflow replaces only folders it wrote: {what_to_do}")
    try:
        empty = not any(path.iterdir())
    except OSError as exc:
        raise OutputError(str(path), option, f"cannot be read ({exc.strerror}): {what_to_do}") from None
    if empty:
        return  # an empty folder holds nothing to lose
    marker = path / OWNER_MARKER
    if not marker.is_file() or marker.is_symlink():
        raise OutputError(
            str(path),
            option,
            f"is a folder herdflow did not write (no {OWNER_MARKER} in it; outputs of older herdflow "
            f"versions have none either), and replacing it would delete what is in it: {what_to_do}",
        )
    try:
        owner = json.loads(marker.read_text(encoding="utf-8")).get(_WRITTEN_BY)
    except (OSError, UnicodeDecodeError, ValueError, AttributeError):
        owner = None
    if not isinstance(owner, str):
        raise OutputError(str(path), option, f"its {OWNER_MARKER} is not one herdflow wrote: {what_to_do}")
    if owner != writer:
        raise OutputError(
            str(path), option, f"is the output of `{owner}`, not of `{writer}`: give another {option}, or remove it"
        )


def _check_creatable(path: Path, option: str) -> None:
    """Refuse ``path`` when nothing can be created in its nearest existing ancestor folder."""
    # The given form where it is plain, so the message names what the user typed; a name
    # ending in ".." (or empty) has no lexical parent: take the absolute one.
    plain = Path(os.path.abspath(path)) if path.name in ("", "..") else path
    ancestor = plain.parent
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise OutputError(str(path), option, f"{ancestor} is a file, not a folder: give another {option}")
    # Named as the writers' temporaries are (the longest name they create), so a name too
    # long for them fails here too.
    _probe(_sibling(ancestor / plain.name, "probe"), path, option)


def _probe(probe: Path, path: Path, option: str) -> None:
    """Refuse ``path`` when the folder ``probe`` cannot be created (then remove it)."""
    # os.access is no answer for root, nor for read-only or virtual file systems (/proc):
    # create and remove a probe instead.
    try:
        probe.mkdir()
    except OSError as exc:
        if exc.errno == errno.ENAMETOOLONG:
            raise OutputError(str(path), option, f"its name is too long: give another {option}") from None
        raise OutputError(
            str(path), option, f"nothing can be created in {probe.parent} ({exc.strerror}): give another {option}"
        ) from None
    probe.rmdir()


def _swap_in(staged: Path, destination: Path) -> None:
    """Put the folder ``staged`` at ``destination`` (same parent), replacing what was there.

    A folder cannot be renamed over a non-empty one, so the old output is renamed aside
    first; it is deleted only once the new one is in place.

    :param staged: the finished folder
    :param destination: where it goes
    """
    old = None
    if destination.exists() or destination.is_symlink():
        old = _sibling(destination, "old")
        os.replace(destination, old)
    try:
        os.replace(staged, destination)
    except BaseException:
        if old is not None:
            os.replace(old, destination)  # put the previous output back
        raise
    if old is not None:
        _remove(old)
