"""The numerical helpers of clx/_misc.py against numpy: the polynomial sine and cosine, the
unrolled Cholesky solve and the closed-form spectral norm."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from clx._linalg import spd_solve
from clx._misc import cos, sin, spectral_norm

_sin, _cos = jax.jit(jax.vmap(sin)), jax.jit(jax.vmap(cos))


@pytest.mark.parametrize("fn,ref,name", [(_sin, np.sin, "sin"), (_cos, np.cos, "cos")])
def test_polynomial_sin_cos_against_numpy(fn, ref, name):
    rng = np.random.default_rng(0)
    # the range used (joint angles and t up to a few hundred seconds), its quadrant edges, and past it
    used = np.concatenate([np.linspace(-100.0, 100.0, 200_001), np.pi / 4 * np.arange(-128, 129),
                           np.nextafter(np.pi / 4 * np.arange(-128, 129), np.inf)])
    got, want = np.asarray(fn(jnp.asarray(used))), ref(used)
    ulp = np.spacing(np.maximum(np.abs(want), np.finfo(float).tiny))
    # within 2 ulp of libm, or (near a zero of the function) within 2 ulp of 1
    err = np.abs(got - want)
    assert np.all((err <= 2 * ulp) | (err <= 2 * np.spacing(1.0))), (name, used[np.argmax(err / ulp)])
    far = np.concatenate([rng.uniform(-1e8, 1e8, 100_000), [1e8, -1e8, 12345678.9]])
    np.testing.assert_allclose(np.asarray(fn(jnp.asarray(far))), ref(far), rtol=0, atol=4e-16)
    assert np.all(np.isnan(np.asarray(fn(jnp.array([np.inf, -np.inf, np.nan])))))


def test_polynomial_sin_cos_derivatives():
    x = jnp.linspace(-20.0, 20.0, 1001)
    np.testing.assert_allclose(jax.vmap(jax.grad(sin))(x), np.cos(np.asarray(x)), rtol=0, atol=4e-16)
    np.testing.assert_allclose(jax.vmap(jax.grad(cos))(x), -np.sin(np.asarray(x)), rtol=0, atol=4e-16)
    np.testing.assert_allclose(jax.vmap(jax.grad(jax.grad(sin)))(x), -np.sin(np.asarray(x)), rtol=0, atol=4e-16)


def _spd(rng, n, count, condition=1e4):
    Q = np.linalg.qr(rng.standard_normal((count, n, n)))[0]
    eig = np.exp(rng.uniform(0, np.log(condition), (count, n)))
    return np.einsum("kij,kj,klj->kil", Q, eig, Q)


@pytest.mark.parametrize("n", [1, 2, 3, 5, 9])
def test_spd_solve_against_numpy(n):
    """n = 3 is the three-link arm; n <= 8 takes the unrolled Cholesky, 9 the LAPACK fallback."""
    rng = np.random.default_rng(n)
    A, b = _spd(rng, n, 200), rng.standard_normal((200, n))
    got = np.asarray(jax.jit(jax.vmap(spd_solve))(jnp.asarray(A), jnp.asarray(b)))
    want = np.linalg.solve(A, b[..., None])[..., 0]
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12)  # condition numbers up to 1e4
    np.testing.assert_allclose(np.einsum("kij,kj->ki", A, got), b, rtol=1e-10, atol=1e-11)


@pytest.mark.parametrize("shape", [(1, 5), (2, 5), (3, 9), (5, 2), (3, 3), (2, 2)])
def test_spectral_norm_against_numpy(shape):
    """The closed form (a Gram matrix of size 1 or 2) and the general route, against numpy's SVD."""
    rng = np.random.default_rng(sum(shape))
    Y = rng.standard_normal((300,) + shape) * np.exp(rng.uniform(-3, 3, (300, 1, 1)))
    Y[0] = 0.0
    Y[1, :, 1:] = 0.0  # rank one
    got = np.asarray(jax.jit(spectral_norm)(jnp.asarray(Y)))
    np.testing.assert_allclose(got, np.linalg.norm(Y, ord=2, axis=(-2, -1)), rtol=1e-12, atol=1e-300)
