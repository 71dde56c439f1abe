"""The structured solvers (IMEXKenCarp, ETDRK4) and the Rosenbrock solver (Rodas5): order of convergence on a problem with a known
solution, phi functions against a matrix exponential, agreement with Tsit5 on every controller,
the stiff cases, vmap against single runs, gradients against finite differences."""

from typing import ClassVar

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import clx
from helpers import AbstractEstimateStateLaw, all_controllers, default_setup

G = jnp.array([[2.0, 0.3, 0.0], [0.3, 1.0, 0.1], [0.0, 0.1, 0.5]])
A = jnp.array([[5.0, 1.0, 0.0], [1.0, 2.0, 0.5], [0.0, 0.5, 1.0]])
L = -G @ A  # "k_theta = 1": the operator the solvers take exactly / implicitly


def _exact(t):
    return dict(v=jnp.array([jnp.sin(t), jnp.cos(2 * t), jnp.exp(-t)]), w=jnp.array([jnp.sin(3 * t) + 1.0]))


def _field(t, y, args):
    """``v' = L v + 0.3 w^2 + g_v(t)``, ``w' = -w v_0 + g_w(t)``: a manufactured solution ``_exact``."""
    ex = _exact(t)
    dex = jax.jvp(_exact, (t,), (jnp.ones_like(t),))[1]
    gv = dex["v"] - L @ ex["v"] - 0.3 * ex["w"] ** 2
    gw = dex["w"] + ex["w"] * ex["v"][0]
    return dict(v=L @ y["v"] + 0.3 * y["w"] ** 2 + gv, w=-y["w"] * y["v"][0] + gw)


def _linear_part(t, y, args):
    return dict(v=clx.solvers.cl_operator(1.0, G, A), w=None)


def _block_part(t, y, args):
    """The CL block as before and ``w`` (nonlinear in ``v``) as a JacobianBlock."""
    return dict(v=clx.solvers.cl_operator(1.0, G, A), w=clx.solvers.JacobianBlock())


SOLVERS = {
    "kencarp5": (lambda: clx.solvers.IMEXKenCarp(linear_part=_linear_part, variant=5), 5),
    "kencarp4": (lambda: clx.solvers.IMEXKenCarp(linear_part=_linear_part, variant=4), 4),
    "kencarp5_block": (lambda: clx.solvers.IMEXKenCarp(linear_part=_block_part, variant=5, newton_steps=2), 5),
    "kencarp5_block_one_newton_step": (lambda: clx.solvers.IMEXKenCarp(linear_part=_block_part, variant=5), 4),
    "etdrk4": (lambda: clx.solvers.ETDRK4(linear_part=_linear_part), 4),
    "etdrk4_no_operator": (lambda: clx.solvers.ETDRK4(), 4),  # L = 0: classical RK4 4(3)
    "rodas5": (lambda: clx.solvers.Rodas5(), 5),  # needs no linear part: the whole Jacobian, f_t too (_field is time-varying)
    "rodas5p": (lambda: clx.solvers.Rodas5(variant="rodas5p"), 5),
}


@pytest.mark.parametrize("name", list(SOLVERS))
def test_order_of_convergence_by_fitted_slope(name):
    make, order = SOLVERS[name]
    t1 = 2.0
    hs = np.array([0.1, 0.05, 0.025, 0.0125])

    @jax.jit
    def final_error(h):
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(_field), make(), 0.0, t1, h, _exact(jnp.asarray(0.0)),
            stepsize_controller=diffrax.ConstantStepSize(), max_steps=200, saveat=diffrax.SaveAt(t1=True),
        )
        ex = _exact(jnp.asarray(t1))
        return jnp.maximum(jnp.max(jnp.abs(sol.ys["v"][-1] - ex["v"])), jnp.max(jnp.abs(sol.ys["w"][-1] - ex["w"])))

    errors = [float(final_error(jnp.asarray(h))) for h in hs]
    slope = np.polyfit(np.log(hs), np.log(errors), 1)[0]
    assert order - 0.35 < slope < order + 0.8, (name, slope, errors)


def test_a_jacobian_block_takes_a_stiff_time_varying_forcing_implicitly():
    """``v' = -D (v - sin t) + cos t`` (exact: ``v = sin t``), ``D = 1e5``: the forcing ``D sin t`` is
    as stiff as the mode. Taken as a JacobianBlock (the whole rate implicit) the error at h = 0.01
    is at the round-off level; as an additive linear block with the forcing explicit (what a
    ``ModalOperator`` does) it is O(h): measured 5.6e-3."""
    D = 1e5

    def field(t, y, args):
        return dict(v=-D * (y["v"] - jnp.sin(t)) + jnp.cos(t))

    def final_error(linear_part):
        sol = diffrax.diffeqsolve(
            diffrax.ODETerm(field), clx.solvers.IMEXKenCarp(linear_part=linear_part), 0.0, 1.0, 0.01, dict(v=jnp.zeros(1)),
            stepsize_controller=diffrax.ConstantStepSize(), max_steps=200,
        )
        return abs(float(sol.ys["v"][-1, 0]) - np.sin(1.0))

    block = final_error(lambda t, y, a: dict(v=clx.solvers.JacobianBlock()))
    additive = final_error(lambda t, y, a: dict(v=clx.solvers.cl_operator(D, jnp.eye(1), jnp.eye(1))))
    assert block < 1e-9, block
    assert additive > 1e3 * block, (additive, block)


def test_etdrk4_refuses_a_jacobian_block():
    with pytest.raises(ValueError, match="JacobianBlock"):
        diffrax.diffeqsolve(diffrax.ODETerm(_field), clx.solvers.ETDRK4(linear_part=_block_part), 0.0, 0.1, 0.05,
                            _exact(jnp.asarray(0.0)), stepsize_controller=diffrax.ConstantStepSize())


def test_phi_functions_match_the_exponential_of_an_augmented_matrix():
    zs = np.array([-700.0, -37.0, -3.0, -1.0, -0.999, -0.3, -1e-9, 0.0, 1e-7, 0.5, 0.9999, 1.0001, 2.0])
    got = np.stack([np.asarray(x) for x in clx.solvers.phi_functions(jnp.asarray(zs))], axis=1)
    for z, row in zip(zs, got):
        M = np.zeros((4, 4))
        M[0, 0], M[0, 1], M[1, 2], M[2, 3] = z, 1.0, 1.0, 1.0
        expected = scipy.linalg.expm(M)[0]  # (e^z, phi1, phi2, phi3)
        np.testing.assert_allclose(row, expected, rtol=1e-12, atol=1e-300, err_msg=f"z = {z}")


def _run(ctrl, solver, t1=6.0, rtol=1e-10, q0=(0.4, -0.3), **kw):
    system, traj, stack = default_setup()
    return clx.simulate(system, ctrl, traj, stack, q0=jnp.array(q0), theta_hat0=jnp.zeros(5), t1=t1, n_save=7,
                        solver=solver, rtol=rtol, atol=rtol * 1e-2, **kw)


# KenCarp5 takes its implicit block from the law (``cl_gain``): checked on every law. Rodas5 takes
# nothing from a law; what is a law's own there is its Jacobian pattern, checked for every law in the
# default run and solved against the dense matrix for FSFB and OFBComposite (test_jacobian_structure;
# 21 and 48 states): Rodas5 against Tsit5 on those two. All but FSFB with KenCarp5 behind slow (one
# compile each): the default run's time.
AGREEMENT_CASES = ([("FSFB", "kencarp5")]
                   + [pytest.param(name, "kencarp5", marks=pytest.mark.slow)
                      for name in ("OFBGradient", "OFBComposite", "NoCL", "SlotineLi", "ICL")]
                   + [pytest.param(name, "rodas5", marks=pytest.mark.slow) for name in ("FSFB", "OFBComposite")])


@pytest.mark.parametrize("name, solver", AGREEMENT_CASES)
def test_agrees_with_tsit5_at_tight_tolerance(name, solver):
    ctrl = all_controllers()[name]
    ref = _run(ctrl, "tsit5")
    sol = _run(ctrl, solver)
    assert int(sol.status) == int(ref.status) == 0
    # the CL term was active (stack recorded over 0.5-5 s) and the estimate moved
    assert float(jnp.max(jnp.abs(ref.theta_hat[-1]))) > 0.1
    for field in ("q", "dq", "theta_hat", "tau"):
        r = np.asarray(getattr(ref, field))
        np.testing.assert_allclose(getattr(sol, field), r, rtol=0, atol=1e-7 * max(1.0, np.abs(r).max()), err_msg=field)
    np.testing.assert_allclose(sol.stack_U, ref.stack_U, rtol=0, atol=1e-7)


class _PDOnly(AbstractEstimateStateLaw):
    """A law that exposes no CL structure (``cl_gain`` keeps its default ``None``): PD plus a
    gradient estimate with the CL term, so the structured solver must run it explicitly."""

    beta: jax.Array = eqx.field(converter=jnp.asarray, default=5.0)
    k_theta: jax.Array = eqx.field(converter=jnp.asarray, default=1.0)
    uses_velocity: ClassVar[bool] = True

    def control(self, t, state, meas, des, filters, cl):
        e, de = des.qd - meas.q, des.dqd - meas.dq
        r = de + 2.0 * e
        return des.Yd @ state + 20.0 * e + 20.0 * r, 5.0 * (des.Yd.T @ r + self.k_theta * cl(state))

    def error_vector(self, state, q, dq, des, theta):
        return jnp.concatenate([des.qd - q, theta - state])

    def kappa(self, m1, m2, n, p):
        return jnp.nan


@pytest.mark.slow  # ~20-40 s: behind slow to keep the default run under 10 minutes (.ci/run runs it)
def test_a_law_without_structure_runs_on_the_explicit_path_and_on_rodas5():
    ctrl = _PDOnly()
    system, _, _ = default_setup()
    ops = clx.simulation.closed_loop_linear_part(0.0, _run(ctrl, "tsit5", t1=1.0, rtol=1e-8).final_state, (system, ctrl, None, None))
    assert all(leaf is None for leaf in jax.tree_util.tree_leaves(ops, is_leaf=lambda x: x is None))
    ref = _run(ctrl, "tsit5", t1=1.0, rtol=1e-8)
    for solver in ("kencarp5", "rodas5"):  # Rodas5 needs no structure: it linearises the whole loop
        sol = _run(ctrl, solver, t1=1.0, rtol=1e-8)
        assert int(sol.status) == 0
        np.testing.assert_allclose(sol.theta_hat, ref.theta_hat, atol=1e-6, err_msg=solver)


@pytest.mark.parametrize(
    "name, expected", [("FSFB", "kencarp5"), pytest.param("NoCL", "tsit5", marks=pytest.mark.slow), pytest.param("PDOnly", "tsit5", marks=pytest.mark.slow),
                       pytest.param("SlotineLi_k0", "tsit5", marks=pytest.mark.slow)]  # slow: the default run's time
)
def test_the_default_solver_is_kencarp5_where_the_law_exposes_its_cl_block_else_tsit5(name, expected):
    """The default (``"auto"``) run is the named solver's run, step for step; a law without
    ``cl_gain``, or with a concrete ``k_theta = 0``, stays on Tsit5."""
    model = clx.systems.TwoLinkPlanar()
    ctrl = {**all_controllers(), "PDOnly": _PDOnly(), "SlotineLi_k0": clx.controllers.SlotineLi(model=model, k_theta=0.0)}[name]
    auto, named = _run(ctrl, None, t1=1.0, rtol=1e-6), _run(ctrl, expected, t1=1.0, rtol=1e-6)
    assert clx.DEFAULT_SOLVER == "auto"
    assert int(auto.num_steps) == int(named.num_steps)
    np.testing.assert_array_equal(auto.theta_hat, named.theta_hat)
    np.testing.assert_array_equal(auto.q, named.q)


def test_stiff_cl_gains_run_to_t1():
    """k_theta = 10 and Gamma x 10 (Tsit5: ~9.5x the steps each) cost at most 2x the default run's
    steps (measured at t1 = 20: 1.07x and 1.47x). One compiled program: gains are array leaves."""
    run = lambda ctrl: _run(ctrl, "kencarp5", t1=8.0, rtol=1e-6)
    base = int(run(clx.controllers.FSFB()).num_steps)
    for ctrl in (clx.controllers.FSFB(k_theta=10.0), clx.controllers.FSFB(gamma=50.0)):
        sol = run(ctrl)
        assert clx.STATUS_NAMES[int(sol.status)] == "ok"
        assert float(sol.t_end) == 8.0
        assert int(sol.num_steps) <= 2 * base, (int(sol.num_steps), base)


KN_CONDITIONS = dict(kn1=0.125, kn2=2.384)  # 10x the (kn01)/(kn02) bounds: configs/exp_thm1_conditions.yaml


@pytest.mark.slow  # ~10-20 s each: the default run stays under 10 minutes on 2 cores (.ci/run runs it)
@pytest.mark.parametrize("gains", [dict(k_theta=10.0), dict(gamma=50.0), KN_CONDITIONS], ids=["k_theta", "Gamma", "k_n"])
def test_rodas5_runs_every_stiff_case_in_at_most_twice_the_default_steps(gains):
    """Issue 9's stiffness target, for each case: the CL gain, the adaptation gain (its coupling
    with the arm is outside the CL block) and the damping gains (the arm's velocity mode, 1e5 1/s
    and faster once the stack records). Measured at t1 = 8: 1.35x, 1.36x, 1.59x."""
    run = lambda ctrl: _run(ctrl, "rodas5", t1=8.0, rtol=1e-6, max_steps=100_000)
    base, sol = run(clx.controllers.FSFB()), run(clx.controllers.FSFB(**gains))
    assert clx.STATUS_NAMES[int(sol.status)] == "ok" and float(sol.t_end) == 8.0
    assert int(sol.num_steps) <= 2 * int(base.num_steps), (int(sol.num_steps), int(base.num_steps))


def test_rodas5_rejects_a_step_whose_unpivoted_elimination_breaks_down():
    """``y' = J y`` with ``J_00 = 1 / (h gamma)`` at ``h = dt0``: ``W = I - h gamma J`` has a zero
    first pivot (though ``W`` itself is invertible), so that step's error estimate is non-finite;
    a solve that starts with that step rejects it, retries smaller, and ends at ``expm(t1 J) y0``."""
    gamma = 0.19  # Rodas5's
    J = jnp.array([[2.0, 1.0], [-3.0, -1.0]])
    y0 = jnp.array([1.0, 0.5])
    dt0 = 1.0 / (gamma * float(J[0, 0]))
    term = diffrax.ODETerm(lambda t, y, args: J @ y)
    _, y_error, _, _, _ = clx.solvers.Rodas5().step(term, 0.0, dt0, y0, None, None, False)
    assert not np.all(np.isfinite(np.asarray(y_error)))
    t1 = 3.0
    sol = diffrax.diffeqsolve(term, clx.solvers.Rodas5(), 0.0, t1, dt0, y0,
                              stepsize_controller=diffrax.PIDController(rtol=1e-10, atol=1e-12), max_steps=10_000)
    assert int(sol.stats["num_rejected_steps"]) >= 1
    np.testing.assert_allclose(sol.ys[-1], scipy.linalg.expm(t1 * np.asarray(J)) @ np.asarray(y0), rtol=1e-8)


# Two draws of configs/exp_thm1_conditions.yaml that stalled (max_steps in the segment after
# t = 0.5 s, saves every 0.2 s as in the config): the first with dq alone in the arm's block,
# the second with (q, dq) but not tau_f.
STALLED_DRAWS = [
    pytest.param((3.034992, 0.185579, 0.230677, 4.256488, 1.266957), (-0.472332, -0.179717), marks=pytest.mark.slow),
    pytest.param((3.518002, 0.195848, 0.228833, 5.983894, 1.122278), (-0.157746, -0.411773), marks=pytest.mark.slow),
]  # both slow since the config moved to rodas5: the default run stays under 10 minutes


@pytest.mark.parametrize("theta, q0", STALLED_DRAWS)
def test_damping_gains_at_ten_times_their_bounds_run_to_t1(theta, q0):
    """At t = 0.5 the first recorded entry switches on the k_n2 damping (v_r ~ 3e4): the arm's
    mode jumps to about -2.3e5 1/s (Tsit5 then needs ~5e4 steps per simulated second; KenCarp5
    with only the CL block implicit stalls at max_steps). "kencarp5_arm" runs it in at most 5x
    the default run's steps."""
    system = clx.systems.TwoLinkPlanar(theta=jnp.array(theta))
    _, traj, stack = default_setup()

    def run(ctrl):
        return clx.simulate(system, ctrl, traj, stack, q0=jnp.array(q0), theta_hat0=jnp.zeros(5),
                            t1=4.0, n_save=21, solver="kencarp5_arm", max_steps=100_000)

    base, sol = run(clx.controllers.FSFB()), run(clx.controllers.FSFB(**KN_CONDITIONS))
    assert clx.STATUS_NAMES[int(sol.status)] == "ok" and float(sol.t_end) == 4.0
    assert int(sol.num_steps) <= 5 * int(base.num_steps), (int(sol.num_steps), int(base.num_steps))


@pytest.mark.slow  # Tsit5 needs ~1e5 steps for these 2 s
@pytest.mark.parametrize("solver", ["kencarp5_arm", "rodas5"])
def test_stiff_solvers_agree_with_tsit5_on_the_damping_gain_case(solver):
    ctrl = clx.controllers.FSFB(**KN_CONDITIONS)
    ref = _run(ctrl, "tsit5", t1=2.0, rtol=1e-9, max_steps=1_000_000)
    sol = _run(ctrl, solver, t1=2.0, rtol=1e-9)
    assert int(sol.status) == int(ref.status) == 0
    assert int(sol.num_steps) * 10 < int(ref.num_steps)
    for field in ("q", "dq", "theta_hat"):
        r = np.asarray(getattr(ref, field))
        np.testing.assert_allclose(getattr(sol, field), r, rtol=0, atol=1e-7 * max(1.0, np.abs(r).max()), err_msg=field)


@pytest.mark.slow  # long: the default run stays under 10 minutes on 2 cores
@pytest.mark.parametrize("solver", ["kencarp5", "kencarp5_arm", "rodas5"])
def test_vmap_of_runs_equals_single_runs(solver):
    q0s = jnp.array([[0.4, -0.3], [-0.2, 0.5], [0.1, 0.1]])
    run = lambda q0: _run(clx.controllers.OFBComposite(), solver, t1=6.0, rtol=1e-6, q0=q0)
    batched = jax.vmap(run)(q0s)
    for i in range(3):
        single = run(q0s[i])
        np.testing.assert_allclose(batched.theta_hat[i], single.theta_hat, rtol=1e-9, atol=1e-11)
        assert int(batched.num_steps[i]) == int(single.num_steps)
    assert float(jnp.max(jnp.abs(batched.q[0] - batched.q[1]))) > 1e-3


@pytest.mark.slow  # reverse mode through a vmapped Rodas5 batch: its runs end at different steps, so the
def test_gradient_of_a_rodas5_batch_matches_finite_differences():  # finished run's lanes take h = 0 steps
    q0s = jnp.array([[0.4, -0.3], [-0.45, 0.2]])

    def loss(kp):
        sol = jax.vmap(lambda q0: _run(clx.controllers.FSFB(kp=kp), "rodas5", t1=2.0, rtol=1e-10, q0=q0))(q0s)
        assert sol.num_steps.shape == (2,)
        return jnp.sum(sol.theta_tilde[:, -1] ** 2) + jnp.sum(sol.e[:, -1] ** 2)

    g = float(jax.grad(loss)(jnp.asarray(20.0)))
    d = 1e-3
    fd = float((loss(jnp.asarray(20.0 + d)) - loss(jnp.asarray(20.0 - d))) / (2 * d))
    assert np.isfinite(g) and abs(g) > 1e-6
    np.testing.assert_allclose(g, fd, rtol=1e-4)


@pytest.mark.slow  # reverse mode through the segmented solve: ~1 min to compile on a quiet 2-core machine
@pytest.mark.parametrize("solver", ["kencarp5", "rodas5"])
def test_gradient_through_the_solver_matches_finite_differences(solver):
    def loss(kp):
        sol = _run(clx.controllers.FSFB(kp=kp), solver, t1=3.0, rtol=1e-10)
        return jnp.sum(sol.theta_tilde[-1] ** 2) + jnp.sum(sol.e[-1] ** 2)

    g = float(jax.grad(loss)(jnp.asarray(20.0)))
    d = 1e-3
    fd = float((loss(jnp.asarray(20.0 + d)) - loss(jnp.asarray(20.0 - d))) / (2 * d))
    assert abs(g) > 1e-6
    np.testing.assert_allclose(g, fd, rtol=1e-4)
