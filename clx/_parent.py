"""A worker process dies with its parent from its first import of clx.

The watched worker of ``clx run`` is spawned: before it runs any clx code it imports its parent's
main module and jax, which takes seconds (a minute on a loaded host). A parent killed in that
window would leave it running to the end of its imports. So the parent names itself in
``WORKER_PARENT_ENV`` while it starts the worker, and ``clx/__init__`` calls
``die_with_parent_now`` before importing anything else: the worker asks Linux to SIGKILL it when
its parent dies (``prctl(PR_SET_PDEATHSIG)``), then exits at once if the parent is already gone.
Standard library only: it runs before jax is imported.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import sys

WORKER_PARENT_ENV = "CLX_WORKER_PARENT"
PR_SET_PDEATHSIG = 1


def die_with_parent_now(parent_pid: int) -> None:
    """SIGKILL this process when its parent dies (Linux), and exit now if ``parent_pid`` is no
    longer its parent (it died before the prctl)."""
    if sys.platform.startswith("linux"):
        with contextlib.suppress(Exception):  # noqa: BLE001 (no libc: the caller's poll still works)
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    if os.getppid() != parent_pid:
        os._exit(1)


def die_with_named_parent() -> None:
    """``die_with_parent_now`` for the parent named in ``WORKER_PARENT_ENV`` (none: a process of
    its own, nothing to do). The variable is removed, so this process's own children are not
    taken for workers."""
    named = os.environ.pop(WORKER_PARENT_ENV, None)
    if named and named.isdigit():
        die_with_parent_now(int(named))
