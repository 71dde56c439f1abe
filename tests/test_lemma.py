"""The paper's hypotheses checked along runs (clx/simulation/_lemma.py): the plant constants against
closed forms, the lemma's margin against an independent numpy evaluation of the same run, the
a-priori floor bound failing where its bounding function is too small, and the recording-instant
saves leaving a run's values unchanged."""

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

import clx
from clx.experiments import _measure as M
from clx.experiments._loading import load_config
from clx.experiments._sampling import make_plan
from clx.report import _verdicts_corrected as VC
from clx.simulation._lemma import apriori_floor_bound, lemma_metrics
from clx.systems._constants import dynamics_constants, joint_samples

SYSTEM = clx.systems.TwoLinkPlanar()
TRAJ = clx.trajectories.SinusoidRamp()
STACK = clx.Stack(times=jnp.linspace(0.5, 5.0, 20))


def test_the_planar_arm_constants_match_their_closed_forms():
    """``M`` depends on ``q2`` through ``c2``: ``|dM/dq2|_F = p3 |s2| sqrt(6)``; ``C(q, e_j)`` and its
    ``q2``-derivative each have ``|.|_F^2 = 2 p3^2 s2^2`` (resp. ``c2``); ``F = diag(fd) v``; ``m2`` the
    largest eigenvalue of ``M`` at ``c2 = 1`` (numpy)."""
    p1, p2, p3, fd1, fd2 = np.asarray(SYSTEM.theta)
    c = jax.jit(dynamics_constants)(SYSTEM, joint_samples(SYSTEM))
    assert float(c.zeta_M1) == pytest.approx(p3 * np.sqrt(6.0), rel=1e-12)
    assert float(c.zeta_C1) == pytest.approx(2.0 * p3, rel=1e-12)
    assert float(c.zeta_C2) == pytest.approx(2.0 * p3, rel=1e-12)
    assert float(c.zeta_G) == 0.0
    assert float(c.zeta_F) == pytest.approx(np.hypot(fd1, fd2), rel=1e-12)
    m_at_c1 = np.array([[p1 + 2 * p3, p2 + p3], [p2 + p3, p2]])
    assert float(c.m2) == pytest.approx(np.linalg.eigvalsh(m_at_c1)[-1], rel=1e-10)


@pytest.fixture(scope="module")
def run():
    ctrl = clx.controllers.FSFB()
    grid_ts = np.linspace(0.0, 8.0, 81)
    recordings = np.asarray(STACK.times)
    ts = np.sort(np.concatenate([grid_ts, recordings]), kind="stable")
    sol = clx.simulate(SYSTEM, ctrl, TRAJ, STACK, q0=jnp.array([0.4, -0.3]), theta_hat0=jnp.zeros(5), t1=8.0,
                       ts=ts, save_state=True, rtol=1e-9, atol=1e-11)
    rows = np.searchsorted(ts, recordings, side="left")
    return ctrl, sol, ts, rows


def test_the_lemma_margin_matches_numpy_on_a_run(run):
    """``|Omega| = |tau_f - Y_df theta|`` and ``r = q_d' - q' + alpha e`` from the saved state in numpy,
    the bounding functions written out by hand: the same margins to 1e-10."""
    ctrl, sol, ts, rows = run
    out = lemma_metrics(ctrl, SYSTEM, TRAJ, sol, jnp.asarray(STACK.times)[None], joint_samples(SYSTEM))
    st = sol.state
    theta = np.asarray(SYSTEM.theta)
    omega = np.linalg.norm(np.asarray(st.tau_f) - np.einsum("tij,j->ti", np.asarray(st.Y_df), theta), axis=1)
    qd = np.stack([np.asarray(TRAJ.derivatives(t, 1)[0]) for t in ts])
    dqd = np.stack([np.asarray(TRAJ.derivatives(t, 1)[1]) for t in ts])
    e = qd - np.asarray(st.q)
    r = dqd - np.asarray(st.dq) + 2.0 * e
    w = np.linalg.norm(r, axis=1)
    s = np.sqrt(np.sum(e**2, 1) + np.sum(r**2, 1))
    use = w > 1e-9
    assert float(out["omega_ratio_max"]) == pytest.approx(np.max(omega[use] / w[use]), rel=1e-10)
    assert float(out["lemma_margin_own"]) == pytest.approx(np.max(omega[use] / ((1 + s[use]) * w[use])), rel=1e-10)
    c = dynamics_constants(SYSTEM, joint_samples(SYSTEM))
    zeta_d1 = np.max(np.linalg.norm(dqd, axis=1))
    alpha, beta = 2.0, 5.0
    xi1 = (beta**2 + beta) * (float(c.zeta_M1) * zeta_d1 / alpha + float(c.m2)) + beta * (
        float(c.zeta_C2) * zeta_d1**2 / alpha + 2 * float(c.zeta_C1) * zeta_d1 + float(c.zeta_F))
    slope = max((beta**2 + beta) * float(c.zeta_M1), beta * float(c.zeta_C1))
    rho_app = xi1 + slope * s
    assert float(out["lemma_margin_appendix"]) == pytest.approx(np.max(omega[use] / (rho_app[use] * w[use])), rel=1e-10)
    # the a-priori bound at the recording instants, by hand
    Y = np.asarray(sol.stack_Y[0])
    A = np.einsum("inp,inq->pq", Y, Y)
    norms = np.linalg.norm(Y, ord=2, axis=(1, 2))
    bound = np.sum(norms * rho_app[rows] * w[rows]) / np.linalg.eigvalsh(A)[0]
    assert float(out["apriori_bound_appendix"]) == pytest.approx(bound, rel=1e-9)


def test_the_apriori_bound_fails_where_rho_is_too_small():
    """A constructed stack with residuals ``Omega_i``: with ``rho_i w_i = |Omega_i|`` the bound is the
    triangle inequality and holds; with a bounding function 10x too small it is below the true floor
    ``|A^-1 sum Y_i^T Omega_i|``, and the claim-2 rule says so."""
    rng = np.random.default_rng(3)
    Y = rng.standard_normal((12, 2, 5))
    omega = rng.standard_normal((12, 2))
    A = np.einsum("inp,inq->pq", Y, Y)
    floor = np.linalg.norm(np.linalg.solve(A, np.einsum("inp,in->p", Y, omega)))
    w = np.abs(rng.uniform(0.5, 2.0, 12))
    exact = np.linalg.norm(omega, axis=1) / w
    recorded = jnp.ones(12, bool)
    tight = float(apriori_floor_bound(jnp.asarray(Y), recorded, jnp.asarray(w), jnp.asarray(exact)))
    small = float(apriori_floor_bound(jnp.asarray(Y), recorded, jnp.asarray(w), jnp.asarray(0.1 * exact)))
    by_hand = np.sum(np.linalg.norm(Y, ord=2, axis=(1, 2)) * exact * w) / np.linalg.eigvalsh(A)[0]
    assert tight == pytest.approx(by_hand, rel=1e-12)
    assert tight >= floor > small
    df = pd.DataFrame(dict(status=["ok", "ok"], theta_star_floor=[floor, floor], apriori_bound_appendix=[tight, small]))
    assert VC.ultimate_bound_mask(df).tolist() == [True, False]


def test_the_recording_saves_leave_the_output_grid_unchanged():
    """An experiment saves at its output grid and at every recording instant (``save_grid``): the saved
    values at the output grid are those of a run saved at the grid alone, bit for bit."""
    plan = make_plan(load_config("configs/default.yaml", ["n_samples=2", "chunk_size=2", "t1=6"]), "/tmp/unused")
    grid = M.save_grid(plan)
    assert np.array_equal(grid.ts[grid.output_rows], plan.ts)
    assert np.array_equal(np.setdiff1d(grid.ts, plan.ts), np.setdiff1d(np.asarray(plan.stack.times), plan.ts))
    kw = dict(q0=jnp.array([0.2, 0.1]), theta_hat0=jnp.zeros(5), t1=6.0)
    alone = clx.simulate(SYSTEM, clx.controllers.FSFB(), TRAJ, plan.stack, ts=plan.ts, **kw)
    merged = M.saved_at(clx.simulate(SYSTEM, clx.controllers.FSFB(), TRAJ, plan.stack, ts=grid.ts, save_state=True,
                                     **kw), grid.output_rows)
    for name in ("q", "dq", "theta_hat", "tau", "tau_f", "y_norm"):
        assert np.array_equal(np.asarray(getattr(alone, name)), np.asarray(getattr(merged, name))), name
    assert int(alone.num_steps) == int(merged.num_steps)
