import jax
import jax.numpy as jnp
import numpy as np
import pytest

import clx
from helpers import default_setup


def test_fitted_rate_recovers_a_known_exponential():
    ts = jnp.linspace(0.0, 10.0, 101)
    x = 3.0 * jnp.exp(-0.7 * ts)
    assert float(clx.fitted_rate(ts, x)) == pytest.approx(0.7, rel=1e-10)


def test_fitted_rate_ignores_noise_floor_and_nan():
    ts = jnp.linspace(0.0, 10.0, 101)
    x = jnp.where(ts < 5.0, jnp.exp(-2.0 * ts), 0.0).at[3].set(jnp.nan)
    assert float(clx.fitted_rate(ts, x)) == pytest.approx(2.0, rel=1e-10)
    assert np.isnan(float(clx.fitted_rate(ts, jnp.full(101, jnp.nan))))


def test_certified_rate_against_brute_force():
    ts = jnp.linspace(0.0, 5.0, 51)
    y = (1.0 + 0.5 * jnp.sin(3 * ts)) * jnp.exp(-0.4 * ts)
    kappa = 2.0
    c = float(clx.certified_rate(ts, y, kappa))
    # brute force: the largest c on a fine grid for which the bound holds at every saved time
    grid = np.linspace(-1, 2, 300001)
    holds = [np.all(np.asarray(y) <= kappa * float(y[0]) * np.exp(-g * np.asarray(ts)) * (1 + 1e-12)) for g in grid[::1000]]
    best = grid[::1000][np.flatnonzero(holds)].max()
    assert best <= c + 1e-12 and c - best < 0.011
    assert np.all(np.asarray(y) <= kappa * float(y[0]) * np.exp(-c * np.asarray(ts)) * (1 + 1e-12))


def test_certified_rate_negative_when_overshoot_exceeds_kappa():
    ts = jnp.linspace(0.0, 5.0, 51)
    y = jnp.exp(-0.1 * ts).at[1].set(5.0)
    assert float(clx.certified_rate(ts, y, 2.0)) < 0


def test_theorem_constant_from_definition():
    system, _, _ = default_setup()
    ctrl = clx.controllers.FSFB(kp=20.0, gamma=5.0)
    m1, m2 = clx.systems.inertia_bounds(system)
    lam1 = 0.5 * min(20.0, m1, 1 / 5.0)
    lam2 = 0.5 * max(20.0, m2, 1 / 5.0)
    assert clx.theorem_constant(system, ctrl) == pytest.approx(np.sqrt(lam2 / lam1), rel=1e-12)


def test_inertia_bounds_batched_equals_single():
    system, _, _ = default_setup()
    thetas = jnp.array([[3.473, 0.196, 0.242, 5.3, 1.1], [3.0, 0.3, 0.2, 5.0, 1.0]])
    m1s, m2s = clx.systems.inertia_bounds(system, num=4096, thetas=thetas)
    for i in range(2):
        m1, m2 = clx.systems.inertia_bounds(clx.systems.TwoLinkPlanar(theta=thetas[i]), num=4096)
        assert m1s[i] == pytest.approx(m1, rel=1e-12) and m2s[i] == pytest.approx(m2, rel=1e-12)


@pytest.mark.slow  # one more program (~20 s) for a composition smoke check: the default run stays under 10 minutes
def test_metrics_vmap_over_a_batch():
    system, traj, stack = default_setup()
    ctrl = clx.controllers.FSFB()
    kappa = clx.theorem_constant(system, ctrl)

    def one(q0):
        sol = clx.simulate(system, ctrl, traj, stack, q0=q0, theta_hat0=jnp.zeros(5), t1=4.0, n_save=41)
        return clx.run_metrics(sol.ts, jnp.linalg.norm(sol.e, axis=1), jnp.linalg.norm(sol.theta_tilde, axis=1),
                               sol.y_norm, kappa, sol.status)

    out = jax.vmap(one)(jnp.array([[0.3, -0.3], [0.1, 0.1]]))
    assert set(out) == {"e_final", "theta_tilde_final", "rate_e", "rate_theta", "rate_y", "certified_rate"}
    assert np.all(np.isfinite(np.asarray(out["rate_e"])))


@pytest.fixture(scope="module")
def long_run():
    """One long OFB-gradient run (t1 = 40), shared by the fixed-point tests (one compile)."""
    system, traj, stack = default_setup()
    ctrl = clx.controllers.OFBGradient()
    sol = clx.simulate(system, ctrl, traj, stack, q0=jnp.array([0.3, -0.3]), theta_hat0=jnp.zeros(5), t1=40.0,
                       n_save=201, rtol=1e-9, atol=1e-11, save_state=True)
    assert int(sol.status) == 0
    return system, traj, stack, ctrl, sol


def test_stack_floor_predicts_where_the_estimate_settles(long_run):
    """Two routes to the parameter floor: the simulated estimate at a long horizon vs the fixed
    point A^{-1} b computed from the recorded stack alone."""
    system, _, _, _, sol = long_run
    pred = clx.stack_fixed_point(sol.stack_Y, sol.stack_U, sol.stack_recorded)
    np.testing.assert_allclose(sol.theta_hat[-1], pred, rtol=1e-4, atol=1e-5)
    floor = float(clx.stack_floor(sol.stack_Y, sol.stack_U, sol.stack_recorded, system.theta))
    assert floor == pytest.approx(float(jnp.linalg.norm(sol.theta_tilde[-1])), rel=1e-3)
    # with U_i replaced by the exact Y_i theta the floor vanishes
    exact = jnp.einsum("wnij,j->wni", sol.stack_Y, system.theta)
    assert float(clx.stack_floor(sol.stack_Y, exact, sol.stack_recorded, system.theta)) < 1e-10


# --- corrected claims (SPEC section 7) -------------------------------------------------------


def test_certified_rate_after_equals_the_bound_on_the_shifted_tail():
    ts = jnp.linspace(0.0, 10.0, 101)
    y = (1.0 + 0.5 * jnp.sin(3 * ts)) * jnp.exp(-0.4 * ts)
    kappa = 2.0
    assert float(clx.certified_rate_after(ts, y, kappa, 0.0)) == float(clx.certified_rate(ts, y, kappa))
    # restart at t = 3.05: the first saved time >= 3.05 is 3.1 (index 31); the tail, re-timed from 0
    tail = float(clx.certified_rate(ts[31:] - ts[31], y[31:], kappa))
    assert float(clx.certified_rate_after(ts, y, kappa, 3.05)) == pytest.approx(tail, rel=1e-12)
    # values before the restart do not matter, even non-finite ones
    y_bad = y.at[:31].set(jnp.nan)
    assert float(clx.certified_rate_after(ts, y_bad, kappa, 3.05)) == pytest.approx(tail, rel=1e-12)
    assert np.isnan(float(clx.certified_rate_after(ts, y, kappa, 11.0)))


def _numpy_ultimate_bound(Y, U, recorded, theta):
    """Independent route: the active window by hand, explicit norms per entry."""
    Y, U, recorded = np.asarray(Y), np.asarray(U), np.asarray(recorded)
    complete = [w for w in range(Y.shape[0]) if recorded[w].all()]
    a = complete[-1] if complete else 0
    idx = np.flatnonzero(recorded[a])
    A = sum(Y[a, i].T @ Y[a, i] for i in idx)
    total = sum(np.linalg.norm(Y[a, i], 2) * np.linalg.norm(U[a, i] - Y[a, i] @ np.asarray(theta)) for i in idx)
    theta_star = np.linalg.solve(A, sum(Y[a, i].T @ U[a, i] for i in idx))
    return np.linalg.norm(np.linalg.inv(A), 2) * total, theta_star


def test_ultimate_bound_against_numpy_on_a_two_window_stack():
    k1, k2 = jax.random.split(jax.random.PRNGKey(0))
    Y = jax.random.normal(k1, (2, 8, 2, 5))
    theta = jnp.array([3.473, 0.196, 0.242, 5.3, 1.1])
    U = jnp.einsum("wnij,j->wni", Y, theta) + 0.1 * jax.random.normal(k2, (2, 8, 2))
    for recorded in (jnp.ones((2, 8), bool), jnp.ones((2, 8), bool).at[1, 5].set(False),
                     jnp.zeros((2, 8), bool).at[0, :6].set(True)):
        ref, theta_star = _numpy_ultimate_bound(Y, U, recorded, theta)
        assert float(clx.ultimate_bound(Y, U, recorded, theta)) == pytest.approx(ref, rel=1e-10)
        np.testing.assert_allclose(clx.stack_fixed_point(Y, U, recorded), theta_star, rtol=1e-10)
        assert np.linalg.norm(np.asarray(theta) - theta_star) <= ref
    assert np.isnan(float(clx.ultimate_bound(Y, U, jnp.zeros((2, 8), bool).at[0, 0].set(True), theta)))


def _corrected(long_run, stack_U=None, t_complete=None):
    system, traj, stack, ctrl, sol = long_run
    U = sol.stack_U if stack_U is None else stack_U
    theta_star = clx.stack_fixed_point(sol.stack_Y, U, sol.stack_recorded)
    y_star = clx.error_norm_about(ctrl, system, traj, sol.ts, sol.state, theta_star)
    kappa = clx.theorem_constant(system, ctrl)
    t_c = float(stack.times[-1]) if t_complete is None else t_complete
    return clx.corrected_claim_metrics(sol.ts, sol.theta_hat, y_star, sol.stack_Y, U, sol.stack_recorded,
                                       system.theta, kappa, t_c, sol.status), y_star, theta_star, kappa


def test_estimate_converges_to_the_analytic_fixed_point(long_run):
    """theta_hat(t1 = 40) from the ODE vs theta* = A^{-1} b solved from the recorded stack.
    Tolerance: |theta_hat(t1) - theta*| <= 2e-4 (3e-5 of |theta*|) and <= 1e-2 |theta - theta*|:
    the estimate sits at theta*, not at theta. (Measured: 2.0e-5 against a floor of 0.097.)"""
    system, _, _, _, sol = long_run
    m, _, theta_star, _ = _corrected(long_run)
    dist = float(m["theta_star_error_final"])
    assert dist == pytest.approx(float(jnp.linalg.norm(sol.theta_hat[-1] - theta_star)), rel=1e-12)
    assert dist <= 2e-4 and dist <= 1e-2 * float(m["theta_star_floor"])
    assert float(m["theta_star_floor"]) > 1e-2  # the fixed stack's floor is real here
    assert np.isfinite(float(m["rate_theta_star"]))


def test_ultimate_bound_holds_on_a_run_and_fails_with_a_wrong_omega(long_run):
    system, _, _, _, sol = long_run
    m, _, _, _ = _corrected(long_run)
    ref, _ = _numpy_ultimate_bound(sol.stack_Y, sol.stack_U, sol.stack_recorded, system.theta)
    assert float(m["ultimate_bound"]) == pytest.approx(ref, rel=1e-10)
    assert bool(m["ultimate_bound_holds"])
    assert float(m["floor_final"]) <= float(m["ultimate_bound"])
    # Omega_i shrunk 1000-fold (U_i = Y_i theta + Omega_i / 1000): the bound no longer covers the
    # estimate's measured distance from theta
    Y_theta = jnp.einsum("wnij,j->wni", sol.stack_Y, system.theta)
    wrong = Y_theta + 1e-3 * clx.stack_residuals(sol.stack_Y, sol.stack_U, system.theta)
    m_wrong, _, _, _ = _corrected(long_run, stack_U=wrong)
    assert not bool(m_wrong["ultimate_bound_holds"])
    assert float(m_wrong["ultimate_bound"]) < float(m["floor_final"])


def test_error_vector_about_theta_star_two_routes_and_the_certified_rate(long_run):
    system, _, stack, _, sol = long_run
    m, y_star, theta_star, kappa = _corrected(long_run)
    # exact route (saved states) vs the subtraction route (y_norm and theta_tilde only)
    y_sub = clx.shifted_error_norm(sol.y_norm, sol.theta_tilde, sol.theta_hat, theta_star)
    np.testing.assert_allclose(y_sub, y_star, rtol=1e-9)
    # about theta itself the exact route gives the saved y_norm back
    _, _, _, ctrl, _ = long_run
    np.testing.assert_allclose(clx.error_norm_about(ctrl, system, long_run[1], sol.ts, sol.state, system.theta),
                               sol.y_norm, rtol=1e-12)
    # the certified rate after the stack completes, by hand in numpy
    ts, y = np.asarray(sol.ts), np.asarray(y_star)
    i0 = int(np.argmax(ts >= float(stack.times[-1])))
    later = np.arange(ts.size) > i0
    by_hand = np.min((np.log(kappa * y[i0]) - np.log(y[later])) / (ts[later] - ts[i0]))
    assert float(m["certified_rate_star"]) == pytest.approx(by_hand, rel=1e-10)


def test_corrected_metrics_are_traceable_and_nan_for_a_failed_run(long_run):
    system, _, stack, _, sol = long_run
    _, y_star, _, kappa = _corrected(long_run)
    args = (sol.ts, sol.theta_hat, y_star, sol.stack_Y, sol.stack_U, sol.stack_recorded, system.theta, kappa,
            float(stack.times[-1]))
    eager = clx.corrected_claim_metrics(*args, jnp.int32(0))
    jitted = jax.jit(clx.corrected_claim_metrics)(*args, jnp.int32(0))
    for key in eager:
        # Same formulas, other rounding (XLA fuses the jitted ones, and how depends on the CPU): theta*
        # is O(1), so |theta_hat - theta*| ~ 1e-5 carries a relative rounding error ~ eps / 1e-5 ~ 1e-11,
        # and so do the rates fitted to its logarithm (2.4e-11 seen on an AMD EPYC VM).
        rtol = 1e-9 if "rate" in key else 1e-12
        np.testing.assert_allclose(jitted[key], eager[key], rtol=rtol, atol=1e-13, err_msg=key)
    failed = jax.jit(clx.corrected_claim_metrics)(*args, jnp.int32(2))
    assert np.isnan(float(failed["theta_star_error_final"])) and np.isnan(float(failed["certified_rate_star"]))
    assert not bool(failed["ultimate_bound_holds"])
