"""clx's in-process caches: bounded, least recently used first out, and all emptied by clx.clear_caches()."""

import pathlib
import re

import pytest

import clx
from clx import _caches


def test_bounded_cache_drops_the_least_recently_used_entry():
    cache = _caches.BoundedCache("test", 2)
    cache.put("a", 1)
    cache.put("b", 2)
    assert cache.get("a") == 1  # "a" is now the most recently used
    cache.put("c", 3)
    assert "b" not in cache and cache.get("a") == 1 and cache.get("c") == 3 and len(cache) == 2
    assert cache.get("b", "missing") == "missing"
    with pytest.raises(ValueError, match="maxsize must be >= 1"):
        _caches.BoundedCache("empty", 0)


def test_clear_caches_empties_every_registered_cache():
    cache = _caches.BoundedCache("test", 4)
    cache.put("k", object())
    calls = []

    @_caches.lru_cache(maxsize=4)
    def square(x):
        calls.append(x)
        return x * x

    assert square(3) == square(3) == 9 and calls == [3]
    clx.clear_caches()
    assert len(cache) == 0 and square.cache_info().currsize == 0
    assert square(3) == 9 and calls == [3, 3]  # recomputed after the clear


def test_no_module_keeps_an_unregistered_cache():
    """A module-level dict used as a cache escapes clear_caches (and grows without bound)."""
    root = pathlib.Path(clx.__file__).parent
    pattern = re.compile(r"^_[A-Z_]+\s*(:\s*dict\s*)?=\s*(\{\}|dict\(\))", re.M)
    found = [f"{p.relative_to(root)}: {m.group(0)}" for p in root.rglob("*.py") for m in pattern.finditer(p.read_text())]
    assert not found, found
