"""Robustness scores of the claims: how far a run is from violating a claim, signed (negative =
violated), in an exact form (the verdict's own comparison) and a smooth form (for gradients).

The rules (one home; ``SCORE_RULE`` is what a falsification folder and the report print):

- *envelope* (Theorems 1/2): ``min over saved t > 0 of kappa |y(0)| exp(-c t) - |y(t)|``, with the
  theorem's own ``kappa`` and rate ``c`` (``clx.simulation._decay.ENVELOPE_RULE``); negative exactly
  when ``envelope_violation_time`` finds a violation (a non-finite ``|y(t)|`` scores ``-inf``).
- *final margin* (parameter convergence, tracking at ``t1``): ``bound - value`` of the claim's own
  bound (``ZERO_TOL |theta|`` for ``|theta_tilde(t1)|``, ``max(1e-2 |e(0)|, 1e-4)`` for ``|e(t1)|``,
  the thresholds of ``clx.report._verdicts``; the caller passes them, this layer knows no verdict).

The smooth envelope score replaces the minimum over the saved grid by a soft-min at temperature
``tau``: ``-tau log sum exp(-m_t / tau)``. It is never above the exact score and at most
``tau log T`` below it (``T`` saved points), and it has a gradient everywhere. A search follows the
smooth score; every candidate it reports is judged by the exact one.

All functions are jax-traceable on one run's saved series; a batch is a ``jax.vmap``.
"""

import jax
import jax.numpy as jnp

from .._types import Array, Float, Scalar

NONFINITE_PENALTY = 1e6  # smooth score of a non-finite point: -NONFINITE_PENALTY * kappa |y(0)|

SCORE_RULE = (
    "Robustness scores, signed (negative = the claim is violated by the run): envelope margin = min over saved t > 0 "
    "of kappa |y(0)| exp(-c t) - |y(t)| (the theorem's own kappa and c; a non-finite |y| scores -inf); final margins "
    "= the claim's bound minus the final error. The search follows a smooth envelope score (soft-min at temperature "
    "tau over the saved grid: at most tau log T below the exact one, never above it); every reported score is exact."
)


def envelope_margins(ts: Float[Array, " T"], y: Float[Array, " T"], kappa, rate) -> Float[Array, " T"]:
    """``kappa y(0) exp(-rate t) - y(t)`` at every saved ``t`` (``+inf`` at ``t <= 0``, which the
    envelope test does not judge; ``-inf`` where ``y`` is not finite)."""
    ts, y = jnp.asarray(ts), jnp.asarray(y)
    margin = kappa * y[0] * jnp.exp(-rate * ts) - y
    margin = jnp.where(jnp.isfinite(y), margin, -jnp.inf)
    return jnp.where(ts > 0, margin, jnp.inf)


def envelope_score(ts: Float[Array, " T"], y: Float[Array, " T"], kappa, rate) -> Scalar:
    """The exact envelope margin: the smallest of ``envelope_margins`` (NaN where the theorem
    gives no ``kappa`` or rate, or ``y(0)`` is not finite, as ``envelope_violation_time``)."""
    defined = jnp.isfinite(kappa) & jnp.isfinite(rate) & jnp.isfinite(jnp.asarray(y)[0])
    return jnp.where(defined, jnp.min(envelope_margins(ts, y, kappa, rate)), jnp.nan)


def soft_min(values: Float[Array, " T"], temperature, where=None) -> Scalar:
    """``-tau log sum exp(-v / tau)`` over the entries ``where`` is true (all by default):
    between ``min v - tau log T`` and ``min v``. Excluded entries take no part, in the value or
    the gradient (they are weighted out, never set to infinity: ``0 * inf`` would poison the
    gradient)."""
    where = jnp.ones(values.shape, bool) if where is None else where
    safe = jnp.where(where, values, 0.0)
    return -temperature * jax.nn.logsumexp(-safe / temperature, b=where.astype(safe.dtype))


def smooth_envelope_score(ts: Float[Array, " T"], y: Float[Array, " T"], kappa, rate, temperature) -> Scalar:
    """The soft-min of ``envelope_margins`` over the saved ``t > 0`` at ``temperature`` (absolute,
    in units of ``|y|``; a scale, not part of the score: it is not differentiated). A non-finite
    point counts as a margin of ``-NONFINITE_PENALTY kappa |y(0)|`` (finite, so gradients stay
    finite; the exact score of such a run is ``-inf``)."""
    ts, y = jnp.asarray(ts), jnp.asarray(y)
    finite = jnp.isfinite(y)
    y_safe = jnp.where(finite, y, 0.0)
    margin = kappa * y_safe[0] * jnp.exp(-rate * ts) - y_safe
    margin = jnp.where(finite, margin, -NONFINITE_PENALTY * kappa * y_safe[0])
    return soft_min(margin, jax.lax.stop_gradient(temperature), where=ts > 0)


def final_margin(value, bound) -> Scalar:
    """``bound - value`` of a claim on a final error (``-inf`` when ``value`` is not finite: a
    failed run violates it)."""
    value = jnp.asarray(value)
    return jnp.where(jnp.isfinite(value), bound - value, -jnp.inf)
