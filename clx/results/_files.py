"""A results folder's files, written and read as someone else's data: atomic writes that never
follow a link and say a full disk in one line, and JSON records read with bounds."""

from __future__ import annotations

import contextlib
import errno
import json
import os
import pathlib
import shutil
import stat

from .._errors import FolderError

TMP_MARK = ".tmp-"


def _tmp(path: pathlib.Path) -> pathlib.Path:
    return path.with_name(f".{path.name}{TMP_MARK}{os.getpid()}")


def atomic_write(path: pathlib.Path, writer) -> None:
    """``writer(tmp_path)`` writes the file, which then replaces ``path`` in one step. The
    temporary file is created afresh (``O_EXCL | O_NOFOLLOW``: never through a link left at its
    name), and removed if the writing fails; a full disk is a ``FolderError`` naming the folder
    and its free space."""
    tmp = _tmp(path)
    try:
        tmp.unlink(missing_ok=True)  # a stale one, or a planted link: unlink removes the link itself
        os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644))
        writer(tmp)
        os.replace(tmp, path)
    except BaseException as err:
        with contextlib.suppress(OSError):
            tmp.unlink()
        if isinstance(err, OSError) and err.errno in (errno.ENOSPC, errno.EDQUOT):
            raise disk_full(path.parent) from None
        raise


def disk_full(folder: pathlib.Path) -> FolderError:
    """The refusal of a write that found the disk full (the finished chunks are kept)."""
    try:
        free = f"{shutil.disk_usage(folder).free / 1e6:.1f} MB free"
    except OSError:
        free = "free space unknown"
    return FolderError([("--out", f"the disk of {folder} is full ({free}); free some space and rerun the same "
                                  "command: finished chunks are kept and only the missing ones are computed")])


def atomic_write_bytes(path: pathlib.Path, data: bytes) -> None:
    def write(tmp):
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())

    atomic_write(path, write)


def atomic_write_text(path: pathlib.Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


MAX_RECORD_BYTES = 64 * 2**20


def read_record(path, what: str | None = None) -> dict:
    """The JSON object in the folder file ``path`` (plan.json, manifest.json, a chunk's index), read
    as data: a regular file (not a link) of at most ``MAX_RECORD_BYTES`` holding a JSON object.
    Raises ``FolderError`` naming the file and the problem."""
    path = pathlib.Path(path)
    what = what or path.name

    def refuse(why):
        raise FolderError([("", f"{path.parent}: {what} {why}")])

    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    except OSError as err:
        refuse("is a symbolic link" if err.errno == errno.ELOOP else f"cannot be read ({err.strerror or err})")
    with os.fdopen(fd, "rb") as f:
        if not stat.S_ISREG(os.fstat(f.fileno()).st_mode):
            refuse("is not a regular file")
        data = f.read(MAX_RECORD_BYTES + 1)
    if len(data) > MAX_RECORD_BYTES:
        refuse(f"is larger than {MAX_RECORD_BYTES} bytes")
    try:
        record = json.loads(data)
    except (ValueError, RecursionError) as err:
        refuse(f"is not JSON ({type(err).__name__})")
    if not isinstance(record, dict):
        refuse(f"holds a JSON {type(record).__name__}, not an object")
    return record


@contextlib.contextmanager
def reading(folder, name: str):
    """A recorded file of ``folder`` that its reader cannot read (a pickle for a parquet, a corrupt
    netCDF, an object array) is a ``FolderError`` naming the folder and the file."""
    try:
        yield
    except FolderError:
        raise
    except (OSError, ValueError, KeyError, TypeError, IndexError) as err:
        text = str(err).splitlines()[0][:200] if str(err) else ""
        raise FolderError([("", f"{folder}: {name} cannot be read ({type(err).__name__}: {text}); it is not what "
                                "clx wrote")]) from None
