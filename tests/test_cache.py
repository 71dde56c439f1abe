"""The persistent compilation cache switch (clx.experiments.enable_compilation_cache)."""

import jax
import jax.numpy as jnp

from clx.experiments import enable_compilation_cache


def test_off_turns_a_cache_this_process_turned_on_off_again(tmp_path, monkeypatch):
    # a test that once turned the cache on for its own folder left every later compile in the
    # process writing there (and through jaxlib's executable serialisation)
    folder = tmp_path / "cache"
    try:
        assert enable_compilation_cache(folder) == folder.resolve()
        jax.jit(lambda x: jnp.sin(x) * 3.0 + 1.0)(jnp.arange(3.0)).block_until_ready()
        written = set(folder.iterdir())
        assert written  # the cache is on: the program was written
        monkeypatch.setenv("CLX_CACHE_DIR", "off")
        assert enable_compilation_cache() is None
        assert jax.config.jax_compilation_cache_dir is None
        jax.jit(lambda x: jnp.cos(x) * 5.0 - 2.0)(jnp.arange(4.0)).block_until_ready()
        assert set(folder.iterdir()) == written  # off: nothing more written
    finally:
        monkeypatch.setenv("CLX_CACHE_DIR", "off")
        enable_compilation_cache()
