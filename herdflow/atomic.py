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
"""

from __future__ import annotations

import os
import secrets
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

# Random hex digits in a temporary's name: with the process id they keep two writers of
# the same output (threads, or a leftover of a killed run) from ever sharing a name.
_TOKEN_BYTES = 4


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
def atomic_dir(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Create a temporary folder to build the folder ``path`` in; swap it into place.

    The temporary is created empty, with ordinary permissions (those of ``mkdir``). When
    the block finishes, an older ``path`` (folder, file or link) is moved aside, the
    temporary renamed to ``path``, and only then the older one deleted; if the rename
    fails the older one is put back. When the block raises, the temporary is removed and
    ``path`` is untouched. The parent folder must exist.

    :param path: the output folder
    """
    path = Path(path)
    tmp = _sibling(path, "tmp")
    tmp.mkdir()
    try:
        yield tmp
        _swap_in(tmp, path)
    except BaseException:
        _remove(tmp)
        raise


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
