"""The one home of clx's jax set-up: float64, and the XLA:CPU flag that keeps big batches from
hanging. ``configure_xla_cpu`` must run before jax's backend starts (the CLI, the runner and the
Dask workers call it first); ``enable_x64`` before arrays are made."""

from __future__ import annotations

import os
import warnings

import jax

EIGEN_FLAG = "--xla_cpu_multi_thread_eigen=false"
_warned = False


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
    try:
        from jax._src import xla_bridge  # private: whether a backend has started

        started = bool(getattr(xla_bridge, "_backends", {}))
    except Exception:  # noqa: BLE001 (private API moved: assume not started)
        started = False
    if started:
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
