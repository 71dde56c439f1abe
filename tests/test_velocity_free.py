"""The OFB laws run velocity-free; here they are compared with their derivative forms
(dotThetaGrad, dotThetaComp), integrated alongside with the plant velocity (analysis route)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import clx
from helpers import default_setup, integrate_augmented, some_cl_term, theta_hat_along


def _eta(ctrl, s, des):
    e = des.qd - s.q
    e_f = s.ctrl.w - ctrl.k * e
    return des.dqd - s.dq + ctrl.alpha1 * e + ctrl.alpha2 * e_f


@pytest.mark.parametrize("make", [pytest.param(clx.controllers.OFBGradient, marks=pytest.mark.slow),  # slow: time
                                  clx.controllers.OFBComposite])
def test_velocity_free_matches_derivative_form(make):
    system, traj, _ = default_setup()
    ctrl = make()
    cl = some_cl_term(system, traj, ctrl.beta)
    theta_hat0 = jnp.array([1.0, 0.1, 0.1, 2.0, 0.5])
    composite = isinstance(ctrl, clx.controllers.OFBComposite)

    def extra_rhs(t, s, th_d, tau, des):
        des = clx.desired(system, traj, t, True)
        filters = clx.controllers.Filters(s.tau_f, s.Y_df)
        eta = _eta(ctrl, s, des)
        if composite:
            return ctrl.theta_hat_rate(th_d, s.ctrl.P, eta, des, filters, cl)
        return ctrl.theta_hat_rate(th_d, eta, des, filters, cl)

    ts = jnp.linspace(0.0, 6.0, 61)
    states, th_d = integrate_augmented(system, ctrl, traj, cl, jnp.array([0.5, -0.4]), theta_hat0, theta_hat0, extra_rhs, ts)
    th_vf = theta_hat_along(ctrl, system, traj, states, ts)
    assert float(jnp.max(jnp.abs(th_vf[-1] - theta_hat0))) > 0.1  # the estimate moved
    np.testing.assert_allclose(th_vf, th_d, rtol=1e-6, atol=1e-7)


class ShiftedRamp(clx.trajectories.AbstractTrajectory):
    """The default trajectory started one second in, so that ``Y_d(0) != 0``."""

    def position(self, t):
        return clx.trajectories.SinusoidRamp().position(t + 1.0)


@pytest.mark.slow  # ~17 s: behind slow to keep the default run under 10 minutes on 2 cores (.ci/run runs it)
def test_dropping_psi0_constant_breaks_the_match():
    """The paper drops psi(0) = th(0) - Gamma Y_d(0)^T e(0). Run the velocity-free law both ways
    (Y_d(0) != 0, e(0) != 0): with psi(0) it follows the derivative form started at th(0); with
    the paper's psi(0) = th(0) it starts off by Gamma Y_d(0)^T e(0) and does not."""
    system, traj = clx.systems.TwoLinkPlanar(), ShiftedRamp()
    ctrl = clx.controllers.OFBGradient()
    cl = some_cl_term(system, traj, ctrl.beta)
    q0, theta_hat0 = jnp.array([0.5, -0.4]), jnp.array([1.0, 0.1, 0.1, 2.0, 0.5])
    des0 = clx.desired(system, traj, 0.0, True)
    e0 = des0.qd - q0
    offset = ctrl.gamma * (des0.Yd.T @ e0)
    assert float(jnp.linalg.norm(offset)) > 1e-1  # the dropped constant is not zero
    kept = ctrl.init(clx.controllers.Measurement(q0, None), des0, theta_hat0)
    dropped = eqx.tree_at(lambda s: s.psi, kept, theta_hat0)

    def extra_rhs(t, s, th_d, tau, des):
        des = clx.desired(system, traj, t, True)
        return ctrl.theta_hat_rate(th_d, _eta(ctrl, s, des), des, clx.controllers.Filters(s.tau_f, s.Y_df), cl)

    ts = jnp.linspace(0.0, 3.0, 31)
    runs = {}
    for name, ctrl0 in (("kept", kept), ("dropped", dropped)):
        states, th_d = integrate_augmented(system, ctrl, traj, cl, q0, theta_hat0, theta_hat0, extra_rhs, ts, ctrl0=ctrl0)
        runs[name] = (theta_hat_along(ctrl, system, traj, states, ts), th_d)
    th_vf, th_d = runs["kept"]
    np.testing.assert_allclose(th_vf, th_d, rtol=1e-6, atol=1e-7)
    # dropped: the two forms differ by d = th_vf - th_d with d' = -Gamma k_theta A d (the CL term
    # is b - A th), d(0) = Gamma Y_d(0)^T e(0)
    th_vf, th_d = runs["dropped"]
    decay = [scipy.linalg.expm(-float(ctrl.gamma * ctrl.k_theta) * np.asarray(cl.A) * t) @ np.asarray(offset) for t in ts]
    np.testing.assert_allclose(th_vf - th_d, decay, rtol=1e-6, atol=1e-7)


@pytest.mark.parametrize("make", [clx.controllers.OFBGradient, clx.controllers.OFBComposite])
def test_ofb_torque_does_not_depend_on_velocity(make):
    system, traj, _ = default_setup()
    ctrl = make()
    cl = some_cl_term(system, traj, ctrl.beta)
    des0 = clx.desired(system, traj, 0.0, True)
    q = jnp.array([0.5, -0.4])
    s = clx.ClosedLoopState(q=q, dq=jnp.array([0.3, -1.2]), tau_f=jnp.array([0.1, 0.2]), Y_df=jnp.ones((2, 5)),
                            ctrl=ctrl.init(clx.controllers.Measurement(q, None), des0, jnp.ones(5)))
    args = (system, ctrl, traj, cl)

    def torque_and_law(dq, t):
        ds, tau, _ = clx.closed_loop(t, clx.ClosedLoopState(s.q, dq, s.tau_f, s.Y_df, s.ctrl), args)
        return tau, ds.ctrl

    for t in (0.7, 3.1):
        jac = jax.jacfwd(torque_and_law)(s.dq, t)
        for leaf in jax.tree_util.tree_leaves(jac):
            assert np.all(np.asarray(leaf) == 0.0)  # exactly zero, not small


def test_fsfb_torque_does_depend_on_velocity():
    """The same check must fail for the full-state law (it is able to fail)."""
    system, traj, _ = default_setup()
    ctrl = clx.controllers.FSFB()
    cl = some_cl_term(system, traj, ctrl.beta)
    s = clx.ClosedLoopState(q=jnp.array([0.5, -0.4]), dq=jnp.array([0.3, -1.2]), tau_f=jnp.zeros(2),
                            Y_df=jnp.ones((2, 5)), ctrl=jnp.ones(5))
    jac = jax.jacfwd(lambda dq: clx.closed_loop(1.0, clx.ClosedLoopState(s.q, dq, s.tau_f, s.Y_df, s.ctrl),
                                                (system, ctrl, traj, cl))[1])(s.dq)
    assert float(jnp.max(jnp.abs(jac))) > 1.0


def test_ofb_controller_is_never_given_velocity():
    ctrl = clx.controllers.OFBGradient()
    from clx.simulation._closed_loop import measure

    assert measure(ctrl, jnp.zeros(2), jnp.ones(2)).dq is None
    assert measure(clx.controllers.FSFB(), jnp.zeros(2), jnp.ones(2)).dq is not None
