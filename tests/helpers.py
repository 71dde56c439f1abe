"""Shared test helpers: property checks for any system, augmented closed-loop integration, config refusals."""

import diffrax
import jax
import jax.numpy as jnp
import numpy as np

import clx


def random_states(key, n, count, scale=2.0):
    kq, kv, kx, ka = jax.random.split(key, 4)
    shape = (count, n)
    return (
        scale * jax.random.normal(kq, shape),
        scale * jax.random.normal(kv, shape),
        scale * jax.random.normal(kx, shape),
        scale * jax.random.normal(ka, shape),
    )


def check_system_properties(system, count=64, seed=0, atol=1e-10):
    """SPEC section 1 properties at random states; raises AssertionError on failure."""
    n = system.n
    qs, dqs, xis, accs = random_states(jax.random.PRNGKey(seed), n, count)

    def one(q, dq, xi, a):
        M = system.M(q)
        Mdot = jax.jvp(system.M, (q,), (dq,))[1]  # dM/dt along q' = dq, by autodiff
        C = system.C(q, dq)
        return dict(
            sym=M - M.T,
            eig=jnp.linalg.eigvalsh(M)[0],
            skew=xi @ (Mdot - 2 * C) @ xi,
            mdot=Mdot - (C + C.T),
            switch=system.C(q, dq) @ xi - system.C(q, xi) @ dq,
            linear=system.regressor(q, dq, a) @ system.theta - system.dynamics(q, dq, a),
            sl=system.slotine_li_regressor(q, dq, xi, a) @ system.theta
            - (M @ a + C @ xi + system.G(q) + system.F(xi)),
        )

    out = jax.vmap(one)(qs, dqs, xis, accs)
    np.testing.assert_allclose(out["sym"], 0, atol=atol, err_msg="M not symmetric")
    assert np.all(out["eig"] > 0), "M not positive definite"
    np.testing.assert_allclose(out["skew"], 0, atol=atol, err_msg="xi^T (M' - 2C) xi != 0")
    np.testing.assert_allclose(out["mdot"], 0, atol=atol, err_msg="M' != C + C^T")
    np.testing.assert_allclose(out["switch"], 0, atol=atol, err_msg="C(q,nu) xi != C(q,xi) nu")
    np.testing.assert_allclose(out["linear"], 0, atol=atol, err_msg="Y theta != dynamics")
    np.testing.assert_allclose(out["sl"], 0, atol=atol, err_msg="Slotine-Li regressor wrong")


def all_controllers():
    """The paper's three laws and the three baselines at their default gains, by name."""
    model = clx.systems.TwoLinkPlanar()
    return {
        "FSFB": clx.controllers.FSFB(),
        "OFBGradient": clx.controllers.OFBGradient(),
        "OFBComposite": clx.controllers.OFBComposite(),
        "NoCL": clx.controllers.NoCL(),
        "SlotineLi": clx.controllers.SlotineLi(model=model, k_theta=1.0),
        "ICL": clx.controllers.ICL(model=model),
    }


def default_setup():
    system = clx.systems.TwoLinkPlanar()
    traj = clx.trajectories.SinusoidRamp()
    stack = clx.Stack(times=jnp.linspace(0.5, 5.0, 20))
    return system, traj, stack


def integrate_augmented(system, controller, trajectory, cl, q0, theta_hat0, extra0, extra_rhs, ts, rtol=1e-11, atol=1e-12,
                        ctrl0=None):
    """Integrate the closed loop (with a fixed CL term) together with extra states.

    ``extra_rhs(t, state, extra, tau, des)`` gives the extra states' derivative; it may use the
    plant velocity (it is an analysis route, not a controller). ``ctrl0`` replaces the
    controller's own initial state (default ``controller.init``).
    """
    args = (system, controller, trajectory, cl)
    dq0 = jnp.zeros_like(q0)
    des0 = clx.desired(system, trajectory, 0.0, controller.needs_regressor_rate)
    meas0 = clx.controllers.Measurement(q=q0, dq=dq0 if controller.uses_velocity else None)
    n, p = system.n, system.p
    state0 = clx.ClosedLoopState(
        q=q0, dq=dq0, tau_f=jnp.zeros(n), Y_df=jnp.zeros((n, p)),
        ctrl=controller.init(meas0, des0, theta_hat0) if ctrl0 is None else ctrl0,
    )

    def rhs(t, y, args):
        s, extra = y
        ds, tau, des = clx.closed_loop(t, s, args)
        return ds, extra_rhs(t, s, extra, tau, des)

    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(rhs), diffrax.Tsit5(), 0.0, ts[-1], None, (state0, extra0), args=args,
        saveat=diffrax.SaveAt(ts=ts), stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol),
        max_steps=200_000,
    )
    return sol.ys


def theta_hat_along(controller, system, trajectory, states, ts):
    """The controller's parameter estimate from saved closed-loop states."""

    def one(t, s):
        des = clx.desired(system, trajectory, t, False)
        meas = clx.controllers.Measurement(q=s.q, dq=s.dq if controller.uses_velocity else None)
        return controller.theta_hat(s.ctrl, meas, des)

    return jax.vmap(one)(ts, states)


def some_cl_term(system, trajectory, beta, seed=0):
    """A CL term from the default stack's regressors with arbitrary recorded torques."""
    stack = clx.Stack(times=jnp.linspace(0.5, 5.0, 20))
    Y = clx.stack_regressors(system, trajectory, stack, beta)
    memory = clx.StackMemory.empty(Y)
    U = jax.random.normal(jax.random.PRNGKey(seed), memory.U.shape)
    memory = clx.StackMemory(Y=Y, U=U, rho=memory.rho, recorded=memory.recorded.at[0, :12].set(True))
    return clx.CLTerm.from_memory(memory)


class AbstractEstimateStateLaw(clx.controllers.AbstractController):
    """A test law whose internal state is the estimate itself (``init`` and ``theta_hat`` pass it
    through); the final law supplies the fields, ``uses_velocity``, ``control``, ``error_vector``
    and ``kappa``."""

    def init(self, meas, des, theta_hat0):
        return theta_hat0

    def theta_hat(self, state, meas, des):
        return state


def count_while_loops(jaxpr) -> int:
    """``while`` primitives in a (closed) jaxpr, nested ones included (a diffeqsolve holds a few)."""
    jaxpr = getattr(jaxpr, "jaxpr", jaxpr)
    count = 0
    for eqn in jaxpr.eqns:
        count += eqn.primitive.name == "while"
        for value in eqn.params.values():
            for sub in value if isinstance(value, (tuple, list)) else (value,):
                if isinstance(sub, (jax.extend.core.Jaxpr, jax.extend.core.ClosedJaxpr)):
                    count += count_while_loops(sub)
    return count


def assert_refused(config, path, fragments):
    """``load_config(config)`` refuses with a problem at ``path`` whose message holds every fragment."""
    import pytest

    with pytest.raises(clx.ConfigError) as info:
        clx.load_config(config)
    found = dict(info.value.problems)
    assert path in found, found
    for fragment in fragments:
        assert fragment in found[path], found[path]


def falsify_config() -> dict:
    """A tiny Theorem 1 batch inside (kn01)/(kn02) with a box on q0, theta and kp: what the
    falsification tests search (short horizon, five recording instants, tsit5: a quick compile)."""
    return dict(
        name="falsify-tiny", seed=0, n_samples=2, chunk_size=2, t1=2.5, output=dict(n_save=26, plots=False),
        system=dict(name="two_link_planar"), trajectory=dict(name="sinusoid_ramp"),
        controller=dict(name="fsfb", gains=dict(alpha=2.0, kp={"uniform": [15.0, 25.0]}, kr=20.0, gamma=5.0,
                                                k_theta=1.0, beta=5.0, kn1=0.125, kn2=2.384)),
        stack=dict(times={"linspace": [0.5, 2.0, 5]}),
        sampling=dict(q0={"uniform": [-0.5, 0.5]}, theta_hat0=0.0, theta={"relative_uniform": 0.2}),
        solver=dict(method="tsit5", rtol=1e-8, atol=1e-10),
    )
