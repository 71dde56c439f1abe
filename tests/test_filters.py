"""tau_f = Y_f theta along a closed-loop run (SPEC section 3), by an independent route:
Y_f theta from (YfQ) integrated as two extra filters of measured signals, no acceleration."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import clx
from helpers import default_setup, integrate_augmented, some_cl_term


def _yf_route(system, beta):
    def extra_rhs(t, s, z, tau, des):
        z1, z2 = z
        g1 = system.M(s.q) @ s.dq
        Mdot = jax.jvp(system.M, (s.q,), (s.dq,))[1]
        g2 = -Mdot @ s.dq + system.C(s.q, s.dq) @ s.dq + system.G(s.q) + system.F(s.dq)
        return beta * (g1 - z1), beta * (g2 - z2)

    def yf_theta(s, z):
        # Y_f theta = fdot * g1 + f(0) g1(t) - f(t) g1(0) + f * g2, with q'(0) = 0; fdot * g1 = -beta (f * g1)
        z1, z2 = z
        return -beta * z1 + beta * (system.M(s.q) @ s.dq) + z2

    return extra_rhs, yf_theta


@pytest.mark.parametrize("make", [pytest.param(clx.controllers.FSFB, marks=pytest.mark.slow),  # slow: time
                                  pytest.param(clx.controllers.OFBGradient, marks=pytest.mark.slow),
                                  clx.controllers.OFBComposite])
def test_filtered_torque_identity(make):
    system, traj, _ = default_setup()
    ctrl = make()
    beta = ctrl.beta
    extra_rhs, yf_theta = _yf_route(system, beta)
    ts = jnp.linspace(0.0, 4.0, 41)
    z0 = (jnp.zeros(2), jnp.zeros(2))
    states, z = integrate_augmented(
        system, ctrl, traj, some_cl_term(system, traj, beta), jnp.array([0.4, -0.3]), jnp.zeros(5), z0, extra_rhs, ts
    )
    lhs = states.tau_f
    rhs = jax.vmap(yf_theta)(states, z)
    assert float(jnp.max(jnp.abs(lhs))) > 1.0  # a non-trivial torque
    np.testing.assert_allclose(lhs, rhs, atol=1e-7)


def test_identity_fails_without_assumption_1():
    """With q'(0) != 0 the dropped term f(t) M(q(0)) q'(0) matters: the check must see it."""
    system, traj, _ = default_setup()
    ctrl = clx.controllers.FSFB()
    extra_rhs, yf_theta = _yf_route(system, ctrl.beta)
    ts = jnp.linspace(0.0, 1.0, 11)
    import diffrax

    args = (system, ctrl, traj, some_cl_term(system, traj, ctrl.beta))
    des0 = clx.desired(system, traj, 0.0, False)
    q0, dq0 = jnp.array([0.4, -0.3]), jnp.array([1.0, -1.0])
    s0 = clx.ClosedLoopState(q=q0, dq=dq0, tau_f=jnp.zeros(2), Y_df=jnp.zeros((2, 5)),
                             ctrl=ctrl.init(clx.controllers.Measurement(q0, dq0), des0, jnp.zeros(5)))

    def rhs(t, y, args):
        s, z = y
        ds, tau, des = clx.closed_loop(t, s, args)
        return ds, extra_rhs(t, s, z, tau, des)

    sol = diffrax.diffeqsolve(diffrax.ODETerm(rhs), diffrax.Tsit5(), 0.0, 1.0, None, (s0, (jnp.zeros(2), jnp.zeros(2))),
                              args=args, saveat=diffrax.SaveAt(ts=ts),
                              stepsize_controller=diffrax.PIDController(rtol=1e-10, atol=1e-12))
    states, z = sol.ys
    gap = states.tau_f - jax.vmap(yf_theta)(states, z)
    assert float(jnp.max(jnp.abs(gap))) > 1e-2


def test_torque_filter_against_convolution():
    """tau_f from the ODE state vs the closed-form convolution beta * int exp(-beta (t-s)) tau(s) ds."""
    system, traj, stack = default_setup()
    ctrl = clx.controllers.FSFB()
    ts = jnp.linspace(0.0, 3.0, 3001)
    sol = clx.simulate(system, ctrl, traj, stack, q0=jnp.array([0.3, -0.2]), theta_hat0=jnp.zeros(5), t1=3.0,
                       ts=ts, rtol=1e-10, atol=1e-12)
    t, tau = np.asarray(sol.ts), np.asarray(sol.tau)
    beta = float(ctrl.beta)
    w = beta * np.exp(-beta * (t[-1] - t))[:, None] * tau
    conv = np.sum(0.5 * (w[1:] + w[:-1]) * np.diff(t)[:, None], axis=0)  # trapezoid, O(dt^2)
    # tau jumps where the CL term's damping changes; FSFB with kn = 0 is continuous.
    np.testing.assert_allclose(sol.tau_f[-1], conv, rtol=1e-4, atol=1e-5)
