"""Per-run cost of solvers on one law, side by side in one process (one device):

    PYTHONPATH=. python -m benchmarks.solver_probe --law OFBComposite --n 512 kencarp5 rodas5p rodas5p_dense

Each solver: one compile, then one timed batch of ``--n`` 20-s runs of the benchmark's config
(default gains, the default stack, rtol 1e-6, 101 save points). Prints ms per run, the median and
largest step counts and us per (largest) step. Solver names as in ``benchmarks/bench.py
--alt-solvers``."""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=1")


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    p.add_argument("--law", default="FSFB", choices=("FSFB", "OFBGradient", "OFBComposite"))
    p.add_argument("--n", type=int, default=1024)
    p.add_argument("solvers", nargs="+")
    args = p.parse_args(argv)

    import jax
    import numpy as np

    jax.config.update("jax_enable_x64", True)
    from benchmarks.config import batch_fn, inputs
    from benchmarks.machine import machine_info

    info = machine_info()
    print(f"{info['cpu']}, {info['cores']} cores, jax {info['versions']['jax']}, {args.law}, N = {args.n}, one device")
    x = inputs(args.n)
    for name in args.solvers:
        compiled = jax.jit(batch_fn(args.law, solver=name, n_save=101)).lower(x).compile()
        jax.block_until_ready(compiled(x))
        t0 = time.perf_counter()
        out = jax.block_until_ready(compiled(x))
        wall = time.perf_counter() - t0
        steps, status = np.asarray(out["num_steps"]), out["status"]
        print(f"  {name:16s} {1e3 * wall / args.n:7.2f} ms/run  steps median {np.median(steps):.0f} max {steps.max()}  "
              f"{1e6 * wall / args.n / steps.max():.2f} us/step  ok {int(np.sum(np.asarray(status) == 0))}/{args.n}",
              flush=True)


if __name__ == "__main__":
    main()
