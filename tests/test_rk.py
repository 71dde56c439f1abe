"""``_rk.unrolled``: the same Runge-Kutta method as stock diffrax, stages written out."""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from clx.solvers._rk import can_unroll, unrolled


def _field(t, y, args):
    """A small nonlinear, time-dependent pytree ODE (Van der Pol driven, plus a coupled leaf)."""
    x, v = y["xv"][0], y["xv"][1]
    mu = args
    dxv = jnp.stack([v, mu * (1 - x**2) * v - x + jnp.sin(2.0 * t)])
    return {"xv": dxv, "z": -0.5 * y["z"] + x * jnp.cos(y["z"])}


Y0 = {"xv": jnp.array([1.5, -0.3]), "z": jnp.array([0.2, -1.0, 0.7])}
TS = jnp.linspace(0.0, 8.0, 33)


def _solve(solver, rtol=1e-8, atol=1e-10):
    return diffrax.diffeqsolve(
        diffrax.ODETerm(_field), solver, 0.0, 8.0, 0.01, Y0, args=2.0, saveat=diffrax.SaveAt(ts=TS, dense=True),
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol), max_steps=20_000,
    )


@pytest.mark.parametrize("solver", [diffrax.Tsit5(), diffrax.Dopri5(), diffrax.Bosh3(), diffrax.Dopri8()],
                         ids=lambda s: type(s).__name__)
def test_unrolled_equals_stock_solver(solver):
    fast = unrolled(solver)
    assert type(fast) is not type(solver) and isinstance(fast, type(solver))
    a, b = jax.jit(_solve, static_argnums=())(solver), jax.jit(_solve)(fast)
    # same accepted/rejected steps, same saved values and dense interpolation (up to rounding)
    assert int(a.stats["num_steps"]) == int(b.stats["num_steps"]) > 10
    assert int(a.stats["num_accepted_steps"]) == int(b.stats["num_accepted_steps"])
    for key in ("xv", "z"):
        np.testing.assert_allclose(b.ys[key], a.ys[key], rtol=1e-12, atol=1e-13)
    for t in (0.37, 3.1, 7.77):
        np.testing.assert_allclose(b.evaluate(t)["z"], a.evaluate(t)["z"], rtol=1e-12, atol=1e-13)


def test_one_step_matches_stock_tsit5():
    """y1, the error estimate and the dense coefficients of a single step, from a fresh state."""
    term, stock, fast = diffrax.ODETerm(_field), diffrax.Tsit5(), unrolled(diffrax.Tsit5())
    outs = []
    for solver in (stock, fast):
        state = solver.init(term, 0.0, 0.1, Y0, 2.0)
        y1, err, dense, _, result = solver.step(term, 0.0, 0.1, Y0, 2.0, state, made_jump=False)
        outs.append((y1, err, dense["k"]))
    for x, y in zip(jax.tree_util.tree_leaves(outs[0]), jax.tree_util.tree_leaves(outs[1])):
        np.testing.assert_allclose(y, x, rtol=1e-13, atol=1e-15)
    assert float(jnp.max(jnp.abs(outs[0][1]["xv"]))) > 0  # a non-trivial error estimate


def test_other_solvers_are_left_alone():
    implicit = diffrax.Kvaerno5()
    assert not can_unroll(implicit) and unrolled(implicit) is implicit
    fast = unrolled(diffrax.Tsit5())
    assert unrolled(fast) is fast
