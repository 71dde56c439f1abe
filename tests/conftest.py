import os

# XLA:CPU in this jaxlib can deadlock in its multithreaded Eigen pool on vmapped batches (see
# clx/experiments/_jax_setup.py); the single-threaded pool avoids it. Must be set before jax starts.
if "xla_cpu_multi_thread_eigen" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_cpu_multi_thread_eigen=false").strip()

# The persistent compilation cache stays off in the test process unless a test turns it on for its own
# folder (test_cluster): one cache write segfaulted inside jaxlib's executable serialisation during a
# full run here (jax 0.10.2), and the tests compile the same programs in-process anyway.
os.environ.setdefault("CLX_CACHE_DIR", "off")
# `clx run` splits a CPU host into one device per core; a test process keeps one device (the CLI
# tests run in this process, whose later tests would otherwise see several), unless a test asks
# for more in a process of its own.
os.environ["CLX_HOST_DEVICES"] = "1"

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import pytest  # noqa: E402


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Each test module starts without the programs the modules before it compiled. jaxlib 0.10.2's
    XLA:CPU segfaults inside a compile once one process holds many compiled programs (here: the
    default suite in a single worker, at its 422nd test; CI: the slow suite in one process, at its
    33rd test; upstream: jax-ml/jax#27201, patrick-kidger/equinox#972). The programs a module
    compiles stay cached for its own tests."""
    yield
    import clx

    clx.clear_caches()  # every clx cache (compiled batches, filters, bases, loaded files) and JAX's
