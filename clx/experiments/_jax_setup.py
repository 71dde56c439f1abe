"""The one home of clx's jax set-up: float64, the XLA:CPU flag that keeps big batches from
hanging, and how many devices ``clx run`` splits a CPU host into. ``configure_xla_cpu`` must run
before jax's backend starts (the CLI, the runner and the Dask workers call it first), and so must
``split_host_devices`` (the CLI's run and resume call it; their spawned worker inherits the
flag); ``enable_x64`` before arrays are made."""

from __future__ import annotations

import math
import os
import warnings

import jax

EIGEN_FLAG = "--xla_cpu_multi_thread_eigen=false"
HOST_DEVICES_FLAG = "--xla_force_host_platform_device_count"
HOST_DEVICES_ENV = "CLX_HOST_DEVICES"
_warned = False


def usable_cores() -> int:
    """The cores this process may run on: its affinity mask, capped by a cgroup CPU quota (a
    container's ``--cpus``, a batch system's limit) where one is set."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    try:
        quota, period = open("/sys/fs/cgroup/cpu.max").read().split()[:2]
        if quota != "max":
            cores = min(cores, max(1, math.ceil(int(quota) / int(period))))
    except (OSError, ValueError):
        pass
    return cores


def host_device_count() -> int:
    """How many XLA:CPU devices ``clx run`` splits this host into: ``$CLX_HOST_DEVICES``, a count
    or ``auto`` (the default, also when empty: ``usable_cores()``, so that each core integrates
    its share of a chunk). Raises ``ValueError`` for anything else."""
    raw = os.environ.get(HOST_DEVICES_ENV, "")
    value = raw.strip().lower() or "auto"
    if value == "auto":
        return usable_cores()
    try:
        count = int(value)
    except ValueError:
        count = 0
    if count < 1:
        raise ValueError(f"{HOST_DEVICES_ENV} must be a positive whole number or 'auto', got {raw!r}")
    return count


def _backend_started() -> bool:
    try:
        from jax._src import xla_bridge  # private: whether a backend has started

        return bool(getattr(xla_bridge, "_backends", {}))
    except Exception:  # noqa: BLE001 (private API moved: assume not started)
        return False


def split_host_devices(count: int | None = None) -> bool:
    """Ask XLA:CPU for ``count`` host devices (default ``host_device_count()``), unless
    ``XLA_FLAGS`` already sets their number or jax's backend has started (then nothing changes;
    returns whether the flag was set). Every chunk is then split over them (``shard_batch``),
    and a spawned worker inherits the flag. On an accelerator it changes nothing: the host
    platform is not the default one."""
    count = host_device_count() if count is None else count
    current = os.environ.get("XLA_FLAGS", "")
    if count <= 1 or HOST_DEVICES_FLAG.lstrip("-") in current or _backend_started():
        return False
    os.environ["XLA_FLAGS"] = f"{current} {HOST_DEVICES_FLAG}={count}".strip()
    return True


def enable_x64() -> None:
    jax.config.update("jax_enable_x64", True)


def configure_xla_cpu() -> bool:
    """Turn off XLA:CPU's multithreaded Eigen pool, unless ``XLA_FLAGS`` already decides it.

    With it on, executing a large vmapped chunk can wedge: every worker thread parks on a futex
    and the call never returns (seen with 1024-sample chunks of the theorem configs on jaxlib
    0.10.2; also PyAutoFit issues 1528/1530). Single-threaded Eigen costs nothing measurable
    here (the work is small matrices, batched). A second cause of the same wedge, which this flag
    does not prevent, is jaxlib's batched LAPACK kernels waiting on the same pool; a run's program
    holds none (``clx._linalg``). XLA reads the flag when the backend starts, so
    this must run before the first computation; returns False (and warns) when it is too late."""
    global _warned
    current = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_multi_thread_eigen" in current:
        return True
    if _backend_started():
        if jax.default_backend() == "cpu" and not _warned:
            _warned = True
            warnings.warn(f"jax's CPU backend started before clx could set XLA_FLAGS={EIGEN_FLAG}; large vmapped "
                          "chunks may hang (XLA:CPU Eigen thread pool). Set it in the environment before the first "
                          "jax computation.", RuntimeWarning, stacklevel=3)
        return False
    os.environ["XLA_FLAGS"] = (current + " " + EIGEN_FLAG).strip()
    return True


def prepare_jax() -> None:
    """Both, in the order they must happen: the XLA flag before the backend starts, then x64."""
    configure_xla_cpu()
    enable_x64()
