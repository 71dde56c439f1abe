"""What keeps a results folder to one run at a time and a worker from outliving its run.

``folder_lock``: an ``fcntl.flock`` on ``DIR/.clx-lock``, exclusive for a single-process run,
shared by the processes of a multi-process run (each also holds ``DIR/.clx-lock-p<index>``
exclusively); the lock file holds the holder's pid, host and start time, which a refused run
prints. The kernel drops the lock when the holder dies, however it dies (a stale file is no lock).

``die_with_parent``: the worker asks Linux to SIGKILL it when its parent dies
(``prctl(PR_SET_PDEATHSIG)``, from its first import of clx: ``naming_the_parent``), exits if the
parent died before, and a thread also polls ``getppid`` (other systems), so a SIGTERM/SIGKILL'd
``clx run`` leaves no worker computing, nor one still starting up.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import pathlib
import platform
import stat
import threading
import time

from .._errors import FolderBusy, FolderError
from .._parent import WORKER_PARENT_ENV, die_with_parent_now
from ..results._files import read_record
from ..results._store import LOCK_PREFIX, now

try:
    import fcntl
except ImportError:  # pragma: no cover (not POSIX: no locking)
    fcntl = None


def _holders(out: pathlib.Path) -> str:
    found = []
    for f in sorted(out.glob(LOCK_PREFIX + "*")):
        try:
            info = read_record(f)
        except (OSError, ValueError):  # empty, or not a lock file clx wrote
            continue
        if info:
            found.append(f"pid {info.get('pid')} on {info.get('host')} since {info.get('since')}"
                         + (f" (process {info['process_index']} of {info['process_count']})"
                            if info.get("process_count", 1) > 1 else ""))
    return "; ".join(found) or "a process that wrote no details"


def _lock(path: pathlib.Path, mode: int, out: pathlib.Path) -> int:
    """The open lock file ``path``, locked. It is written in place, so it must be clx's own: not a
    link (``O_NOFOLLOW``), a regular file with no other name (a hard link to a user's file)."""
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC, 0o644)
    except OSError as err:
        why = ("it is a symbolic link (clx writes no file through a link: remove it)" if err.errno == errno.ELOOP
               else err.strerror or str(err))
        raise FolderError([("--out", f"cannot write the lock file {path}: {why}")]) from None
    info = os.fstat(fd)
    if not stat.S_ISREG(info.st_mode) or info.st_nlink != 1:
        os.close(fd)
        raise FolderError([("--out", f"cannot write the lock file {path}: it is not a regular file of its own "
                                     f"({info.st_nlink} names); remove it")])
    try:
        fcntl.flock(fd, mode | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise FolderBusy(f"{out} is in use by another clx run ({_holders(out)}); wait for it to finish or stop "
                         "it (a killed run releases the folder at once), or use another --out") from None
    return fd


def _write_holder(fd: int, process_index: int, process_count: int) -> None:
    info = dict(pid=os.getpid(), host=platform.node(), since=now(), process_index=process_index,
                process_count=process_count)
    os.ftruncate(fd, 0)
    os.pwrite(fd, json.dumps(info).encode(), 0)


@contextlib.contextmanager
def folder_lock(out, process_index: int = 0, process_count: int = 1):
    """Hold the lock of results folder ``out`` (see the module docstring); raises ``FolderBusy``
    naming the holder when another run holds it."""
    out = pathlib.Path(out)
    if fcntl is None:
        yield
        return
    fds = []
    try:
        if process_count == 1:
            fds.append(_lock(out / LOCK_PREFIX, fcntl.LOCK_EX, out))
            _write_holder(fds[-1], process_index, process_count)
        else:
            fds.append(_lock(out / LOCK_PREFIX, fcntl.LOCK_SH, out))
            fds.append(_lock(out / f"{LOCK_PREFIX}-p{process_index}", fcntl.LOCK_EX, out))
            _write_holder(fds[-1], process_index, process_count)
        yield
    finally:
        for fd in reversed(fds):
            with contextlib.suppress(OSError):
                if fd == fds[-1]:
                    os.ftruncate(fd, 0)
                os.close(fd)


@contextlib.contextmanager
def naming_the_parent():
    """While a worker is started: it finds this process's pid in its environment and dies with
    it from its first import of clx (``clx._parent``)."""
    os.environ[WORKER_PARENT_ENV] = str(os.getpid())
    try:
        yield
    finally:
        os.environ.pop(WORKER_PARENT_ENV, None)


def die_with_parent(parent_pid: int, poll_s: float = 1.0) -> None:
    """Make this process exit when ``parent_pid`` (its parent) is gone: the prctl and check of
    ``clx._parent`` (again, for a process started without the environment variable), and a thread
    that polls ``getppid`` (other systems)."""
    die_with_parent_now(parent_pid)

    def watch():
        while True:
            time.sleep(poll_s)
            if os.getppid() != parent_pid:
                os._exit(1)

    threading.Thread(target=watch, name="clx-parent-watch", daemon=True).start()
