"""Reading the project's files within fixed bounds: regular files only, sizes checked before reading.

Every loader (policies, AIS checkpoints, datasets, replay logs) reads through these, so that a file
replaced by a link to ``/dev/zero``, a FIFO, or a small archive that inflates to gigabytes ends in
one error naming the file, without a hang and without allocating more than the limit. The standard
library's ``zipfile`` and numpy's ``.npy`` header reader do the parsing; what is written here is
only the checks they leave to the caller (the entries' declared sizes against the bytes present).
"""

from __future__ import annotations

import io
import math
import os
import stat
import zipfile
from pathlib import Path

import numpy as np

MiB = 2**20


def read_regular_file(path: str | os.PathLike, max_bytes: int, error: type[Exception] = ValueError) -> bytes:
    """The bytes of the regular file at ``path``, refused past ``max_bytes``.

    A missing file raises ``FileNotFoundError`` (callers say what was expected there); a device,
    FIFO, socket or directory, or a file over ``max_bytes``, raises ``error`` naming the file.
    ``O_NONBLOCK`` keeps the open of a FIFO from waiting for a writer.
    """
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise
    except OSError as err:
        raise error(f"{path}: cannot read it ({err.strerror})") from None
    with os.fdopen(fd, "rb") as file:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise error(f"{path}: not a regular file (a device, FIFO or directory); refusing to read it")
        if info.st_size > max_bytes:
            raise error(f"{path}: {info.st_size} bytes, over the {max_bytes} such a file may have")
        data = file.read(max_bytes + 1)
    if len(data) > max_bytes:  # it grew while being read
        raise error(f"{path}: over the {max_bytes} bytes such a file may have")
    return data


def check_regular_file(path: str | os.PathLike, error: type[Exception] = ValueError) -> int:
    """The size of the regular file at ``path``, for readers that stream it (no size limit)."""
    try:
        info = os.stat(path)
    except FileNotFoundError:
        raise error(f"{path}: no such file") from None
    except OSError as err:
        raise error(f"{path}: cannot read it ({err.strerror})") from None
    if not stat.S_ISREG(info.st_mode):
        raise error(f"{path}: not a regular file (a device, FIFO or directory); refusing to read it")
    return info.st_size


def stored_zip(data: bytes, name: str | Path, max_bytes: int, error: type[Exception] = ValueError) -> zipfile.ZipFile:
    """``data`` opened as a zip archive whose entries are all stored (not compressed) and fit in it.

    The project writes its archives uncompressed, so an entry that is compressed, or declares more
    bytes than the archive holds, can only be damage or an attempt to inflate past ``max_bytes``.
    """
    try:
        archive = zipfile.ZipFile(io.BytesIO(data))
        entries = archive.infolist()
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as err:
        raise error(f"{name}: unreadable, not a zip archive ({err})") from None
    for info in entries:
        if info.compress_type != zipfile.ZIP_STORED:
            raise error(f"{name}: entry {info.filename!r} is compressed; this project's files are stored uncompressed")
        if info.file_size != info.compress_size or info.file_size > len(data):
            raise error(f"{name}: entry {info.filename!r} declares {info.file_size} bytes, more than the file holds")
    if sum(info.file_size for info in entries) > max_bytes:
        raise error(f"{name}: its entries hold over the {max_bytes} bytes such a file may have")
    return archive


def npz_arrays(data: bytes, name: str | Path, max_bytes: int, error: type[Exception] = ValueError) -> dict:
    """The arrays of an uncompressed ``.npz`` in ``data``, each header's shape checked against its bytes.

    numpy allocates the shape a header declares before it reads; a header that declares more
    elements than its entry holds is refused here, before any allocation.
    """
    archive = stored_zip(data, name, max_bytes, error)
    arrays = {}
    for info in archive.infolist():
        key = info.filename.removesuffix(".npy")
        try:
            with archive.open(info) as member:
                major, _ = np.lib.format.read_magic(member)
                header = np.lib.format.read_array_header_2_0 if major >= 2 else np.lib.format.read_array_header_1_0
                shape, _, dtype = header(member)
                if dtype.hasobject:
                    raise ValueError("an object array")
                declared = math.prod(shape) * dtype.itemsize
                if member.tell() + declared != info.file_size:
                    raise ValueError(f"its header declares {shape} of {dtype}, not what the entry holds")
                member.seek(0)
                arrays[key] = np.lib.format.read_array(member, allow_pickle=False)
        except (ValueError, OSError, EOFError, zipfile.BadZipFile) as err:
            raise error(f"{name}: array {key!r} is unreadable ({err})") from None
    return arrays
