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
    import jax.numpy as jnp
    import numpy as np

    jax.config.update("jax_enable_x64", True)
    import clx
    from benchmarks.config import ATOL, RTOL, T1, inputs, setup, solver_of
    from benchmarks.machine import machine_info

    info = machine_info()
    print(f"{info['cpu']}, {info['cores']} cores, jax {info['versions']['jax']}, {args.law}, N = {args.n}, one device")
    traj, stack, ctrl = setup(args.law)
    x = inputs(args.n)
    for name in args.solvers:
        solver = solver_of(name)

        def run(q0, theta):
            sol = clx.simulate(clx.systems.TwoLinkPlanar(theta=theta), ctrl, traj, stack, q0=q0, theta_hat0=jnp.zeros(5),
                               t1=T1, n_save=101, rtol=RTOL, atol=ATOL, solver=solver)
            return sol.num_steps, sol.status

        batch = jax.jit(jax.vmap(run))
        compiled = batch.lower(x["q0"], x["theta"]).compile()
        jax.block_until_ready(compiled(x["q0"], x["theta"]))
        t0 = time.perf_counter()
        steps, status = jax.block_until_ready(compiled(x["q0"], x["theta"]))
        wall = time.perf_counter() - t0
        steps = np.asarray(steps)
        print(f"  {name:16s} {1e3 * wall / args.n:7.2f} ms/run  steps median {np.median(steps):.0f} max {steps.max()}  "
              f"{1e6 * wall / args.n / steps.max():.2f} us/step  ok {int(np.sum(np.asarray(status) == 0))}/{args.n}",
              flush=True)


if __name__ == "__main__":
    main()
