"""The plant constants the paper's appendix bounds ``Omega`` with (Properties 1-3 and
"DynamicBounds"), computed from the system itself, never typed in.

Each constant is an upper bound of the quantity it names at every sampled configuration, taken
over ``qs`` (samples of the joint range): the supremum over the range is estimated by the
largest sampled value. Matrix norms are bounded by Frobenius norms, and a bilinear form's norm by
the root sum of squares of its slices (Cauchy-Schwarz), so each constant is at least the smallest
valid one at every sampled ``q`` (and the program needs no LAPACK call). Traceable in ``theta``: a
batch over plants is a vmap.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._system import AbstractSystem, _joint_samples
from .._linalg import eigvalsh
from .._types import Array, Float, Scalar

CONSTANT_SAMPLES = 1089  # joint-range samples (33 x 33 for a 2-link arm)


class DynamicsConstants(eqx.Module):
    """``zeta_M1``: ``|M(q) - M(q')| <= zeta_M1 |q - q'|``; ``zeta_C1``: ``|C(q, x)| <= zeta_C1 |x|``;
    ``zeta_C2``: ``|C(q, x) - C(q', x)| <= zeta_C2 |q - q'| |x|``; ``zeta_G``: ``|G(q) - G(q')| <=
    zeta_G |q - q'|``; ``zeta_F``: ``|F(v) - F(v')| <= zeta_F |v - v'|`` (at ``v = 0``: viscous
    friction is linear); ``m2``: ``lambda_max(M(q))``."""

    zeta_M1: Scalar
    zeta_C1: Scalar
    zeta_C2: Scalar
    zeta_G: Scalar
    zeta_F: Scalar
    m2: Scalar


def joint_samples(system: AbstractSystem, num: int = CONSTANT_SAMPLES) -> np.ndarray:
    """The configurations the constants are taken over (a grid for n <= 2, else random with corners),
    on the host even inside a trace (the joint range is concrete)."""
    with jax.ensure_compile_time_eval():
        return _joint_samples(system, num, 0)


def _rss_norm(blocks: Float[Array, "*k a b"]) -> Scalar:
    """``sqrt(sum_k |B_k|_F^2)``: bounds ``|sum_k x_k B_k|`` (spectral) for unit ``x``."""
    return jnp.sqrt(jnp.sum(blocks**2))


def dynamics_constants(system: AbstractSystem, qs: Float[Array, "Q n"]) -> DynamicsConstants:
    """The appendix's plant constants of ``system`` over the configurations ``qs``."""
    n = system.n
    eye = jnp.eye(n, dtype=jnp.asarray(qs).dtype)

    def at(q):
        dM = jnp.moveaxis(jax.jacfwd(system.M)(q), -1, 0)  # (k, n, n): d M / d q_k
        C_slices = jax.vmap(lambda x: system.C(q, x))(eye)  # (j, n, n): C(q, e_j)
        dC = jax.vmap(lambda x: jnp.moveaxis(jax.jacfwd(lambda s: system.C(s, x))(q), -1, 0))(eye)  # (j, k, n, n)
        dG = jax.jacfwd(system.G)(q)
        return dict(
            zeta_M1=_rss_norm(dM),
            zeta_C1=_rss_norm(C_slices),
            zeta_C2=_rss_norm(dC),
            zeta_G=_rss_norm(dG),
            m2=eigvalsh(system.M(q))[-1],
        )

    per_q = jax.vmap(at)(jnp.asarray(qs))
    dF = jax.jacfwd(system.F)(jnp.zeros((n,), eye.dtype))
    return DynamicsConstants(**{k: jnp.max(v) for k, v in per_q.items()}, zeta_F=_rss_norm(dF))
