"""Every in-process cache of clx: bounded, least recently used, and emptied by one ``clear_caches()``.

``functools.lru_cache`` keys on the call's arguments, so it serves where those are hashable (a file
path and its stamp). The compiled programs are keyed by a pytree's structure and its leaves' shapes,
computed from unhashable arrays, and are kept in a ``BoundedCache`` under that key. Both kinds are
registered here, so tests and long-lived sessions can release every compiled program at once.
"""

from __future__ import annotations

import collections
import functools
from typing import Any, Callable, Hashable

_CLEARERS: list[Callable[[], None]] = []


class BoundedCache:
    """A mapping of at most ``maxsize`` entries; the least recently used one is dropped first."""

    def __init__(self, name: str, maxsize: int):
        if maxsize < 1:
            raise ValueError(f"cache {name!r}: maxsize must be >= 1, got {maxsize}")
        self.name = name
        self.maxsize = maxsize
        self._entries: collections.OrderedDict = collections.OrderedDict()
        _CLEARERS.append(self.clear)

    def get(self, key: Hashable, default: Any = None) -> Any:
        if key not in self._entries:
            return default
        self._entries.move_to_end(key)
        return self._entries[key]

    def __contains__(self, key: Hashable) -> bool:
        return key in self._entries

    def __len__(self) -> int:
        return len(self._entries)

    def put(self, key: Hashable, value: Any) -> Any:
        self._entries[key] = value
        self._entries.move_to_end(key)
        while len(self._entries) > self.maxsize:
            self._entries.popitem(last=False)
        return value

    def clear(self) -> None:
        self._entries.clear()


def lru_cache(maxsize: int):
    """``functools.lru_cache(maxsize)``, registered with ``clear_caches``."""

    def decorate(fn):
        cached = functools.lru_cache(maxsize=maxsize)(fn)
        _CLEARERS.append(cached.cache_clear)
        return cached

    return decorate


def clear_caches() -> None:
    """Empty every clx cache (compiled batch, filter and worker programs, plans, inertia bases, loaded
    user files) and JAX's own (``jax.clear_caches``)."""
    for clear in _CLEARERS:
        clear()
    import jax

    jax.clear_caches()
