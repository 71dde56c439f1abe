"""JAX's persistent compilation cache for clx: a second process with the same shapes loads the
compiled batch function from disk instead of compiling it again.

Directory: the ``path`` argument, else the environment variable ``CLX_CACHE_DIR``, else
``~/.cache/clx/jax``. ``CLX_CACHE_DIR=off`` (or ``0``, ``none``, empty) disables it. Entries are
keyed by JAX on the program, its shapes, the compile options, the jax/jaxlib version and the
device kind, so a stale entry is never used; the folder may be deleted at any time.
"""

from __future__ import annotations

import os
import pathlib

import jax

__all__ = ["DEFAULT_CACHE_DIR", "cache_dir", "enable_compilation_cache"]

DEFAULT_CACHE_DIR = pathlib.Path("~/.cache/clx/jax")
_OFF = {"off", "0", "none", "false", "no", ""}


def cache_dir(path: str | os.PathLike | None = None) -> pathlib.Path | None:
    """The directory ``enable_compilation_cache(path)`` would use (``None``: disabled)."""
    if path is None:
        env = os.environ.get("CLX_CACHE_DIR")
        if env is not None and env.strip().lower() in _OFF:
            return None
        path = env if env is not None else DEFAULT_CACHE_DIR
    return pathlib.Path(path).expanduser().resolve()


def enable_compilation_cache(
    path: str | os.PathLike | None = None, *, min_compile_time_s: float = 0.0, min_entry_size_bytes: int = 0
) -> pathlib.Path | None:
    """Point JAX's persistent compilation cache at ``path`` (see the module docstring) and cache
    every program, however quick to compile (JAX's defaults skip programs compiled in under a
    second). Returns the directory, or ``None`` when disabled: then a cache this process turned on
    before is turned off again (later compiles neither read nor write it). Call it before the first
    compile; calling it again with another directory switches the cache."""
    directory = cache_dir(path)
    if directory is None:
        if jax.config.jax_compilation_cache_dir is not None:
            jax.config.update("jax_compilation_cache_dir", None)
            _reset_cache_object()
        return None
    directory.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(directory))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_time_s))
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", int(min_entry_size_bytes))
    _reset_cache_object(unless_path=directory)
    return directory


def _reset_cache_object(unless_path: pathlib.Path | None = None) -> None:
    """JAX creates its cache object once per process: drop it so that a changed directory (or none)
    takes effect at the next compile."""
    try:
        from jax._src import compilation_cache as _cc

        current = getattr(_cc, "_cache", None)
        if current is not None and (unless_path is None or str(getattr(current, "_path", "")) != str(unless_path)):
            _cc.reset_cache()
    except Exception:  # pragma: no cover - private API moved: the config update still applies
        pass
