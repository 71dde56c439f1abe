"""The baselines of SPEC section 6 (no_cl, slotine_li, icl), each checked by an independent route."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import clx
from clx.experiments._registry import CONTROLLERS
from clx.simulation._closed_loop import measure
from helpers import default_setup, integrate_augmented, random_states

SYSTEM, TRAJ, STACK = default_setup()
THETA = SYSTEM.theta
Q0 = jnp.array([0.4, -0.3])
T1, N_SAVE = 6.0, 31


def _baselines():
    return [clx.controllers.NoCL(), clx.controllers.SlotineLi(model=SYSTEM), clx.controllers.ICL(model=SYSTEM)]


def _run(ctrl, q0=Q0, dq0=None, **kw):
    kw = dict(dict(t1=T1, n_save=N_SAVE, rtol=1e-9, atol=1e-11), **kw)
    return clx.simulate(SYSTEM, ctrl, TRAJ, STACK, q0=q0, dq0=dq0, theta_hat0=jnp.zeros(5), **kw)


@functools.cache
def _icl_run(dq0=None):
    dq0 = None if dq0 is None else jnp.array(dq0)
    return _run(clx.controllers.ICL(model=SYSTEM), dq0=dq0, save_state=True)


# --- registry and construction ------------------------------------------------------------------


def test_registered_names():
    assert CONTROLLERS["no_cl"] is clx.controllers.NoCL
    assert CONTROLLERS["slotine_li"] is clx.controllers.SlotineLi
    assert CONTROLLERS["icl"] is clx.controllers.ICL
    for ctrl in _baselines():
        assert ctrl.theorem is None and ctrl.uses_velocity


def test_no_cl_rejects_k_theta_and_keeps_other_gains():
    with pytest.raises(ValueError, match="k_theta"):
        clx.controllers.NoCL(k_theta=1.0)
    assert float(clx.controllers.NoCL(k_theta=0.0).k_theta) == 0.0  # a resolved config lists it
    assert [f.default for f in dataclasses.fields(clx.controllers.NoCL) if f.name == "k_theta"] == [0.0]
    ctrl = clx.controllers.NoCL(kp=7.0, gamma=3.0)
    assert float(ctrl.k_theta) == 0.0 and float(ctrl.kp) == 7.0 and float(ctrl.gamma) == 3.0
    with pytest.raises(ValueError):
        clx.controllers.NoCL(kp=-1.0)


@pytest.mark.parametrize("make", [clx.controllers.SlotineLi, clx.controllers.ICL])
def test_model_is_required_and_checked(make):
    with pytest.raises(ValueError, match="model"):
        _run(make(), t1=1.0)
    with pytest.raises(ValueError, match="model"):
        make(model="two_link_planar")
    with pytest.raises(ValueError, match=r"\(n, p\)"):
        make(model=SYSTEM).check_dims(2, 6)  # a plant with another parameter count


# --- no_cl --------------------------------------------------------------------------------------


@pytest.mark.slow  # ~30 s: behind slow to keep the default run under 10 minutes on 2 cores (.ci/run runs it)
def test_no_cl_equals_fsfb_with_k_theta_zero():
    a = _run(clx.controllers.NoCL())
    b = _run(clx.controllers.FSFB(k_theta=0.0))
    for name in ("q", "theta_hat", "tau", "y_norm"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-12, atol=1e-13)
    # and the CL term does matter: the paper's law (k_theta = 1) gives another estimate
    c = _run(clx.controllers.FSFB())
    assert float(jnp.max(jnp.abs(c.theta_hat[-1] - a.theta_hat[-1]))) > 0.1


# --- Slotine-Li ---------------------------------------------------------------------------------


def test_slotine_li_torque_with_true_parameters():
    """With theta_hat = theta the torque is M q_r'' + C(q,q') q_r' + G + F q_r' + K_D s, built here
    from the system's own M, C, G, F (not from the regressor)."""
    ctrl = clx.controllers.SlotineLi(model=SYSTEM, lam=jnp.array([2.0, 3.0]), kd=jnp.array([20.0, 15.0]))
    qs, dqs, _, _ = random_states(jax.random.PRNGKey(3), 2, 16, scale=1.0)
    cl = clx.CLTerm(A=jnp.eye(5), b=jnp.ones(5), size=1, lambda_d=jnp.ones(()), rho_bar=jnp.zeros(()))
    filt = clx.controllers.Filters(jnp.zeros(2), jnp.zeros((2, 5)))

    def one(t, q, dq, th):
        des = clx.desired(SYSTEM, TRAJ, t, False)
        tau, _ = ctrl.control(t, th, clx.controllers.Measurement(q, dq), des, filt, cl)
        e, de = des.qd - q, des.dqd - dq
        s = de + ctrl.lam * e
        v, a = des.dqd + ctrl.lam * e, des.ddqd + ctrl.lam * de
        ref = SYSTEM.M(q) @ a + SYSTEM.C(q, dq) @ v + SYSTEM.G(q) + SYSTEM.F(v) + ctrl.kd * s
        return tau, ref

    ts = jnp.linspace(0.3, 7.0, 16)
    batch = jax.jit(jax.vmap(one, (0, 0, 0, None)))
    tau, ref = batch(ts, qs, dqs, THETA)
    assert float(jnp.max(jnp.abs(ref))) > 1.0
    np.testing.assert_allclose(tau, ref, rtol=1e-12, atol=1e-12)
    tau_wrong, _ = batch(ts, qs, dqs, 0.8 * THETA)  # able to fail
    assert float(jnp.max(jnp.abs(tau_wrong - ref))) > 1e-2


def test_slotine_li_lyapunov_function_decreases():
    """V = s^T M s / 2 + theta_tilde^T Gamma^-1 theta_tilde / 2 is non-increasing, and (stronger)
    V(t) - V(0) = -int_0^t s^T (K_D + F_d) s, the dissipation of its proof, integrated here as
    extra ODE states alongside the closed loop (the fast initial transient defeats quadrature)."""
    ctrl = clx.controllers.SlotineLi(model=SYSTEM, gamma=jnp.array([5.0, 2.0, 2.0, 5.0, 3.0]))
    cl = clx.CLTerm(A=jnp.eye(5), b=jnp.ones(5), size=1, lambda_d=jnp.ones(()), rho_bar=jnp.zeros(()))

    def s_of(t, st):
        return ctrl.reference(st.q, st.dq, clx.desired(SYSTEM, TRAJ, t, False))[1]

    def extra_rhs(t, st, z, tau, des):
        s = s_of(t, st)
        return jnp.stack([s @ (ctrl.kd * s + SYSTEM.F(s)), s @ (ctrl.kd * s)])

    ts = jnp.linspace(0.0, 4.0, 81)
    states, z = integrate_augmented(SYSTEM, ctrl, TRAJ, cl, Q0, jnp.zeros(5), jnp.zeros(2), extra_rhs, ts)

    def lyapunov(t, st):
        s, tt = s_of(t, st), THETA - st.ctrl
        return 0.5 * s @ SYSTEM.M(st.q) @ s + 0.5 * tt @ (tt / ctrl.gamma)

    V = np.asarray(jax.vmap(lyapunov)(ts, states))
    z = np.asarray(z)
    assert V[-1] < 0.5 * V[0]  # it really decreased
    assert np.all(np.diff(V) <= 1e-9 * V[0])
    np.testing.assert_allclose(V - V[0], -z[:, 0], atol=1e-8 * V[0])
    # the same identity with the plant's friction left out of the dissipation fails (it can fail)
    assert np.max(np.abs(V - V[0] + z[:, 1])) > 1e-2 * V[0]


# --- ICL ----------------------------------------------------------------------------------------


def test_icl_regressors_match_physical_terms_and_ignore_model_theta():
    ctrl = clx.controllers.ICL(model=SYSTEM)
    other = clx.controllers.ICL(model=clx.systems.TwoLinkPlanar(theta=jnp.array([9.0, -1.0, 4.0, 0.0, 2.0])))
    qs, dqs, _, _ = random_states(jax.random.PRNGKey(5), 2, 16)

    def one(q, dq):
        W1, W2 = ctrl.regressors(q, dq)
        Mdot = jax.jvp(SYSTEM.M, (q,), (dq,))[1]
        g1 = SYSTEM.M(q) @ dq
        g2 = -Mdot @ dq + SYSTEM.C(q, dq) @ dq + SYSTEM.G(q) + SYSTEM.F(dq)
        O1, O2 = other.regressors(q, dq)
        return W1 @ THETA - g1, W2 @ THETA - g2, O1 - W1, O2 - W2

    for gap in jax.jit(jax.vmap(one))(qs, dqs):
        np.testing.assert_allclose(gap, 0.0, atol=1e-12)


@pytest.mark.slow  # behind slow to keep the default run under 10 minutes on 2 cores (.ci/run runs it)
def test_icl_stack_identity_U_equals_Y_theta():
    """The ICL stack holds measured-state data: U_i = tau_f(t_i) = Y_f(t_i) theta with the true
    theta. The paper's desired-state stack Y_df(t_i) does not satisfy it (negative control)."""
    sol = _icl_run(None)
    assert bool(jnp.all(sol.stack_recorded))
    U, Y = sol.stack_U[0], sol.stack_Y[0]
    assert float(jnp.max(jnp.abs(U))) > 1.0
    np.testing.assert_allclose(U, Y @ THETA, atol=1e-7)
    offline = clx.stack_regressors(SYSTEM, TRAJ, STACK, 5.0)[0]
    assert float(jnp.max(jnp.abs(Y - offline))) > 0.1  # the stack was overwritten by Y_f(t_i)
    assert float(jnp.max(jnp.abs(U - offline @ THETA))) > 0.1
    np.testing.assert_allclose(sol.lambda_min_stack, clx.lambda_min(Y), rtol=1e-12)


@pytest.mark.parametrize("dq0", [None, (0.8, -1.0)])
def test_icl_filtered_regressor_gives_filtered_torque_along_the_run(dq0):
    """Y_f(t) theta = tau_f(t) at every saved t (tau_f: the simulation's own filter of the applied
    torque). ICL's Y_f carries the e^{-beta t} M(q0) q'(0) term, so this holds without Assumption 1."""
    sol = _icl_run(dq0)
    ctrl = clx.controllers.ICL(model=SYSTEM)
    Yf = jax.jit(jax.vmap(lambda s: ctrl.filtered_regressor(s.ctrl, s.q, s.dq)))(sol.state)
    assert float(jnp.max(jnp.abs(sol.tau_f))) > 1.0
    np.testing.assert_allclose(Yf @ THETA, sol.tau_f, atol=1e-7)
    if dq0 is not None:  # dropping the initial-condition term breaks it (the check can fail)
        Z1_0 = ctrl.regressors(Q0, jnp.array(dq0))[0]
        decay = jnp.exp(-5.0 * sol.ts)[:, None, None] * Z1_0
        gap = (Yf + 5.0 * decay) @ THETA - sol.tau_f
        assert float(jnp.max(jnp.abs(gap))) > 1e-1


def test_icl_estimate_converges_once_stack_is_full():
    """With U_i = Y_i theta and a full-rank stack, the CL term drives theta_tilde to zero: after
    the last recording (t = 5) |theta_tilde| is far below its initial value and still shrinking."""
    sol = _icl_run(None)
    tt = np.linalg.norm(np.asarray(sol.theta_tilde), axis=1)
    assert float(sol.lambda_min_stack) > 0.1
    assert tt[-1] < 1e-2 * tt[0]
    t = np.asarray(sol.ts)
    assert tt[-1] < 0.5 * tt[np.searchsorted(t, 5.0)]


# --- all baselines ------------------------------------------------------------------------------


@pytest.mark.parametrize("ctrl", _baselines(), ids=lambda c: type(c).__name__)
def test_baseline_torque_uses_velocity(ctrl):
    """They are full-state laws: the OFB velocity-free check does not apply, and here must fail."""
    des = clx.desired(SYSTEM, TRAJ, 1.0, False)
    q, dq = jnp.array([0.5, -0.4]), jnp.array([0.3, -1.2])
    assert measure(ctrl, q, dq).dq is not None
    state = ctrl.init(clx.controllers.Measurement(q, dq), des, jnp.ones(5))
    cl = clx.CLTerm(A=jnp.zeros((5, 5)), b=jnp.zeros(5), size=1, lambda_d=jnp.ones(()), rho_bar=jnp.zeros(()))
    filt = clx.controllers.Filters(jnp.zeros(2), jnp.zeros((2, 5)))
    jac = jax.jit(jax.jacfwd(lambda v: ctrl.control(1.0, state, clx.controllers.Measurement(q, v), des, filt, cl)[0]))(dq)
    assert float(jnp.max(jnp.abs(jac))) > 1.0


@pytest.mark.parametrize("ctrl", [pytest.param(c, marks=pytest.mark.slow) if type(c).__name__ in ("SlotineLi", "ICL") else c
                                  for c in _baselines()[1:]], ids=lambda c: type(c).__name__)  # long ones behind slow
def test_vmap_equals_single_runs(ctrl):
    """(NoCL is FSFB, whose vmap test_simulate checks, and equals it above.)"""
    q0s = jax.random.uniform(jax.random.PRNGKey(0), (3, 2), minval=-0.6, maxval=0.6)
    # the single runs share their compiled simulation with the tests above
    run = lambda q0: _run(ctrl, q0=q0, save_state=isinstance(ctrl, clx.controllers.ICL))
    batched = jax.vmap(run)(q0s)
    for i in range(3):
        single = run(q0s[i])
        for name in ("q", "theta_hat", "tau", "y_norm", "stack_Y", "stack_U"):
            ref = np.asarray(getattr(single, name))
            np.testing.assert_allclose(getattr(batched, name)[i], ref, rtol=1e-9, atol=1e-10 * np.abs(ref).max())
        assert int(batched.status[i]) == int(single.status) == 0
    assert float(jnp.max(jnp.abs(batched.q[0] - batched.q[1]))) > 1e-3


def test_refreshed_stack_schedule_under_an_outer_jit():
    """The refreshed-stack baseline is run inside jit(vmap(...)) by the comparison script: its
    window count must come from the concrete times, not from a traced slice of them."""
    stack = clx.Stack(times=jnp.linspace(0.5, 5.0, 20), refresh=clx.Refresh(period=2 * np.pi))
    out = jax.jit(lambda x: x + stack.num_windows(30.0))(jnp.zeros(()))
    assert int(out) == 5 == int(np.floor((30.0 - 0.5) / (2 * np.pi))) + 1


def test_gradient_cl_laws_share_an_abstract_base():
    """FSFB, NoCL and ICL are final classes on one abstract base, with FSFB's gains in FSFB's order."""
    base = clx.controllers.AbstractGradientCL
    fsfb = [(f.name, f.default) for f in dataclasses.fields(clx.controllers.FSFB)]
    for cls in (clx.controllers.NoCL, clx.controllers.ICL):
        assert issubclass(cls, base) and not issubclass(cls, clx.controllers.FSFB)
        fields = [(f.name, f.default) for f in dataclasses.fields(cls) if f.name != "model"]
        expected = [(n, 0.0 if (n == "k_theta" and cls is clx.controllers.NoCL) else d) for n, d in fsfb]
        assert fields == expected
    assert issubclass(clx.controllers.FSFB, base)
    for cls in (clx.systems.TwoLinkVertical, clx.systems.ThreeLinkPlanar):
        assert issubclass(cls, clx.systems.AbstractLagrangianSystem) and not issubclass(cls, clx.systems.LagrangianSystem)
