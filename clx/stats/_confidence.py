"""Confidence statements for Monte Carlo verdicts (pure numpy/scipy/pandas, no JAX).

The randomized-verification toolkit of Tempo, Calafiore and Dabbene, *Randomized Algorithms for
Analysis and Control of Uncertain Systems* (Springer, 2nd ed. 2013), chapters 8-9:

- ``binomial_ci``: the exact two-sided Clopper-Pearson interval of a success fraction ``k / n``;
- ``chernoff_sample_size``: the number of runs after which the empirical fraction is within
  ``accuracy`` of the true probability with probability ``>= confidence`` (Hoeffding/Chernoff);
- ``zero_failure_bound`` / ``zero_failure_sample_size``: what zero failures in ``n`` runs proves;
- ``quantile_interval``: distribution-free (order-statistic) intervals for quantiles of a rate;
- ``roa_grid`` / ``certified_radius``: success probability per cell of a 2-D grid of sampled
  inputs, and the largest radius up to which success is certified.

Every interval is computed on plain arrays, so it serves a per-run table (``pandas``) as well as
a printed summary. ``confidence`` is always the two-sided level ``1 - alpha``; the lower end of a
two-sided interval is a one-sided bound at level ``1 - alpha / 2``.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
from scipy import stats as _sps

DEFAULT_CONFIDENCE = 0.95


def _check_level(name: str, value: float) -> float:
    value = float(value)
    if not 0.0 < value < 1.0:
        raise ValueError(f"{name} must lie strictly between 0 and 1, got {value}")
    return value


def _check_threshold(value: float) -> float:
    value = float(value)
    if not 0.0 < value <= 1.0:
        raise ValueError(f"threshold must lie in (0, 1], got {value}")
    return value


def _counts(k, n) -> tuple[np.ndarray, np.ndarray]:
    k, n = np.broadcast_arrays(np.asarray(k), np.asarray(n))
    if np.any(np.asarray(k) != np.round(k)) or np.any(np.asarray(n) != np.round(n)):
        raise ValueError("k and n must be whole numbers (counts of runs)")
    k, n = k.astype(float), n.astype(float)
    if np.any((k < 0) | (k > n)):
        raise ValueError(f"need 0 <= k <= n, got k={k.tolist()}, n={n.tolist()}")
    return k, n


def binomial_ci(k, n, confidence: float = DEFAULT_CONFIDENCE) -> tuple[np.ndarray, np.ndarray]:
    """Exact two-sided Clopper-Pearson interval ``(lo, hi)`` for a binomial probability from ``k``
    successes in ``n`` trials, vectorised over broadcastable arrays ``k``, ``n``.

    ``lo = Beta^{-1}(alpha/2; k, n-k+1)`` (0 when ``k = 0``), ``hi = Beta^{-1}(1-alpha/2; k+1, n-k)``
    (1 when ``k = n``), ``alpha = 1 - confidence``. Its coverage is ``>= confidence`` for every
    true probability. ``n = 0`` gives ``(nan, nan)``. Returns floats for scalar input."""
    alpha = 1.0 - _check_level("confidence", confidence)
    k, n = _counts(k, n)
    empty = n == 0
    with np.errstate(invalid="ignore", divide="ignore"):
        lo = np.where(k > 0, _sps.beta.ppf(alpha / 2, np.maximum(k, 1), n - k + 1), 0.0)
        hi = np.where(k < n, _sps.beta.ppf(1 - alpha / 2, k + 1, np.maximum(n - k, 1)), 1.0)
    lo, hi = np.where(empty, np.nan, lo), np.where(empty, np.nan, hi)
    if lo.ndim == 0:
        return float(lo), float(hi)
    return lo, hi


def fraction_ci(mask, confidence: float = DEFAULT_CONFIDENCE) -> dict[str, float]:
    """``{k, n, fraction, ci_lo, ci_hi}`` of a boolean per-run column (a NaN counts as False: a run
    whose criterion could not be evaluated did not meet it)."""
    m = np.asarray(mask)
    m = np.where(pd.isna(m), False, m).astype(bool)
    k, n = int(m.sum()), int(m.size)
    lo, hi = binomial_ci(k, n, confidence)
    return dict(k=k, n=n, fraction=k / n if n else math.nan, ci_lo=lo, ci_hi=hi)


def chernoff_sample_size(accuracy: float, confidence: float) -> int:
    """Runs needed so that the empirical success fraction is within ``accuracy`` of the true
    probability with probability ``>= confidence``, whatever that probability is:

        N >= ln(2 / delta) / (2 accuracy^2),   delta = 1 - confidence

    the two-sided additive Chernoff-Hoeffding bound ``P(|p_hat - p| > eps) <= 2 exp(-2 N eps^2)``
    (the additive Chernoff bound of Tempo, Calafiore and Dabbene 2013, used there to size Monte
    Carlo estimates of a probability; Hoeffding 1963 for the inequality). One-sided statements
    need only ``ln(1 / delta)``; this is the two-sided count. Returns the smallest such integer."""
    eps = _check_level("accuracy", accuracy)
    delta = 1.0 - _check_level("confidence", confidence)
    return int(math.ceil(math.log(2.0 / delta) / (2.0 * eps * eps)))


def zero_failure_bound(n, confidence: float = DEFAULT_CONFIDENCE):
    """Upper bound on the failure probability proved by zero failures in ``n`` runs, at one-sided
    level ``confidence``: the ``p`` with ``(1 - p)^n = 1 - confidence``, i.e.
    ``1 - (1 - confidence)^(1/n)`` (the one-sided Clopper-Pearson bound at ``k = 0``; about
    ``ln(1 / (1 - confidence)) / n``, the "rule of three" ``3 / n`` at 95 %). ``n = 0`` gives 1."""
    delta = 1.0 - _check_level("confidence", confidence)
    n = np.asarray(n, float)
    if np.any(n < 0):
        raise ValueError(f"n must be >= 0, got {n.tolist()}")
    with np.errstate(divide="ignore"):
        bound = np.where(n > 0, -np.expm1(np.log(delta) / np.where(n > 0, n, 1.0)), 1.0)
    return float(bound) if bound.ndim == 0 else bound


def zero_failure_sample_size(accuracy: float, confidence: float) -> int:
    """Smallest ``n`` such that zero failures in ``n`` runs bound the failure probability by
    ``accuracy`` at one-sided level ``confidence``: ``n >= ln(1/delta) / ln(1/(1 - accuracy))``
    (Tempo, Bai and Dabbene, Systems & Control Letters 30, 1997, the worst-case sample bound,
    restated in Tempo, Calafiore and Dabbene 2013; at most ``ln(1/delta) / accuracy``)."""
    eps = _check_level("accuracy", accuracy)
    delta = 1.0 - _check_level("confidence", confidence)
    return int(math.ceil(math.log(1.0 / delta) / -math.log1p(-eps)))


def smallest_clearing_batch(threshold: float, confidence: float = DEFAULT_CONFIDENCE) -> int:
    """Smallest ``n`` whose all-successful batch (``n`` of ``n``) has a two-sided Clopper-Pearson
    lower bound (``binomial_ci`` at ``confidence``) of at least ``threshold``: the fewest runs that
    can clear it. Found by doubling and bisection on ``binomial_ci`` itself."""
    threshold = _check_level("threshold", threshold)

    def clears(n):
        return binomial_ci(n, n, confidence)[0] >= threshold

    hi = 1
    while not clears(hi):
        hi *= 2
    lo = hi // 2  # does not clear (or 0)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if clears(mid) else (mid, hi)
    return hi


def order_statistic_ranks(n: int, q: float, confidence: float = DEFAULT_CONFIDENCE) -> tuple[int, int, float]:
    """1-based ranks ``(l, u)`` and the coverage of the interval ``[x_(l), x_(u)]`` for the
    ``q``-quantile of ``n`` i.i.d. samples. With ``B ~ Binomial(n, q)`` (the number of samples
    below the quantile), ``P(x_(l) <= xi_q <= x_(u)) >= P(l <= B <= u - 1)``, with equality for a
    continuous distribution. ``l`` is the largest rank with ``P(B <= l - 1) <= alpha / 2`` and
    ``u`` the smallest with ``P(B >= u) <= alpha / 2``, so the coverage is ``>= confidence``
    (``B`` counts the samples below ``xi_q``; ``x_(l) > xi_q`` iff ``B <= l - 1``).
    ``(0, 0, nan)`` when ``n`` is too small for such ranks to exist (``l < 1`` or ``u > n``)."""
    alpha = 1.0 - _check_level("confidence", confidence)
    q = _check_level("q", q)
    n = int(n)
    if n < 1:
        return 0, 0, math.nan
    cdf = _sps.binom.cdf(np.arange(n + 1), n, q)  # cdf[j] = P(B <= j)
    # x_(l) > xi_q iff B <= l - 1; x_(u) < xi_q iff B >= u (continuous case).
    # l - 1 = largest j with P(B <= j) <= alpha/2; u - 1 = smallest j with P(B >= j + 1) <= alpha/2.
    below = np.flatnonzero(cdf[:-1] <= alpha / 2)
    l = int(below[-1]) + 1 if below.size else 0
    above = np.flatnonzero(1.0 - cdf[:-1] <= alpha / 2)  # index j-1 for rank j
    u = int(above[0]) + 1 if above.size else n + 1
    if l < 1 or u > n or l > u:
        return 0, 0, math.nan
    coverage = float(cdf[u - 1] - cdf[l - 1])
    return l, u, coverage


def quantile_interval(x, q: float, confidence: float = DEFAULT_CONFIDENCE) -> dict[str, float]:
    """Sample ``q``-quantile of ``x`` with its distribution-free order-statistic interval:
    ``{q, estimate, ci_lo, ci_hi, coverage, n}``. NaN entries of ``x`` (failed runs) are left out
    and ``n`` counts the rest. ``ci_lo``/``ci_hi``/``coverage`` are NaN when ``n`` is too small
    (95 %: the median needs ``n >= 6``, the 5 % and 95 % quantiles ``n >= 72``); the estimate
    (``numpy.quantile``, linear) is NaN only when ``n = 0``."""
    values = np.asarray(x, float).ravel()
    values = np.sort(values[~np.isnan(values)])
    n = values.size
    l, u, coverage = order_statistic_ranks(n, q, confidence)
    estimate = float(np.quantile(values, q)) if n else math.nan
    lo, hi = (float(values[l - 1]), float(values[u - 1])) if l else (math.nan, math.nan)
    return dict(q=float(q), estimate=estimate, ci_lo=lo, ci_hi=hi, coverage=coverage, n=n)


def quantile_intervals(x, qs=(0.05, 0.5, 0.95), confidence: float = DEFAULT_CONFIDENCE) -> pd.DataFrame:
    """``quantile_interval`` for several quantiles, one row each (index ``q``)."""
    return pd.DataFrame([quantile_interval(x, q, confidence) for q in qs]).set_index("q")


def _edges(name: str, values: np.ndarray, edges) -> np.ndarray:
    if np.ndim(edges) == 0:
        count = int(edges)
        if count < 1:
            raise ValueError(f"{name}: the number of bins must be >= 1, got {edges}")
        top = float(np.max(values)) if values.size else 1.0
        return np.linspace(0.0, top if top > 0 else 1.0, count + 1)
    e = np.asarray(edges, float)
    if e.ndim != 1 or e.size < 2 or not np.all(np.diff(e) > 0):
        raise ValueError(f"{name}: edges must be a strictly increasing vector of >= 2 values, got {e.tolist()}")
    return e


def _bin_index(values: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Bin ``i`` holds ``edges[i] <= v < edges[i+1]``; the last bin also holds ``v = edges[-1]``;
    values outside the edges (or NaN) get -1."""
    idx = np.searchsorted(edges, values, side="right") - 1
    idx = np.where(values == edges[-1], edges.size - 2, idx)
    return np.where((idx >= 0) & (idx < edges.size - 1) & ~np.isnan(values), idx, -1)


def _success(success, size: int) -> np.ndarray:
    s = np.asarray(success)
    if s.shape != (size,):
        raise ValueError(f"success must have one entry per sample ({size}), got shape {s.shape}")
    return np.where(pd.isna(s), False, s).astype(bool) if s.dtype == object else s.astype(bool)


def roa_grid(
    x, y, success, x_edges=8, y_edges=8, threshold: float = 0.95, confidence: float = DEFAULT_CONFIDENCE
) -> pd.DataFrame:
    """Region-of-attraction map: success probability per cell of a 2-D grid of two sampled inputs
    (e.g. ``|e(0)|`` and ``|theta_tilde(0)|``).

    ``x_edges``/``y_edges``: bin edges, or a number of equal bins over ``[0, max]``. Samples outside
    the grid or with a NaN coordinate are left out. One row per cell (all cells, empty ones with
    ``n = 0``): ``ix, iy, x_lo, x_hi, y_lo, y_hi, n, k, fraction, ci_lo, ci_hi, certified``, where
    ``certified`` is ``ci_lo >= threshold`` (False for an empty cell)."""
    _check_threshold(threshold)
    x, y = np.asarray(x, float).ravel(), np.asarray(y, float).ravel()
    if x.shape != y.shape:
        raise ValueError(f"x and y must have the same length, got {x.size} and {y.size}")
    s = _success(success, x.size)
    xe, ye = _edges("x_edges", x[~np.isnan(x)], x_edges), _edges("y_edges", y[~np.isnan(y)], y_edges)
    ix, iy = _bin_index(x, xe), _bin_index(y, ye)
    inside = (ix >= 0) & (iy >= 0)
    nx, ny = xe.size - 1, ye.size - 1
    flat = ix[inside] * ny + iy[inside]
    n = np.bincount(flat, minlength=nx * ny)
    k = np.bincount(flat, weights=s[inside].astype(float), minlength=nx * ny).astype(int)
    lo, hi = binomial_ci(k, n, confidence)
    gx, gy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    gx, gy = gx.ravel(), gy.ravel()
    with np.errstate(invalid="ignore", divide="ignore"):
        fraction = np.where(n > 0, k / np.maximum(n, 1), np.nan)
    return pd.DataFrame(
        dict(
            ix=gx, iy=gy, x_lo=xe[gx], x_hi=xe[gx + 1], y_lo=ye[gy], y_hi=ye[gy + 1], n=n, k=k,
            fraction=fraction, ci_lo=lo, ci_hi=hi, certified=(n > 0) & (np.nan_to_num(lo) >= threshold),
        )
    )


RADIUS_RULES = ("bins", "pooled")


def certified_radius(
    radius, success, edges, threshold: float = 0.95, confidence: float = DEFAULT_CONFIDENCE, rule: str = "bins"
) -> dict:
    """The largest radius up to which success is certified, from a per-sample radius (e.g.
    ``|e(0)|``, or the norm of the sampled initial condition) and success flag.

    ``edges`` ``r_0 < r_1 < ... < r_m`` (or a number of equal bins over ``[0, max]``) cut the radius
    into shells ``[r_{j-1}, r_j)``. The certified radius is the largest ``r_j`` such that for every
    ``i <= j`` the exact lower confidence bound clears ``threshold``:

    - ``rule="bins"``: of the success fraction in shell ``i`` (each shell must clear on its own;
      an empty shell does not clear);
    - ``rule="pooled"``: of the success fraction over the whole ball ``radius < r_i``.

    ``r_0`` (usually 0) when the first shell/ball fails. Both rules stop at the first failure, so a
    radius beyond the true one is reported only if the first shell (ball) whose true probability
    is below ``threshold`` clears anyway: probability ``<= alpha / 2`` (``alpha = 1 - confidence``)
    for the whole procedure, with no correction for the number of shells. ``pooled`` certifies the
    average over the sampled distribution inside the ball, not every point of it; ``bins`` is
    stricter (a shell needs ``>= 72`` all-successful samples to clear 0.95 at 95 %).

    Returns ``{radius, rule, threshold, confidence, table}``; ``table`` has one row per shell:
    ``r_lo, r_hi, n, k, ci_lo`` (of the shell or ball as the rule says) and ``clears``."""
    if rule not in RADIUS_RULES:
        raise ValueError(f"rule must be one of {RADIUS_RULES}, got {rule!r}")
    _check_threshold(threshold)
    r = np.asarray(radius, float).ravel()
    s = _success(success, r.size)
    e = _edges("edges", r[~np.isnan(r)], edges)
    idx = _bin_index(r, e)
    inside = idx >= 0
    m = e.size - 1
    n = np.bincount(idx[inside], minlength=m)
    k = np.bincount(idx[inside], weights=s[inside].astype(float), minlength=m).astype(int)
    if rule == "pooled":
        n, k = np.cumsum(n), np.cumsum(k)
    lo, _ = binomial_ci(k, n, confidence)
    clears = (n > 0) & (np.nan_to_num(lo) >= threshold)
    first_fail = int(np.argmin(clears)) if not np.all(clears) else m
    table = pd.DataFrame(dict(r_lo=e[:-1], r_hi=e[1:], n=n, k=k, ci_lo=lo, clears=clears))
    return dict(radius=float(e[first_fail]), rule=rule, threshold=threshold, confidence=confidence, table=table)
