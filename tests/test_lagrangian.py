"""Systems from their physics (issue 6): autodiff regressor and Christoffel C, the construction
check, the built-ins TwoLinkVertical and ThreeLinkPlanar, and Monte Carlo runs on them."""

import pathlib
import sys

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

import clx
from clx.experiments._registry import DEFAULT_TRAJECTORY, SYSTEMS, TRAJECTORIES, make_system
from helpers import check_system_properties, random_states

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "examples"))
import my_arm  # noqa: E402

# The documented physical values (docstrings of clx.systems.TwoLinkVertical / ThreeLinkPlanar),
# typed here, not imported: the tests check the code against the documentation.
PELICAN = dict(m=(6.5225, 2.0458), l1=0.26, lc=(0.0983, 0.0229), I=(0.1213, 0.0116), g=9.81, fv=(2.288, 0.175))
PELICAN_THETA_DOC = (0.3353, 0.01218, 0.01267, 11.51, 0.4596, 2.288, 0.175)  # 4 significant digits
THREE_LINK = dict(m=(3.0, 2.0, 1.0), l=(0.5, 0.4, 0.3), lc=(0.25, 0.2, 0.15), I=(0.25, 0.12, 0.06), fv=(2.0, 1.0, 0.5))
THREE_LINK_THETA_DOC = (1.63, 0.4425, 0.0825, 0.4, 0.075, 0.06, 2.0, 1.0, 0.5)


# --- the two-link planar arm written as a user would: physics only ------------------------------
def planar_inertia(q, th):
    c2 = jnp.cos(q[1])
    return jnp.array([[th[0] + 2 * th[2] * c2, th[1] + th[2] * c2], [th[1] + th[2] * c2, th[1] + 0 * c2]])


def planar_friction(dq, th):
    return th[3:5] * dq


def planar(theta=(3.473, 0.196, 0.242, 5.3, 1.1), **kw):
    return clx.systems.LagrangianSystem(inertia=planar_inertia, friction=planar_friction, theta=jnp.asarray(theta), **kw)


@pytest.mark.parametrize("theta", [(3.473, 0.196, 0.242, 5.3, 1.1), (2.0, 0.5, 0.3, 1.0, 2.0)])
def test_autodiff_regressor_equals_hand_written(theta):
    auto, hand = planar(theta), clx.systems.TwoLinkPlanar(theta=jnp.asarray(theta))
    assert auto.n == 2 and auto.p == 5  # n inferred from the inertia function
    qs, dqs, vs, accs = random_states(jax.random.PRNGKey(7), 2, 32, scale=3.0)

    def both(s):
        return jax.jit(jax.vmap(lambda q, dq, v, a: dict(
            Y=s.regressor(q, dq, a), Ysl=s.slotine_li_regressor(q, dq, v, a), M=s.M(q), C=s.C(q, dq),
            G=s.G(q), F=s.F(dq), fd=s.forward_dynamics(q, dq, a))))(qs, dqs, vs, accs)

    a, h = both(auto), both(hand)
    for key in a:
        np.testing.assert_allclose(a[key], h[key], rtol=1e-12, atol=1e-12, err_msg=key)


# --- independent routes for the built-ins --------------------------------------------------------
def kinematic_inertia(com_positions, masses, inertias, q):
    """``M = sum m_i Jv_i^T Jv_i + I_i w_i^T w_i`` from the centres of mass of a planar serial arm."""
    n = q.shape[0]
    M = jnp.zeros((n, n))
    for i, (m, I) in enumerate(zip(masses, inertias)):
        Jv = jax.jacfwd(lambda s, i=i: com_positions(s)[i])(q)
        w = jnp.where(jnp.arange(n) <= i, 1.0, 0.0)  # link i turns with q_1 + ... + q_i
        M = M + m * Jv.T @ Jv + I * jnp.outer(w, w)
    return M


def pelican_coms(q, l1=PELICAN["l1"], lc1=PELICAN["lc"][0], lc2=PELICAN["lc"][1]):
    down = lambda a: jnp.stack([jnp.sin(a), -jnp.cos(a)])  # noqa: E731  (angles from the downward vertical)
    return [lc1 * down(q[0]), l1 * down(q[0]) + lc2 * down(q[0] + q[1])]


def three_link_coms(q, l=THREE_LINK["l"], lc=THREE_LINK["lc"]):
    u = lambda a: jnp.stack([jnp.cos(a), jnp.sin(a)])  # noqa: E731
    a1, a2, a3 = q[0], q[0] + q[1], q[0] + q[1] + q[2]
    return [lc[0] * u(a1), l[0] * u(a1) + lc[1] * u(a2), l[0] * u(a1) + l[1] * u(a2) + lc[2] * u(a3)]


def test_two_link_vertical_from_first_principles():
    system = clx.systems.TwoLinkVertical()
    m, I, g = PELICAN["m"], PELICAN["I"], PELICAN["g"]
    np.testing.assert_allclose(system.theta, PELICAN_THETA_DOC, rtol=5e-4)  # the documented default
    np.testing.assert_allclose(system.theta[5:], PELICAN["fv"], rtol=1e-15)
    qs = jax.random.uniform(jax.random.PRNGKey(1), (16, 2), minval=-4, maxval=4)
    height = lambda s: g * sum(mi * c[1] for mi, c in zip(m, pelican_coms(s)))  # noqa: E731
    both = jax.jit(jax.vmap(lambda q: (system.M(q), kinematic_inertia(pelican_coms, m, I, q), system.G(q), jax.grad(height)(q))))
    M, M_ref, G, G_ref = both(qs)
    np.testing.assert_allclose(M, M_ref, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(G, G_ref, rtol=1e-12, atol=1e-12)
    # hanging straight down is an equilibrium, horizontal is not
    np.testing.assert_allclose(system.G(jnp.zeros(2)), 0.0, atol=1e-15)
    assert float(system.G(jnp.array([np.pi / 2, 0.0]))[0]) == pytest.approx(system.theta[3] + system.theta[4])


def test_three_link_planar_from_first_principles():
    system = clx.systems.ThreeLinkPlanar()
    d = THREE_LINK
    np.testing.assert_allclose(system.theta, THREE_LINK_THETA_DOC, rtol=1e-12)  # the documented default
    np.testing.assert_allclose(clx.systems.three_link_lumped(**d), THREE_LINK_THETA_DOC, rtol=1e-12)
    qs = jax.random.uniform(jax.random.PRNGKey(2), (16, 3), minval=-4, maxval=4)
    M, M_ref = jax.jit(jax.vmap(lambda q: (system.M(q), kinematic_inertia(three_link_coms, d["m"], d["I"], q))))(qs)
    np.testing.assert_allclose(M, M_ref, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(system.G(qs[0]), 0.0)
    np.testing.assert_allclose(system.F(jnp.array([1.0, -2.0, 3.0])), [2.0, -2.0, 1.5])


@pytest.mark.parametrize("name", ["two_link_vertical", "three_link_planar", "my_arm"])
def test_dynamics_equal_euler_lagrange_equations(name):
    """``M ddq + C dq + G + F`` against ``d/dt dL/d(dq) - dL/dq + F`` with ``L = T - P`` by autodiff
    (no Christoffel symbols on this route)."""
    system = my_arm.make_arm() if name == "my_arm" else make_system(name)
    L = lambda q, dq: 0.5 * dq @ system.M(q) @ dq - system.potential_energy(q, system.theta)  # noqa: E731
    qs, dqs, _, accs = random_states(jax.random.PRNGKey(4), system.n, 16, scale=1.0)

    def routes(q, dq, a):
        p_q = jax.jacfwd(jax.grad(L, argnums=1), argnums=0)(q, dq)  # d^2 L / d(dq) dq
        p_dq = jax.hessian(L, argnums=1)(q, dq)
        tau = p_dq @ a + p_q @ dq - jax.grad(L, argnums=0)(q, dq) + system.F(dq)
        return tau, system.dynamics(q, dq, a), system.regressor(q, dq, a) @ system.theta

    tau, dyn, Ytheta = jax.jit(jax.vmap(routes))(qs, dqs, accs)
    np.testing.assert_allclose(dyn, tau, rtol=1e-11, atol=1e-11)
    np.testing.assert_allclose(Ytheta, tau, rtol=1e-11, atol=1e-11)


@pytest.mark.parametrize("name", ["two_link_vertical", "three_link_planar", "my_arm"])
def test_properties_hold(name):
    system = my_arm.make_arm() if name == "my_arm" else make_system(name)
    check_system_properties(system)
    check_system_properties(eqx.tree_at(lambda s: s.theta, system, 1.1 * system.theta), seed=1)


# --- the construction check refuses what the adaptive laws cannot handle ---------------------------
def test_nonlinear_inertia_is_refused():
    def inertia(q, th):
        return planar_inertia(q, th.at[0].set(th[0] ** 2))

    with pytest.raises(ValueError, match=r"'linear in theta' fails for the inertia M\(q; theta\) at q = \["):
        clx.systems.LagrangianSystem(inertia=inertia, friction=planar_friction, theta=jnp.array([3.0, 0.2, 0.2, 5.0, 1.0]))


def test_affine_inertia_is_refused():
    """``M = M(q; theta) + M0``: not ``Y theta``, although the second derivative in theta is zero."""
    with pytest.raises(ValueError, match="'linear in theta' fails for the inertia"):
        clx.systems.LagrangianSystem(inertia=lambda q, th: planar_inertia(q, th) + jnp.eye(2), theta=jnp.ones(5) * 2)


def test_nonlinear_potential_and_friction_are_refused():
    base = dict(inertia=planar_inertia, theta=jnp.array([3.473, 0.196, 0.242, 5.3, 1.1]))
    with pytest.raises(ValueError, match=r"'linear in theta' fails for the gravity G"):
        clx.systems.LagrangianSystem(**base, potential=lambda q, th: th[3] * th[4] * jnp.cos(q[0]))
    with pytest.raises(ValueError, match=r"'linear in theta' fails for the friction F\(dq; theta\) at dq = "):
        clx.systems.LagrangianSystem(**base, friction=lambda dq, th: th[3:5] * jnp.tanh(th[3:5] * dq))
    # a theta-free constant in the potential is harmless (G is unchanged)
    clx.systems.LagrangianSystem(**base, potential=lambda q, th: th[3] * jnp.cos(q[0]) + 7.0)


def test_non_symmetric_inertia_is_refused():
    def inertia(q, th):
        return planar_inertia(q, th).at[0, 1].add(th[2] * jnp.sin(q[1]))

    with pytest.raises(ValueError, match=r"LagrangianSystem refused: property 'M symmetric' fails at q = \[.*theta = \["):
        clx.systems.LagrangianSystem(inertia=inertia, theta=jnp.array([3.473, 0.196, 0.242, 5.3, 1.1]))


def test_indefinite_inertia_is_refused():
    theta = np.array(clx.systems.TwoLinkVertical().theta)
    theta[2] = -theta[2]
    with pytest.raises(ValueError, match="TwoLinkVertical refused: property 'M positive definite' fails at q = "):
        clx.systems.TwoLinkVertical(theta=theta)
    clx.systems.TwoLinkVertical(theta=theta, check=False)  # the check can be switched off


def test_wrong_coriolis_is_refused():
    class BadC(clx.systems.LagrangianSystem):
        def C(self, q, dq):
            return 2.0 * super().C(q, dq)  # (a transposed C would pass: xi^T C xi = xi^T C^T xi)

    with pytest.raises(ValueError, match=r"property 'skew symmetry xi\^T \(M' - 2C\) xi = 0' fails at q = "):
        BadC(inertia=planar_inertia, theta=jnp.array([3.473, 0.196, 0.242, 5.3, 1.1]))

    class TransposedC(clx.systems.LagrangianSystem):
        def C(self, q, dq):  # passes the skew-symmetry property and M' = C + C^T
            return super().C(q, dq).T

    with pytest.raises(ValueError, match=r"TransposedC refused: property 'C\(q, dq\) dq = .*\(Euler-Lagrange\) fails at q = "):
        TransposedC(inertia=planar_inertia, theta=jnp.array([3.473, 0.196, 0.242, 5.3, 1.1]))

    class TransposedHandC(clx.systems.TwoLinkPlanar):
        def C(self, q, dq):
            return super().C(q, dq).T

    with pytest.raises(ValueError, match="TransposedHandC refused"):  # hand-written: Y theta != dynamics first
        clx.systems.check(TransposedHandC())


def test_check_of_hand_written_systems():
    assert clx.systems.check(clx.systems.TwoLinkPlanar()) is not None

    class BadY(clx.systems.TwoLinkPlanar):
        def slotine_li_regressor(self, q, dq, v, a):
            return super().slotine_li_regressor(q, dq, v, a).at[:, 3].set(0.0)

    with pytest.raises(ValueError, match="BadY refused: property 'linear in theta' fails"):
        clx.systems.check(BadY())


def test_wrong_shapes_are_refused():
    with pytest.raises(ValueError, match=r"inertia\(q, theta\) must return shape \(3, 3\)"):
        clx.systems.LagrangianSystem(inertia=planar_inertia, theta=jnp.ones(5), n=3)
    with pytest.raises(ValueError, match=r"friction\(dq, theta\) must return shape \(2,\)"):
        clx.systems.LagrangianSystem(inertia=planar_inertia, friction=lambda dq, th: th * 0, theta=jnp.ones(5))
    with pytest.raises(ValueError, match="could not infer the degrees of freedom"):
        clx.systems.LagrangianSystem(inertia=lambda q, th: jnp.eye(2)[None] * th[0], theta=jnp.ones(5))
    with pytest.raises(ValueError, match="9 entries"):
        clx.systems.ThreeLinkPlanar(theta=jnp.ones(7))


# --- batches over plant parameters ----------------------------------------------------------------
def test_vmap_over_theta():
    thetas = clx.systems.TwoLinkVertical().theta * (1 + 0.1 * jax.random.uniform(jax.random.PRNGKey(5), (3, 7), minval=-1))
    q, dq, a = jnp.array([0.3, -0.8]), jnp.array([1.0, 0.5]), jnp.array([-0.2, 2.0])

    def physics(th):  # constructed inside vmap: theta is traced, the check is skipped
        s = clx.systems.TwoLinkVertical(theta=th)
        return s.M(q), s.forward_dynamics(q, dq, s.dynamics(q, dq, a)), s.regressor(q, dq, a) @ th

    M, acc, tau = jax.jit(jax.vmap(physics))(thetas)
    batched = eqx.tree_at(lambda s: s.theta, clx.systems.TwoLinkVertical(), thetas)  # what the engine does
    tau_tree = eqx.filter_vmap(lambda s: s.dynamics(q, dq, a))(batched)
    for k, th in enumerate(thetas):
        s = clx.systems.TwoLinkVertical(theta=th)
        np.testing.assert_allclose(M[k], s.M(q), rtol=1e-14)
        np.testing.assert_allclose(tau[k], s.dynamics(q, dq, a), rtol=1e-12)
        np.testing.assert_allclose(tau_tree[k], s.dynamics(q, dq, a), rtol=1e-12)
        np.testing.assert_allclose(acc[k], a, rtol=1e-10)
    # built under jit, with concrete default values
    out = jax.jit(lambda x: clx.systems.ThreeLinkPlanar().M(x))(jnp.zeros(3))
    np.testing.assert_allclose(out, clx.systems.ThreeLinkPlanar().M(jnp.zeros(3)))


@pytest.mark.parametrize("name", ["two_link_vertical", "three_link_planar"])
def test_builtin_defaults(name):
    """Registered; default trajectory satisfies Assumption 1 and identifies theta on the configs'
    stack; M stays positive definite over the configs' +-20 % plant sampling."""
    system = SYSTEMS[name]()
    tname, kwargs = DEFAULT_TRAJECTORY[name]
    traj = TRAJECTORIES[tname](**kwargs)
    qd, dqd = traj.derivatives(0.0, 1)
    assert qd.shape == (system.n,)
    np.testing.assert_allclose(dqd, 0.0, atol=1e-15)
    lam = float(clx.stack_lambda_min(system, traj, clx.Stack(times=jnp.linspace(0.5, 5.0, 20)), 5.0))
    assert lam > 0.5, lam
    rng = np.random.default_rng(0)
    thetas = system.theta * (1 + rng.uniform(-0.2, 0.2, (200, system.p)))
    qs = rng.uniform(-np.pi, np.pi, (1000, system.n))
    eig = jax.jit(jax.vmap(jax.vmap(lambda th, q: jnp.linalg.eigvalsh(system.mass_matrix(q, th))[0], (None, 0)), (0, None)))
    assert float(eig(jnp.asarray(thetas), jnp.asarray(qs)).min()) > 0


# --- Monte Carlo configs at small size --------------------------------------------------------------
SMALL = ["n_samples=4", "chunk_size=4", "t1=3.0", "output.plots=false", "output.n_save=16"]


def _assert_ok(folder, n):
    table = pd.read_parquet(pathlib.Path(folder) / "summary.parquet")
    assert len(table) == 4
    assert (table["status"] == "ok").all(), table["status"].tolist()
    assert (table["lambda_min_stack"] > 0).all()
    assert sum(c.startswith("q0_") for c in table.columns) == n
    assert (table["e_final"] < 0.2).all(), table["e_final"].tolist()  # from |e(0)| up to 0.5 sqrt(n) rad


@pytest.mark.parametrize(
    "config,n",  # ~26 s and longer each: behind slow to keep the default run under 10 minutes on 2 cores
    [pytest.param("two_link_vertical.yaml", 2, marks=pytest.mark.slow), pytest.param("three_link_planar.yaml", 3, marks=pytest.mark.slow)],
)
def test_montecarlo_config_runs(config, n, tmp_path):
    folder = clx.run_experiment(ROOT / "configs" / config, tmp_path / "out", overrides=SMALL, progress=False)
    _assert_ok(folder, n)


@pytest.mark.slow  # long: the default run stays under 10 minutes on 2 cores
def test_user_arm_from_a_file_runs_through_clx_run(tmp_path):
    from click.testing import CliRunner

    from clx.cli._main import main

    args = ["run", str(ROOT / "examples" / "my_arm.yaml"), "--out", str(tmp_path / "out"), "--no-progress"]
    result = CliRunner().invoke(main, args + [a for s in SMALL for a in ("--set", s)])
    assert result.exit_code == 0, result.output
    _assert_ok(tmp_path / "out", 2)
