"""The bounding functions of the paper's lemma ``|Omega| <= rho1(|x|) |r|`` (FSFB) and
``|Omega| <= rho3(|z|) |z|`` (output feedback), derived from the plant's constants by the
appendix's route (OmegaBound5)/(OmegaBound6) and (OmegaBound7)/(geneOmega), never from the
recorded residuals. The route uses ``|e| <= |r| / alpha`` and ``|e'| <= |r|`` pointwise, which hold
only in the limit, so the lemma is measured along the runs rather than assumed
(``clx.simulation.lemma_metrics``).

Coefficients ``(c0, c1)`` of ``rho(s) = c0 + c1 s``, traceable.
"""

import jax.numpy as jnp

from ..systems._constants import DynamicsConstants


def appendix_rho1(c: DynamicsConstants, *, alpha, beta, zeta_d1) -> tuple:
    """``rho1 = xi1 + max(xi2, xi3) |x|`` of (OmegaBound6), with
    ``xi1 = (beta^2 + beta)(zeta_M1 zeta_d1 / alpha + m2) + beta (zeta_C2 zeta_d1^2 / alpha + 2 zeta_C1
    zeta_d1 + zeta_G / alpha + zeta_F)``, ``xi2 = (beta^2 + beta) zeta_M1``, ``xi3 = beta zeta_C1``
    (``alpha``: its smallest entry; ``zeta_d1 = sup |q_d'|``)."""
    a, b = jnp.min(alpha), beta
    xi1 = (b**2 + b) * (c.zeta_M1 * zeta_d1 / a + c.m2) + b * (
        c.zeta_C2 * zeta_d1**2 / a + 2 * c.zeta_C1 * zeta_d1 + c.zeta_G / a + c.zeta_F)
    return xi1, jnp.maximum((b**2 + b) * c.zeta_M1, b * c.zeta_C1)


def appendix_rho3(c: DynamicsConstants, *, alpha1, alpha2, beta, zeta_d1) -> tuple:
    """``rho3 = xi4 + xi5 |z|`` of (OmegaBound7)/(geneOmega), ``a = max(alpha1, alpha2)``:
    ``xi4 = (beta^2 + beta)(zeta_M1 zeta_d1 + m2 a) + beta (zeta_C2 zeta_d1^2 + 2 zeta_C1 zeta_d1 a +
    zeta_G + zeta_F a)``, ``xi5 = (beta^2 + beta) zeta_M1 a + beta zeta_C1 a^2``."""
    a, b = jnp.maximum(jnp.max(alpha1), jnp.max(alpha2)), beta
    xi4 = (b**2 + b) * (c.zeta_M1 * zeta_d1 + c.m2 * a) + b * (
        c.zeta_C2 * zeta_d1**2 + 2 * c.zeta_C1 * zeta_d1 * a + c.zeta_G + c.zeta_F * a)
    return xi4, (b**2 + b) * c.zeta_M1 * a + b * c.zeta_C1 * a**2
