import jax
import jax.numpy as jnp
import numpy as np
import pytest

import clx
from helpers import default_setup

CONTROLLERS = [clx.controllers.FSFB, clx.controllers.OFBGradient, clx.controllers.OFBComposite]


# FSFB in the default run; the OFB laws' vmap checks are long and behind slow
@pytest.mark.parametrize("make", [CONTROLLERS[0]] + [pytest.param(c, marks=pytest.mark.slow) for c in CONTROLLERS[1:]])
def test_vmap_equals_single_runs(make):
    system, traj, stack = default_setup()
    ctrl = make()
    q0s = jax.random.uniform(jax.random.PRNGKey(0), (4, 2), minval=-0.6, maxval=0.6)
    run = lambda q0: clx.simulate(system, ctrl, traj, stack, q0=q0, theta_hat0=jnp.zeros(5), t1=6.0, n_save=31)
    batched = jax.vmap(run)(q0s)
    for i in range(4):
        single = run(q0s[i])
        # XLA vectorises the batched arithmetic differently (fused, reordered), so the runs agree
        # to rounding amplified by the adaptive step sequence, not bit for bit.
        for name in ("q", "theta_hat", "tau", "y_norm"):
            ref = np.asarray(getattr(single, name))
            np.testing.assert_allclose(getattr(batched, name)[i], ref, rtol=1e-9, atol=1e-10 * np.abs(ref).max())
        assert int(batched.status[i]) == int(single.status)
    # and differently-started runs really differ
    assert float(jnp.max(jnp.abs(batched.q[0] - batched.q[1]))) > 1e-3


@pytest.mark.slow  # behind slow with the vmap check above, whose batched program it runs (the same shapes)
def test_same_inputs_give_bit_identical_outputs():
    system, traj, stack = default_setup()
    run = jax.vmap(lambda q0: clx.simulate(system, clx.controllers.OFBComposite(), traj, stack, q0=q0,
                                           theta_hat0=jnp.zeros(5), t1=6.0, n_save=31))
    q0s = jnp.array([[0.1, 0.2], [-0.3, 0.4], [0.5, -0.1], [0.0, 0.3]])
    a, b = run(q0s), run(q0s)
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.slow  # ~30 s: behind slow to keep the default run under 10 minutes on 2 cores (.ci/run runs it)
def test_vmap_over_plant_parameters_and_gains():
    _, traj, stack = default_setup()
    thetas = jnp.array([[3.473, 0.196, 0.242, 5.3, 1.1], [3.0, 0.25, 0.2, 4.0, 1.5]])
    kps = jnp.array([10.0, 30.0])
    run = lambda th, kp: clx.simulate(clx.systems.TwoLinkPlanar(theta=th), clx.controllers.FSFB(kp=kp), traj, stack,
                                      q0=jnp.array([0.2, -0.2]), theta_hat0=jnp.zeros(5), t1=4.0, n_save=11)
    batched = jax.vmap(run)(thetas, kps)
    single = run(thetas[1], kps[1])
    np.testing.assert_allclose(batched.theta_tilde[1], single.theta_tilde, rtol=1e-9, atol=1e-11)
    np.testing.assert_allclose(batched.theta_tilde[1, 0], thetas[1], rtol=1e-14)


def test_absurd_gain_gives_max_steps_not_an_exception():
    system, traj, stack = default_setup()
    sol = clx.simulate(system, clx.controllers.FSFB(kp=1e9, kr=1e9), traj, stack, q0=jnp.array([0.3, -0.3]),
                       theta_hat0=jnp.zeros(5), t1=5.0, max_steps=300)
    assert clx.STATUS_NAMES[int(sol.status)] == "max_steps"
    assert float(sol.t_end) < 5.0
    assert bool(jnp.all(jnp.isnan(sol.q[sol.ts > sol.t_end])))


@pytest.mark.slow  # the batched and single programs of the OFBGradient vmap check above (the same shapes)
def test_huge_initial_error_diverges_and_spares_the_batch():
    system, traj, stack = default_setup()
    ctrl = clx.controllers.OFBGradient()
    q0s = jnp.array([[0.3, -0.3], [1e7, -1e7], [0.1, 0.2], [-0.2, 0.4]])
    run = lambda q0: clx.simulate(system, ctrl, traj, stack, q0=q0, theta_hat0=jnp.zeros(5), t1=6.0, n_save=31)
    batched = jax.vmap(run)(q0s)
    assert [clx.STATUS_NAMES[int(s)] for s in batched.status] == ["ok", "diverged", "ok", "ok"]
    for i in (0, 2, 3):
        np.testing.assert_allclose(batched.q[i], run(q0s[i]).q, rtol=1e-9, atol=1e-11)


@pytest.mark.slow  # ~20-40 s: behind slow to keep the default run under 10 minutes (.ci/run runs it)
def test_divergence_bound_is_configurable():
    system, traj, stack = default_setup()
    kw = dict(q0=jnp.array([0.3, -0.3]), theta_hat0=jnp.zeros(5), t1=3.0, n_save=5)  # the gains check's first program
    assert int(clx.simulate(system, clx.controllers.FSFB(), traj, stack, **kw).status) == 0
    sol = clx.simulate(system, clx.controllers.FSFB(), traj, stack, divergence_bound=5.0, **kw)
    assert clx.STATUS_NAMES[int(sol.status)] == "diverged"


@pytest.mark.slow  # long: the default run stays under 10 minutes on 2 cores
def test_gradient_of_final_error_wrt_gain_matches_finite_difference():
    system, traj, stack = default_setup()

    def loss(kp):
        sol = clx.simulate(system, clx.controllers.FSFB(kp=kp), traj, stack, q0=jnp.array([0.3, -0.3]),
                           theta_hat0=jnp.zeros(5), t1=3.0, n_save=4, rtol=1e-10, atol=1e-12)
        return jnp.sum(sol.e[-1] ** 2) + jnp.sum(sol.theta_tilde[-1] ** 2)

    g = jax.grad(loss)(20.0)
    h = 1e-3
    fd = (loss(20.0 + h) - loss(20.0 - h)) / (2 * h)
    assert np.isfinite(float(g)) and abs(float(g)) > 0
    assert float(g) == pytest.approx(float(fd), rel=1e-4)


def test_default_q_dot_is_zero_and_violation_is_labelled():
    system, traj, stack = default_setup()
    kw = dict(q0=jnp.array([0.3, -0.3]), theta_hat0=jnp.zeros(5), t1=1.0, n_save=3)
    assert bool(clx.simulate(system, clx.controllers.FSFB(), traj, stack, **kw).assumption1)
    sol = clx.simulate(system, clx.controllers.FSFB(), traj, stack, dq0=jnp.array([0.5, 0.0]), **kw)
    assert not bool(sol.assumption1)
    np.testing.assert_allclose(sol.dq[0], [0.5, 0.0])


def test_trace_time_errors():
    system, traj, stack = default_setup()
    with pytest.raises(ValueError, match="q0"):
        clx.simulate(system, clx.controllers.FSFB(), traj, stack, q0=jnp.zeros(3), theta_hat0=jnp.zeros(5), t1=1.0)
    with pytest.raises(ValueError, match="kp"):
        clx.controllers.FSFB(kp=-1.0)
    with pytest.raises(ValueError, match="gamma"):
        clx.simulate(system, clx.controllers.FSFB(gamma=jnp.ones(4)), traj, stack, q0=jnp.zeros(2),
                     theta_hat0=jnp.zeros(5), t1=1.0)
    with pytest.raises(TypeError, match="kpp"):
        clx.controllers.FSFB(kpp=1.0)
    with pytest.raises(TypeError, match="alpha"):
        clx.controllers.OFBGradient(alpha=1.0)  # FSFB's gain: not used by the OFB law


@pytest.mark.slow  # ~20-40 s: behind slow to keep the default run under 10 minutes (.ci/run runs it)
def test_vector_and_matrix_gains_equal_scalar_ones():
    system, traj, stack = default_setup()
    kw = dict(q0=jnp.array([0.3, -0.3]), theta_hat0=jnp.zeros(5), t1=3.0, n_save=5)
    a = clx.simulate(system, clx.controllers.FSFB(kp=20.0, gamma=5.0), traj, stack, **kw)
    b = clx.simulate(system, clx.controllers.FSFB(kp=jnp.full(2, 20.0), gamma=5.0 * jnp.eye(5)), traj, stack, **kw)
    np.testing.assert_allclose(a.theta_hat, b.theta_hat, rtol=1e-12, atol=1e-13)


def test_the_scan_carry_anchor_leaves_every_value_unchanged():
    """``_depending_on`` only adds a dependency (so that the segment scan's carry starts batched
    under vmap): the values are the carry's own, bit for bit, whatever the inputs hold, NaN and inf
    included, batched or not."""
    from clx.simulation._simulate import _depending_on

    carry = (jnp.array([1.5, -2.0, 3.0]), jnp.int32(7), jnp.zeros((2, 2)))
    inputs = (jnp.array([jnp.nan, 1.0]), jnp.array(jnp.inf), None, "static")
    for x, y in zip(jax.tree_util.tree_leaves(_depending_on(inputs, carry)), jax.tree_util.tree_leaves(carry)):
        assert x.dtype == y.dtype
        np.testing.assert_array_equal(x, y)
    batch = jnp.array([[jnp.nan, 0.0], [1.0, -jnp.inf]])
    out = jax.vmap(lambda b: _depending_on((b,), carry))(batch)
    for x, y in zip(jax.tree_util.tree_leaves(out), jax.tree_util.tree_leaves(carry)):
        np.testing.assert_array_equal(x, jnp.broadcast_to(y, (2,) + y.shape))
