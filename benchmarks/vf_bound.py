"""An upper bound on throughput from the vector field alone: what one evaluation of the closed
loop costs per run under ``jax.vmap`` (shared time, as in a lock-step batch, the cheapest case),
times the evaluations each solver needs per run. A solver with no overhead at all (no error
estimate, step control, linear algebra, saves or metrics) could not beat it on this machine:

    PYTHONPATH=. python -m benchmarks.vf_bound --n 4096

Each evaluation is timed inside one ``lax.fori_loop`` of ``--evals`` evaluations (no dispatch
in the figure), on one device; the bound for all cores assumes perfect scaling. Step counts and
evaluations per step are inputs (``--solver NAME:STEPS:EVALS``, defaults from
benchmarks/RESULTS.md), so the bound follows whatever the solvers measure."""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=1")

# NAME:STEPS:EVALS, steps per run of a lock-step batch (its worst run's; benchmarks/RESULTS.md, and
# notes.md's tenth round for rodas5p) and evaluations per step: Rodas5P's eight, plus its 11
# Jacobian tangents on the structural pattern (notes.md, eighth round), each counted as one.
DEFAULT_SOLVERS = ("tsit5+lockstep:4658:6", "kencarp5+lockstep:3320:8", "rodas5p+lockstep:1280:19")


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    p.add_argument("--n", type=int, default=4096)
    p.add_argument("--evals", type=int, default=200, help="evaluations per timed call")
    p.add_argument("--repeats", type=int, default=5, help="timed calls; the fastest is kept")
    p.add_argument("--solver", action="append", default=None, metavar="NAME:STEPS:EVALS")
    args = p.parse_args(argv)

    import jax
    import jax.numpy as jnp
    import jax.tree_util as jtu

    jax.config.update("jax_enable_x64", True)
    import clx
    from benchmarks.config import inputs, setup
    from benchmarks.machine import machine_info

    info = machine_info()
    traj, stack, law = setup("FSFB")
    x = inputs(args.n)
    # a recorded stack entry, so that the CL term is the run's, not zero
    memory = clx.StackMemory.empty(clx.stack_regressors(clx.systems.TwoLinkPlanar(), traj, stack, law.beta))
    cl = clx.CLTerm.from_memory(memory.record(0, 3, jnp.ones(2), 1.0))

    def initial_state(q0):
        dq0 = jnp.zeros(2)
        des0 = clx.desired(clx.systems.TwoLinkPlanar(), traj, 0.0, law.needs_regressor_rate)
        ctrl = law.init(clx.measure(law, q0, dq0), des0, jnp.zeros(5))
        return clx.ClosedLoopState(q=q0, dq=dq0, tau_f=jnp.zeros(2), Y_df=jnp.zeros((2, 5)), ctrl=ctrl)

    def field(t, state, theta):
        return clx.closed_loop_vector_field(t, state, (clx.systems.TwoLinkPlanar(theta=theta), law, traj, cl, None))

    batched_field = jax.vmap(field, in_axes=(None, 0, 0))
    state0 = jax.vmap(initial_state)(jnp.asarray(x["q0"]))
    theta = jnp.asarray(x["theta"])

    @jax.jit
    def evaluations(state):
        def body(i, s):  # a small Euler step keeps every evaluation's input new
            rate = batched_field(0.01 * i, s, theta)
            return jtu.tree_map(lambda a, b: a + 1e-4 * b, s, rate)

        return jax.lax.fori_loop(0, args.evals, body, state)

    jax.block_until_ready(evaluations(state0))
    walls = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(evaluations(state0))
        walls.append(time.perf_counter() - t0)
    us = 1e6 * min(walls) / args.evals / args.n
    cores = info["cores"]
    print(f"{info['cpu']}, {cores} cores, jax {info['versions']['jax']}, FSFB, N = {args.n}, one device")
    print(f"one closed-loop evaluation: {us:.4f} us per run (fastest of {args.repeats} calls of {args.evals}; "
          f"all calls: {', '.join(f'{1e6 * w / args.evals / args.n:.4f}' for w in walls)})")
    print(f"{'solver':20s} {'steps':>6s} {'evals/step':>10s} {'evals/run':>9s} {'ms/run/core':>11s} "
          f"{'bound runs/s, ' + str(cores) + ' cores':>24s}")
    for spec in args.solver or DEFAULT_SOLVERS:
        name, steps, per_step = spec.split(":")
        evals = int(steps) * int(per_step)
        ms = 1e-3 * us * evals
        print(f"{name:20s} {int(steps):6d} {int(per_step):10d} {evals:9d} {ms:11.2f} {cores * 1e3 / ms:24.0f}")


if __name__ == "__main__":
    main()
