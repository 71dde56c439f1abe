"""The benchmark's config (FSFB, default gains, the default stack, t1 = 20 s, rtol 1e-6) and its runs."""

from __future__ import annotations

import pathlib

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parent

T1, RTOL, ATOL = 20.0, 1e-6, 1e-8
STACK_TIMES = np.linspace(0.5, 5.0, 20)
CONTROLLERS = ("FSFB", "OFBGradient", "OFBComposite")


def inputs(n: int, seed: int = 0) -> dict:
    from benchmarks.scipy_model import THETA

    rng = np.random.default_rng(seed)
    return dict(
        q0=rng.uniform(-0.5, 0.5, (n, 2)),
        theta=THETA * (1 + rng.uniform(-0.2, 0.2, (n, 5))),
    )


def setup(controller: str = "FSFB"):
    import jax.numpy as jnp

    import clx

    traj = clx.trajectories.SinusoidRamp()
    stack = clx.Stack(times=jnp.asarray(STACK_TIMES))
    ctrl = getattr(clx.controllers, controller)()
    return traj, stack, ctrl


LOCKSTEP = "+lockstep"


def solver_of(name):
    """A solver name of ``clx.SOLVERS``, or ``"rodas5_dense"`` / ``"rodas5p_dense"``: Rodas5 on the
    whole dense Jacobian (``clx.solvers.Rodas5(structured=False)``), the comparison for its structured path.
    A ``"+lockstep"`` suffix (``"tsit5+lockstep"``) is read by ``one_run_fn``, not here."""
    import clx

    if isinstance(name, str) and name.endswith("_dense"):
        return clx.solvers.Rodas5(variant=name.removesuffix("_dense"), structured=False)
    return name


def one_run_fn(controller: str = "FSFB", *, rtol=RTOL, atol=ATOL, max_steps=100_000, full_state=False, solver=None,
               gains=None, t1=T1, n_save=2):
    """``(q0, theta) -> final state summary`` of one clx run (traceable). ``solver``: a name in
    ``clx.SOLVERS`` (``None``: clx's default), with ``"+lockstep"`` for a lock-step batch
    (``clx.simulate(..., lockstep=True)``); ``gains``: FSFB-style overrides (stiff cases)."""
    import jax.numpy as jnp

    import clx

    lockstep = isinstance(solver, str) and solver.endswith(LOCKSTEP)
    if lockstep:
        solver = solver.removesuffix(LOCKSTEP)
        solver = None if solver == "default" else solver

    traj, stack, ctrl = setup(controller)
    if gains:
        ctrl = getattr(clx.controllers, controller)(**gains)

    def run(q0, theta):
        system = clx.systems.TwoLinkPlanar(theta=theta)
        sol = clx.simulate(system, ctrl, traj, stack, q0=q0, theta_hat0=jnp.zeros(5), t1=t1, n_save=n_save,
                           rtol=rtol, atol=atol, max_steps=max_steps, solver=solver_of(solver),
                           lockstep=lockstep)
        out = dict(q=sol.q[-1], dq=sol.dq[-1], theta_hat=sol.theta_hat[-1], status=sol.status, num_steps=sol.num_steps)
        if full_state:
            out["final_state"] = sol.final_state
        return out

    return run


def batch_fn(controller: str = "FSFB", **kw):
    import jax

    run = one_run_fn(controller, **kw)
    return lambda x: jax.vmap(run)(x["q0"], x["theta"])


def state_vector(out) -> np.ndarray:
    """Final (q, dq, theta_hat) as one array per run."""
    return np.concatenate([np.asarray(out["q"]), np.asarray(out["dq"]), np.asarray(out["theta_hat"])], axis=-1)
