import os

# XLA:CPU in this jaxlib can deadlock in its multithreaded Eigen pool on vmapped batches (see
# clx/_experiment/jax_setup.py); the single-threaded pool avoids it. Must be set before jax starts.
if "xla_cpu_multi_thread_eigen" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_cpu_multi_thread_eigen=false").strip()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
