"""Small helpers shared by the modules: gain conversion and trace-time checks."""

import contextlib

import jax
import jax.numpy as jnp
import numpy as np

from ._linalg import eigvalsh
from ._types import Array, GainLike


def as_float_array(x: GainLike) -> Array:
    return jnp.asarray(x, dtype=jnp.result_type(float))


def is_concrete(x) -> bool:
    """True when ``x`` holds values known at trace time (not a tracer)."""
    return not isinstance(x, jax.core.Tracer)


def check_gain(name: str, value: Array, *, strict: bool = True, allowed_ndim=(0, 1)) -> None:
    """Raise ValueError at once for a gain of the wrong rank or sign (skipped under tracing)."""
    if jnp.ndim(value) not in allowed_ndim:
        raise ValueError(
            f"gain {name!r} must have rank in {allowed_ndim} (scalar, vector"
            f"{' or matrix' if 2 in allowed_ndim else ''}), got shape {jnp.shape(value)}"
        )
    if not is_concrete(value):
        return
    v = np.asarray(value)
    if v.ndim == 2:
        if not np.allclose(v, v.T):
            raise ValueError(f"gain {name!r} must be symmetric, got {v.tolist()}")
        eig = np.linalg.eigvalsh(v)
        bad = eig.min() <= 0 if strict else eig.min() < 0
    else:
        bad = np.any(v <= 0) if strict else np.any(v < 0)
    if not np.all(np.isfinite(v)) or bad:
        kind = "positive (definite)" if strict else "non-negative"
        raise ValueError(f"gain {name!r} must be finite and {kind}, got {v.tolist()}")


def check_dim(name: str, value: Array, dim: int) -> None:
    """A vector or matrix gain must match the dimension it acts on."""
    if jnp.ndim(value) >= 1 and any(s != dim for s in jnp.shape(value)):
        raise ValueError(f"gain {name!r} has shape {jnp.shape(value)}, expected ({dim},) or ({dim}, {dim})")


def gain_apply(gain: Array, x: Array) -> Array:
    """Apply a scalar, diagonal (vector) or full (matrix) gain to a vector."""
    if jnp.ndim(gain) == 2:
        return gain @ x
    return gain * x


def gain_matrix(gain: Array, dim: int) -> Array:
    if jnp.ndim(gain) == 2:
        return gain
    return jnp.diag(jnp.broadcast_to(gain, (dim,)))


def gain_eig_range(gain: Array, dim: int) -> tuple[Array, Array]:
    eig = eigvalsh(gain_matrix(gain, dim))
    return eig[0], eig[-1]


def polynomial(coefficients: Array, s: Array) -> Array:
    """``c0 + c1 s + c2 s^2 + ...`` (coefficients lowest order first): the bounding functions
    ``rho(s)`` (default ``(1, 1)``, the affine ``1 + s``)."""
    return jnp.polyval(coefficients[::-1], s)


def spectral_norm(Y: Array) -> Array:
    """Largest singular value of each matrix in ``Y`` (..., n, p).

    Closed form through the smaller Gram matrix when it is 1x1 or 2x2 (a two-joint arm's
    regressor): under vmap this avoids one LAPACK SVD per matrix. Otherwise ``jnp.linalg.norm``.
    """
    n, p = Y.shape[-2:]
    if min(n, p) > 2:
        return jnp.linalg.norm(Y, ord=2, axis=(-2, -1))
    G = Y @ jnp.swapaxes(Y, -1, -2) if n <= p else jnp.swapaxes(Y, -1, -2) @ Y
    if G.shape[-1] == 1:
        return jnp.sqrt(G[..., 0, 0])
    a, b, d = G[..., 0, 0], G[..., 0, 1], G[..., 1, 1]
    half_gap = 0.5 * (a - d)
    return jnp.sqrt(0.5 * (a + d) + jnp.sqrt(half_gap * half_gap + b * b))


# Sine and cosine as polynomials (Cody-Waite reduction by pi/2, Cephes' minimax polynomials on
# [-pi/4, pi/4]): plain arithmetic that XLA:CPU fuses and vectorises, where ``jnp.sin`` becomes a
# scalar libm call per element (and is recomputed in every fusion that reads it). Within 2 ulp of
# libm for |x| < 100 (absolute error < 4e-16 for |x| < 1e8; float32 inputs use jnp.sin/jnp.cos);
# NaN for non-finite inputs;
# the derivatives are each other's (custom_jvp), so nested jvp/grad stay exact.
_PIO2 = (1.5707962512969971, 7.5497894158615964e-08, 5.3903028534170459e-15)  # pi/2 in three parts
_SIN_C = (1.58962301576546568060e-10, -2.50507477628578072866e-8, 2.75573136213857245213e-6,
          -1.98412698295895385996e-4, 8.33333333332211858878e-3, -1.66666666666666307295e-1)
_COS_C = (-1.13585365213876817300e-11, 2.08757008419747316778e-9, -2.75573141792967388112e-7,
          2.48015872888517045348e-5, -1.38888888888730564116e-3, 4.16666666666665929218e-2)


def _horner(coefficients, z):
    p = coefficients[0]
    for c in coefficients[1:]:
        p = p * z + c
    return p


def _sincos(x):
    k = jnp.round(x * (2.0 / np.pi))
    r = ((x - k * _PIO2[0]) - k * _PIO2[1]) - k * _PIO2[2]
    z = r * r
    s = r + r * z * _horner(_SIN_C, z)
    c = 1.0 - 0.5 * z + z * z * _horner(_COS_C, z)
    quadrant = k - 4.0 * jnp.floor(0.25 * k)  # 0, 1, 2, 3
    odd = (quadrant == 1.0) | (quadrant == 3.0)
    sin = jnp.where(odd, c, s)
    cos = jnp.where(odd, s, c)
    sin = jnp.where(quadrant >= 2.0, -sin, sin)
    cos = jnp.where((quadrant == 1.0) | (quadrant == 2.0), -cos, cos)
    return jnp.clip(sin, -1.0, 1.0), jnp.clip(cos, -1.0, 1.0)


@jax.custom_jvp
def _poly_sin(x):
    return _sincos(x)[0]


@jax.custom_jvp
def _poly_cos(x):
    return _sincos(x)[1]


@_poly_sin.defjvp
def _poly_sin_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    return _poly_sin(x), _poly_cos(x) * dx


@_poly_cos.defjvp
def _poly_cos_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    return _poly_cos(x), -_poly_sin(x) * dx


def sin(x):
    """``sin(x)``: the polynomial above for float64, ``jnp.sin`` otherwise."""
    x = jnp.asarray(x)
    return _poly_sin(x) if x.dtype == jnp.float64 else jnp.sin(x)


def cos(x):
    """``cos(x)``: the polynomial above for float64, ``jnp.cos`` otherwise."""
    x = jnp.asarray(x)
    return _poly_cos(x) if x.dtype == jnp.float64 else jnp.cos(x)


@contextlib.contextmanager
def errors_as_nan():
    """Trace with equinox's runtime checks in ``nan`` mode (``EQX_ON_ERROR=nan`` for this trace
    only). diffrax guards a traced ``dt0``'s sign and the stack filter's save times with
    ``eqx.error_if``, which in the default ``raise`` mode lowers to host callbacks; a program
    with host callbacks is never written to JAX's persistent compilation cache. None of these
    checks can fire in clx's programs (``dt0 > 0`` and the instants are validated by ``Stack``),
    and a run reports failures through ``Solution.status`` (``throw=False``) in any case. Used by
    ``simulate`` and by the stack filter's own program."""
    try:
        import equinox._errors as eqx_errors
    except ImportError:  # pragma: no cover
        yield
        return
    if not hasattr(eqx_errors, "EQX_ON_ERROR"):  # pragma: no cover - equinox internals moved
        yield
        return
    old = eqx_errors.EQX_ON_ERROR
    eqx_errors.EQX_ON_ERROR = "nan"
    try:
        yield
    finally:
        eqx_errors.EQX_ON_ERROR = old
