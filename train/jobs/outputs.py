"""Output paths checked before any work starts, and output directories owned and locked by one
command at a time.

A command that ran for minutes must not lose its result to a path it could never have written,
so :func:`check_output_file` and :class:`OutputDir` refuse, before anything runs, an output
directory that is a file, unwritable, or holds another command's output (each directory records
its command in :data:`MARKER`), and a file output that is a directory or in an unwritable place.
While a command writes a directory it holds its lock (``filelock``): a second command on the same
directory is refused at once instead of redoing the same work beside it.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

from filelock import FileLock, Timeout

from merge_env.files import MiB, read_regular_file
from train.jobs.files import write_json

MARKER = ".merge-ramp.json"
LOCK = ".merge-ramp.lock"
# Outputs written before directories carried a marker, recognised by their files.
_LEGACY = {"manifest.json": "generate", "chunks": "benchmark"}


class OutputError(ValueError):
    """An output path cannot be used; the message names it and says why."""


def check_output_file(path: str | os.PathLike, what: str = "--out", figure: bool = False) -> Path:
    """Check that a file can be written at ``path`` (its folder is made if missing), and with
    ``figure`` that matplotlib can write the format its suffix names (PNG if it has none)."""
    path = Path(path)
    if figure and path.suffix:
        from matplotlib.figure import Figure

        formats = Figure().canvas.get_supported_filetypes()
        if path.suffix.lstrip(".").lower() not in formats:
            raise OutputError(
                f"{what} {path}: no figure format {path.suffix!r}; use one of {', '.join(sorted(formats))}"
            )
    if path.is_dir():
        raise OutputError(f"{what} {path} is a directory; give a file path")
    if path.exists() and not os.access(path, os.W_OK):
        raise OutputError(f"{what} {path} is not writable")
    _check_creatable(path.parent, what, path)
    return path


def _check_creatable(folder: Path, what: str, target: Path) -> None:
    existing = folder
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise OutputError(f"{what} {target}: {existing} is a file, not a directory")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise OutputError(f"{what} {target}: {existing} is not writable")
    try:  # access() says yes to root everywhere, and to read-only or virtual file systems
        with tempfile.TemporaryFile(dir=existing):
            pass
    except OSError as err:
        raise OutputError(f"{what} {target}: cannot write in {existing} ({err.strerror})") from None


class OutputDir:
    """The output directory of one command, checked on construction and locked in a ``with`` block.

    Args:
        path: the directory (made if missing).
        command: the ``merge-ramp`` sub-command that owns it, recorded in :data:`MARKER`.
        what: the option's name, for messages.

    Raises:
        OutputError: ``path`` is a file, cannot be written, or holds another command's output;
            or (on entering) another command holds its lock.
    """

    def __init__(self, path: str | os.PathLike, command: str, what: str = "--out"):
        self.path, self.command, self.what = Path(path), command, what
        self._check()
        self._lock: FileLock | None = None

    def _check(self) -> None:
        p = self.path
        if p.exists() and not p.is_dir():
            raise OutputError(f"{self.what} {p} is an existing file; give a directory")
        if not p.exists():
            _check_creatable(p.parent, self.what, p)
            return
        if not os.access(p, os.W_OK | os.X_OK):
            raise OutputError(f"{self.what} {p} is not writable")
        owner = owner_of(p)
        if owner is not None and owner != self.command:
            raise OutputError(f"{self.what} {p} holds the output of `merge-ramp {owner}`; choose another directory")

    def __enter__(self) -> Path:
        self.path.mkdir(parents=True, exist_ok=True)
        self._lock = FileLock(str(self.path / LOCK))
        try:
            self._lock.acquire(timeout=0)
        except Timeout:
            raise OutputError(
                f"{self.what} {self.path} is in use by another merge-ramp command; "
                "wait for it to finish or choose another directory"
            ) from None
        marker = self.path / MARKER
        if not marker.exists():
            write_json(marker, {"command": self.command})
        return self.path

    def __exit__(self, *exc) -> None:
        if self._lock is not None:
            self._lock.release()


def owner_of(directory: Path) -> str | None:
    """The command whose output ``directory`` holds (``None`` if none is recognised)."""
    marker = directory / MARKER
    if marker.is_file():
        try:
            return str(json.loads(read_regular_file(marker, MiB))["command"])
        except (OSError, ValueError, KeyError, TypeError, RecursionError):
            raise OutputError(f"{marker}: unreadable output marker; remove it if the directory is yours") from None
    for name, command in _LEGACY.items():
        if (directory / name).exists():
            return command
    return None
