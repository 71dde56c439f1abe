"""The LAPACK-free small-matrix routines (clx._linalg) against numpy's LAPACK, and the property
they exist for: a run's program, and an experiment's batch program, hold no LAPACK custom call
(jaxlib 0.10's batched LAPACK kernels deadlock XLA:CPU's pool on large chunks)."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import clx
import clx.experiments as ex
from clx import _linalg as linalg
from helpers import default_setup

# 6 is the largest unrolled size, 12 the loop form; 5 and 9 behind slow (the default run's time)
SIZES = [1, 2, pytest.param(5, marks=pytest.mark.slow), 6, pytest.param(9, marks=pytest.mark.slow), 12]


def _spd(rng, batch, m):
    X = rng.normal(size=(batch, m, m))
    return X @ np.swapaxes(X, 1, 2) + 0.1 * np.eye(m)


@pytest.mark.parametrize("m", SIZES)
def test_eigh_matches_lapack_and_is_an_orthonormal_decomposition(m):
    S = _spd(np.random.default_rng(m), 64, m)
    w, V = jax.vmap(linalg.eigh)(jnp.asarray(S))  # unrolled sweeps up to 6 x 6, the loop form past
    scale = np.abs(S).max()
    np.testing.assert_allclose(w, np.linalg.eigvalsh(S), rtol=0, atol=1e-13 * scale)
    np.testing.assert_allclose(np.einsum("bij,bj,bkj->bik", V, w, V), S, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(np.einsum("bji,bjk->bik", V, V), np.broadcast_to(np.eye(m), S.shape), atol=1e-13)
    # eigvalsh: the loop form at every size; unbatched
    np.testing.assert_allclose(jax.vmap(linalg.eigvalsh)(jnp.asarray(S)), w, rtol=0, atol=1e-13 * scale)
    np.testing.assert_allclose(linalg.eigvalsh(jnp.asarray(S[0])), w[0], rtol=0, atol=1e-13 * scale)


@pytest.mark.parametrize(
    "S", [np.zeros((5, 5)), np.diag([3.0, 1.0, 2.0, 5.0, 4.0]), 2.0 * np.eye(5), np.diag([1.0, 1.0, 2.0, 2.0, 3.0]),
          np.outer(np.arange(1.0, 6.0), np.arange(1.0, 6.0))],  # before any recording; sorted; repeated; rank one
    ids=["zero", "diagonal", "identity", "repeated", "rank_one"],
)
@pytest.mark.parametrize("unrolled", [True, False])
def test_eigh_of_degenerate_matrices(S, unrolled):
    w, V = linalg.eigh(jnp.asarray(S), unrolled=unrolled)
    np.testing.assert_allclose(w, np.linalg.eigvalsh(S), atol=1e-13 * max(1.0, np.abs(S).max()))
    np.testing.assert_allclose(V @ jnp.diag(w) @ V.T, S, atol=1e-12 * max(1.0, np.abs(S).max()))
    assert np.all(np.isfinite(V))


@pytest.mark.parametrize("m", SIZES)
def test_cholesky_triangular_inverse_and_solves_match_lapack(m):
    rng = np.random.default_rng(100 + m)
    S = _spd(rng, 64, m)
    L = jax.vmap(linalg.cholesky)(jnp.asarray(S))
    np.testing.assert_allclose(L, np.linalg.cholesky(S), rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(jax.vmap(linalg.lower_triangular_inverse)(L), np.linalg.inv(np.asarray(L)), rtol=1e-10, atol=1e-12)
    A, b = rng.normal(size=(64, m, m)), rng.normal(size=(64, m))
    np.testing.assert_allclose(jax.vmap(linalg.solve)(jnp.asarray(A), jnp.asarray(b)), np.linalg.solve(A, b[..., None])[..., 0],
                               rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(jax.vmap(linalg.inv)(jnp.asarray(A)), np.linalg.inv(A), rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(jax.vmap(linalg.spd_solve)(jnp.asarray(S), jnp.asarray(b)), np.linalg.solve(S, b[..., None])[..., 0],
                               rtol=1e-9, atol=1e-10)


@pytest.mark.parametrize("m", [*SIZES, 21])
def test_unpivoted_inverse_matches_lapack_on_rosenbrock_like_matrices(m):
    """``I - h gamma J`` for random ``J`` of growing ``h``: Rodas5's ``W`` blocks (9 x 9 for FSFB's
    closed loop, 21 x 21 on its dense path)."""
    rng = np.random.default_rng(200 + m)
    for hg in (1e-3, 1e-1, 10.0):
        W = np.eye(m) - hg * rng.normal(size=(64, m, m))
        np.testing.assert_allclose(jax.vmap(linalg.inv_unpivoted)(jnp.asarray(W)), np.linalg.inv(W),
                                   rtol=1e-7, atol=1e-9 * np.abs(np.linalg.inv(W)).max())


def test_unpivoted_inverse_is_non_finite_at_a_zero_pivot():
    """Rodas5 relies on it: a step whose elimination meets a zero pivot is rejected, not accepted
    with a wrong inverse (here ``W`` is invertible; only the unpivoted elimination fails)."""
    for W in ([[0.0, 1.0], [1.0, 0.0]], [[1e-17, 1.0], [1.0, 1.0]]):
        assert not np.all(np.isfinite(np.asarray(linalg.inv_unpivoted(jnp.asarray(W)))))


def test_solve_pivots():
    """A zero leading entry: elimination without row exchanges would divide by zero."""
    A = np.array([[0.0, 2.0, 1.0], [1.0, 1.0, 0.0], [3.0, 0.0, 1.0]])
    b = np.array([1.0, 2.0, 3.0])
    np.testing.assert_allclose(linalg.solve(jnp.asarray(A), jnp.asarray(b)), np.linalg.solve(A, b), rtol=1e-13)


def _custom_calls(lowered) -> set[str]:
    return set(re.findall(r"custom_call @(\w+)", lowered.as_text()))


@pytest.mark.parametrize("solver", [pytest.param(None, marks=pytest.mark.slow), pytest.param("rodas5", marks=pytest.mark.slow), pytest.param("kencarp5_arm", marks=pytest.mark.slow), pytest.param("tsit5", marks=pytest.mark.slow)])
def test_a_batch_of_runs_holds_no_lapack_call(solver):
    system, traj, stack = default_setup()
    ctrl = clx.controllers.OFBComposite()  # P's gain: the CL operator's Cholesky and eigh every segment

    def run(q0):
        sol = clx.simulate(system, ctrl, traj, stack, q0=q0, theta_hat0=jnp.zeros(5), t1=1.0, n_save=3, solver=solver)
        return sol.theta_hat[-1], sol.lambda_min_stack

    assert _custom_calls(jax.jit(jax.vmap(run)).lower(jnp.zeros((4, 2)))) == set()


def test_an_experiment_batch_program_holds_no_lapack_call(tmp_path):
    """The default config's whole per-sample program: the run and every metric (stack fixed point,
    ultimate bound, lambda_min, the law's kappa)."""
    plan = ex.make_plan(ex.load_config("configs/default.yaml", ["n_samples=4", "chunk_size=4", "t1=6.0"]), tmp_path)
    inputs = plan.sample_inputs(np.arange(4))
    assert _custom_calls(jax.jit(ex.batch_function(plan)).lower(inputs)) == set()
