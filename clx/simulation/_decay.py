"""Rates judged against the theorem's own rate: a decay rate fitted over the decay phase only,
and the theorem's envelope ``kappa |y(0)| exp(-c t)`` tested with its own constants.

The rules (one home; the report prints ``DECAY_RULE`` and ``ENVELOPE_RULE``):

- *decay phase*: from the series' largest value before its last ``TAIL_FRACTION`` to ``t1``. Over
  it ``x(t) ~ a exp(-c t) + f`` is fitted in log space (the floor ``f`` is what the error settles
  at: parameter floor, residual tracking error, solver tolerance), so the plateau does not flatten
  the slope. The rate ``c`` is reported only when the decaying part spans at least
  ``MIN_DECADES`` decade(s) above the floor within the horizon: a horizon too short for a decade
  of decay gives NaN, never a rate.
- *settled level*: the median of the last ``TAIL_FRACTION`` of saved points.
- *envelope test*: the first saved ``t`` at which ``|y(t)| > kappa |y(0)| exp(-c t)``, with the
  theorem's ``kappa`` and rate ``c`` (NaN: never). A violation can only be seen once the envelope
  has fallen below the level the error settles at: ``log(kappa |y(0)| / level) / c``, the
  *reveal time*. A run without violation whose horizon ends before its reveal time, and whose
  decay phase is slower than ``c``, has not tested the bound.

All functions are jax-traceable on one run's saved series; a batch is a ``jax.vmap``.
"""

import jax
import jax.numpy as jnp

from .. import _linalg as linalg
from ._metrics import NOISE_FLOOR, fitted_rate
from ._robustness_score import envelope_margins, envelope_score
from .._types import Array, Float, Scalar

TAIL_FRACTION = 0.2
FLOOR_MARGIN = 10.0
MIN_DECADES = 1.0
MIN_POINTS = 5
FIT_ITERATIONS = 60

DECAY_RULE = (
    f"Rates are fitted over the decay phase only: from the series' largest value to t1, x(t) ~ a exp(-c t) + f in "
    f"log space (f: the floor the error settles at, so the plateau does not flatten the slope); c is reported only "
    f"when the decaying part spans >= {MIN_DECADES:g} decade(s) above f within the horizon (else no rate: the "
    f"horizon shows no decay phase to fit)."
)
ENVELOPE_RULE = (
    "The envelope test uses the theorem's own constants: the first saved t with |y(t)| > kappa |y(0)| exp(-c t), "
    "c = gamma / (2 lambda2) (V's bound square-rooted; the paper prints gamma / lambda2). A violation can only show "
    "once the envelope falls below the level |y| settles at, at the reveal time log(kappa |y(0)| / level) / c: a "
    "run whose horizon ends before it, and whose decay phase is slower than c, has not tested the bound."
)


MEASUREMENT_RULES = dict(decay=DECAY_RULE, envelope=ENVELOPE_RULE)  # recorded in every results manifest


def _tail_start(T: int) -> int:
    return min(max(int((1.0 - TAIL_FRACTION) * T), 1), T - 1)


def settled_level(x: Float[Array, " T"]) -> Scalar:
    """The median of the series' last ``TAIL_FRACTION`` of saved points (non-finite ones ignored)."""
    tail = x[_tail_start(x.shape[0]):]
    return jnp.nanmedian(jnp.where(jnp.isfinite(tail), tail, jnp.nan))


def _peak_index(ts, x):
    """Index of the series' largest finite value before its tail: where the decay phase starts."""
    index = jnp.arange(ts.shape[0])
    return jnp.argmax(jnp.where((index < _tail_start(ts.shape[0])) & jnp.isfinite(x), x, -jnp.inf))


def _log_model(params, ts):
    """``log(a exp(-c t) + f)`` with ``params = (log a, c, log f)``, and its Jacobian."""
    log_a, c, log_f = params
    decay = log_a - c * ts
    m = jnp.logaddexp(decay, log_f)
    share = jnp.exp(decay - m)  # d m / d log a
    return m, jnp.stack([share, -ts * share, 1.0 - share], axis=-1)


def decay_fit(ts: Float[Array, " T"], x: Float[Array, " T"]) -> dict[str, Scalar]:
    """``x(t) ~ a exp(-c t) + f`` fitted in log space over the decay phase (``DECAY_RULE``), by
    damped Gauss-Newton from a straight-line start. Returns ``rate`` (``c``, NaN when the decaying
    part spans less than ``MIN_DECADES`` decades above the floor within the horizon, or fewer than
    ``MIN_POINTS`` points qualify), ``floor`` (``f``) and ``decades``."""
    ts, x = jnp.asarray(ts), jnp.asarray(x)
    index = jnp.arange(ts.shape[0])
    i0 = _peak_index(ts, x)
    valid = (index >= i0) & jnp.isfinite(x) & (x > NOISE_FLOOR)
    w = valid.astype(ts.dtype)
    logx = jnp.log(jnp.where(valid, x, 1.0))
    t0 = ts[i0]
    tt = ts - t0
    # Start: the straight line through the upper half (in log) of the decay, the floor at the
    # tail's median.
    level = settled_level(x)
    upper = valid & (logx >= 0.5 * (logx[i0] + jnp.log(jnp.maximum(level, NOISE_FLOOR))))
    c0 = jnp.nan_to_num(fitted_rate(ts, jnp.where(upper, x, jnp.nan)), nan=0.0)
    c0 = jnp.maximum(c0, 1e-3 / jnp.maximum(ts[-1] - t0, 1e-12))
    params = jnp.stack([logx[i0], c0, jnp.log(jnp.maximum(level, NOISE_FLOOR))])

    def cost(p):
        m, _ = _log_model(p, tt)
        return jnp.sum(w * (logx - m) ** 2)

    def step(_, carry):
        p, mu = carry
        m, J = _log_model(p, tt)
        r = w * (logx - m)
        JTJ = (J * w[:, None]).T @ J
        g = J.T @ r
        trial = p + linalg.solve(JTJ + mu * (jnp.diag(jnp.diag(JTJ)) + 1e-12 * jnp.eye(3)), g)
        better = jnp.isfinite(cost(trial)) & (cost(trial) < cost(p))
        return jnp.where(better, trial, p), jnp.where(better, mu * 0.3, mu * 10.0)

    params, _ = jax.lax.fori_loop(0, FIT_ITERATIONS, step, (params, jnp.asarray(1e-2, ts.dtype)))
    log_a, c, log_f = params
    decades = (log_a - jnp.logaddexp(log_f, log_a - c * (ts[-1] - t0))) / jnp.log(10.0)
    ok = (jnp.sum(w) >= MIN_POINTS) & (decades >= MIN_DECADES) & (c > 0) & jnp.isfinite(c)
    return dict(rate=jnp.where(ok, c, jnp.nan), floor=jnp.exp(log_f), decades=decades)


def decay_rate(ts: Float[Array, " T"], x: Float[Array, " T"]) -> Scalar:
    """The decay rate of ``decay_fit``: positive = decaying; NaN when the horizon shows less than
    ``MIN_DECADES`` decades of decay above the floor."""
    return decay_fit(ts, x)["rate"]


def envelope_violation_time(ts: Float[Array, " T"], y: Float[Array, " T"], kappa, rate) -> Scalar:
    """First saved ``t > 0`` with ``y(t) > kappa y(0) exp(-rate t)`` (NaN: the envelope holds at
    every saved point, or ``rate``/``kappa`` is NaN: the theorem gives none). A non-finite ``y``
    counts as a violation."""
    ts, y = jnp.asarray(ts), jnp.asarray(y)
    violated = envelope_margins(ts, y, kappa, rate) < 0  # the envelope's one home: its signed margin
    first = ts[jnp.argmax(violated)]
    defined = jnp.isfinite(kappa) & jnp.isfinite(rate) & jnp.isfinite(y[0])
    return jnp.where(defined & jnp.any(violated), first, jnp.nan)


def envelope_reveal_time(y0, kappa, rate, level) -> Scalar:
    """``log(kappa y0 / level) / rate``: when the theorem's envelope falls to ``level`` (the level
    the error settles at), the earliest a violation of the bound can show. NaN without a rate."""
    ok = jnp.isfinite(rate) & (rate > 0) & (level > 0)
    return jnp.where(ok, jnp.log(kappa * y0 / jnp.where(ok, level, 1.0)) / jnp.where(ok, rate, 1.0), jnp.nan)


def paper_rate(rate) -> Scalar:
    """The rate the paper prints for the envelope, ``gamma / lambda2``: twice ``gamma / (2 lambda2)``
    (from ``V <= lambda2 |y|^2`` and ``V' <= -gamma |y|^2``, ``|y|`` decays at half ``V``'s rate)."""
    return 2.0 * rate


def theorem_rate_metrics(ts, e_norm, theta_tilde_norm, y_norm, kappa, rate, status) -> dict[str, Scalar]:
    """The per-sample columns that judge a run against its theorem's rate (``DECAY_RULE``,
    ``ENVELOPE_RULE``): ``decay_rate_e``, ``decay_rate_theta``, ``decay_rate_y`` (decay-phase fits);
    ``rate_theorem`` (the theorem's ``c``, NaN when it gives none); ``envelope_violated_at`` (first
    violation of the envelope with ``kappa`` and ``c``, NaN: none); ``envelope_margin`` (the exact
    robustness score of the envelope, ``clx.simulation._robustness_score``: negative exactly when
    ``envelope_violated_at`` is a time); ``y_settled`` (the level ``|y|``
    settles at); ``envelope_reveal_time``. A failed run has NaN everywhere except its violation
    time (a run that diverges violates the envelope)."""
    failed = status != 0
    nan = jnp.nan
    level = settled_level(y_norm)
    return dict(
        decay_rate_e=jnp.where(failed, nan, decay_rate(ts, e_norm)),
        decay_rate_theta=jnp.where(failed, nan, decay_rate(ts, theta_tilde_norm)),
        decay_rate_y=jnp.where(failed, nan, decay_rate(ts, y_norm)),
        rate_theorem=jnp.asarray(rate, ts.dtype),
        envelope_violated_at=envelope_violation_time(ts, y_norm, kappa, rate),
        envelope_margin=envelope_score(ts, y_norm, kappa, rate),
        y_settled=jnp.where(failed, nan, level),
        envelope_reveal_time=jnp.where(failed, nan, envelope_reveal_time(y_norm[0], kappa, rate, level)),
    )
