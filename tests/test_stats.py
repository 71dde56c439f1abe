import math

import numpy as np
import pandas as pd
import pytest
from scipy import stats as sps

import clx

S = clx.stats


@pytest.mark.parametrize("n", [1, 2, 7, 24, 100])
def test_binomial_ci_against_scipy_binomtest(n):
    for k in range(n + 1):
        for conf in (0.9, 0.95, 0.999):
            ref = sps.binomtest(k, n).proportion_ci(confidence_level=conf, method="exact")
            lo, hi = S.binomial_ci(k, n, conf)
            assert lo == pytest.approx(ref.low, abs=1e-12) and hi == pytest.approx(ref.high, abs=1e-12)


def test_binomial_ci_edge_cases_in_closed_form():
    # k = 0: lo = 0, hi solves (1 - p)^n = alpha/2; k = n: hi = 1, lo solves p^n = alpha/2.
    alpha = 0.05
    for n in (1, 3, 24, 500):
        lo, hi = S.binomial_ci(0, n)
        assert lo == 0.0 and hi == pytest.approx(1 - (alpha / 2) ** (1 / n), rel=1e-12)
        lo, hi = S.binomial_ci(n, n)
        assert hi == 1.0 and lo == pytest.approx((alpha / 2) ** (1 / n), rel=1e-12)
    # n = 1, k = 0: [0, 0.975]; k = 1: [0.025, 1]
    assert S.binomial_ci(0, 1) == pytest.approx((0.0, 0.975))
    assert S.binomial_ci(1, 1) == pytest.approx((0.025, 1.0))
    lo, hi = S.binomial_ci(0, 0)
    assert math.isnan(lo) and math.isnan(hi)


def test_binomial_ci_vectorised_equals_scalar_calls():
    k = np.array([[0, 3, 10], [1, 5, 24]])
    n = np.array([10, 24, 24])
    lo, hi = S.binomial_ci(k, n)
    assert lo.shape == (2, 3)
    for idx in np.ndindex(k.shape):
        assert (lo[idx], hi[idx]) == S.binomial_ci(int(k[idx]), int(n[idx[1]]))


def test_binomial_ci_rejects_bad_counts():
    with pytest.raises(ValueError, match="0 <= k <= n"):
        S.binomial_ci(5, 3)
    with pytest.raises(ValueError, match="whole numbers"):
        S.binomial_ci(1.5, 3)
    with pytest.raises(ValueError, match="confidence"):
        S.binomial_ci(1, 3, confidence=1.0)


def test_binomial_ci_coverage_exact_and_by_simulation():
    n = 30
    lo, hi = S.binomial_ci(np.arange(n + 1), n)
    pmf_k = np.arange(n + 1)
    # exact coverage over a grid of true p: sum of pmf over the k whose interval holds p
    for p in np.linspace(0.01, 0.99, 99):
        covered = (lo <= p) & (p <= hi)
        assert sps.binom.pmf(pmf_k, n, p)[covered].sum() >= 0.95 - 1e-12
    # by simulation at a few p (3 standard errors of slack)
    rng = np.random.default_rng(1)
    draws = 20000
    for p in (0.05, 0.5, 0.9):
        k = rng.binomial(n, p, size=draws)
        cov = np.mean((lo[k] <= p) & (p <= hi[k]))
        assert cov >= 0.95 - 3 * math.sqrt(0.05 * 0.95 / draws)


def test_fraction_ci_counts_nan_as_not_met():
    out = S.fraction_ci(pd.Series([True, False, None, True], dtype=object))
    assert (out["k"], out["n"]) == (2, 4)
    assert (out["ci_lo"], out["ci_hi"]) == S.binomial_ci(2, 4)
    floats = S.fraction_ci(np.array([1.0, np.nan, 0.0, 1.0]))  # a float NaN too (astype(bool) would say True)
    assert (floats["k"], floats["n"]) == (2, 4)


def test_chernoff_sample_size_by_hand():
    # eps = 0.01, delta = 0.001: ln(2 / 0.001) = ln 2 + 3 ln 10 = 0.693147 + 6.907755 = 7.600902;
    # / (2 * 0.01^2) = 7.600902 / 0.0002 = 38004.51 -> 38005.
    assert S.chernoff_sample_size(0.01, 0.999) == 38005
    # eps = 0.05, delta = 0.05: ln 40 = 3.688879; / 0.005 = 737.78 -> 738.
    assert S.chernoff_sample_size(0.05, 0.95) == 738
    # the smallest N with 2 exp(-2 N eps^2) <= delta
    for eps, conf in ((0.01, 0.999), (0.02, 0.95), (0.1, 0.99)):
        N = S.chernoff_sample_size(eps, conf)
        assert 2 * math.exp(-2 * N * eps**2) <= 1 - conf < 2 * math.exp(-2 * (N - 1) * eps**2)
    with pytest.raises(ValueError, match="accuracy"):
        S.chernoff_sample_size(0.0, 0.95)


def test_zero_failure_bound_and_sample_size_by_hand():
    # n = 24 at 95 %: ln 0.05 = -2.995732; / 24 = -0.124822; exp = 0.882654; 1 - 0.882654 = 0.117346
    assert S.zero_failure_bound(24) == pytest.approx(0.117346, abs=1e-6)
    # the one-sided 95 % bound is the upper end of the two-sided 90 % Clopper-Pearson interval at k = 0
    for n in (1, 24, 300):
        assert S.zero_failure_bound(n, 0.95) == pytest.approx(S.binomial_ci(0, n, 0.90)[1], rel=1e-10)
    assert S.zero_failure_bound(1000) < 3 / 1000  # "rule of three"
    assert S.zero_failure_bound(0) == 1.0
    # eps = 0.05 at 95 %: ln 20 / -ln 0.95 = 2.995732 / 0.051293 = 58.40 -> 59
    assert S.zero_failure_sample_size(0.05, 0.95) == 59
    assert 0.95**59 <= 0.05 < 0.95**58


def _brute_force_ranks(n, q, conf):
    """Enumerate rank pairs with exact rational binomial probabilities."""
    from fractions import Fraction

    qf = Fraction(q).limit_denominator(10**6)
    pmf = [math.comb(n, j) * qf**j * (1 - qf) ** (n - j) for j in range(n + 1)]
    half = Fraction(1 - conf).limit_denominator(10**6) / 2
    # miss low: x_(l) above the quantile <=> fewer than l samples below it
    ls = [l for l in range(1, n + 1) if sum(pmf[:l]) <= half]
    us = [u for u in range(1, n + 1) if sum(pmf[u:]) <= half]
    if not ls or not us:
        return None
    l, u = max(ls), min(us)
    return l, u, float(sum(pmf[l:u]))


@pytest.mark.parametrize("n", [5, 6, 10, 24, 71, 72, 150])
def test_order_statistic_ranks_against_brute_force(n):
    for q in (0.05, 0.5, 0.95):
        got = S.order_statistic_ranks(n, q)
        ref = _brute_force_ranks(n, q, 0.95)
        if ref is None:
            assert got[:2] == (0, 0) and math.isnan(got[2])
        else:
            assert got[:2] == ref[:2] and got[2] == pytest.approx(ref[2], rel=1e-9) and got[2] >= 0.95


def test_quantile_interval_coverage_by_simulation_and_nan_safety():
    rng = np.random.default_rng(2)
    n, reps = 80, 3000
    true = {q: -math.log(1 - q) for q in (0.05, 0.5, 0.95)}  # exponential(1) quantiles
    hits = {q: 0 for q in true}
    for _ in range(reps):
        x = rng.exponential(size=n)
        for q in true:
            out = S.quantile_interval(x, q)
            hits[q] += out["ci_lo"] <= true[q] <= out["ci_hi"]
    for q in true:
        assert hits[q] / reps >= 0.95 - 3 * math.sqrt(0.05 * 0.95 / reps)
    # NaNs are left out; too few samples give NaN bounds but a finite estimate
    x = np.array([3.0, np.nan, 1.0, 2.0, 5.0, 4.0, 6.0, np.nan])
    out = S.quantile_interval(x, 0.5)
    assert out["n"] == 6 and out["estimate"] == 3.5 and (out["ci_lo"], out["ci_hi"]) == (1.0, 6.0)
    out = S.quantile_interval(x, 0.05)
    assert math.isnan(out["ci_lo"]) and math.isnan(out["ci_hi"]) and np.isfinite(out["estimate"])
    table = S.quantile_intervals(np.arange(100.0))
    assert list(table.index) == [0.05, 0.5, 0.95] and table.loc[0.5, "ci_lo"] == 39.0  # rank 40


def test_roa_grid_on_synthetic_data():
    # 4 x 3 cells, 100 samples per cell on a regular lattice; success iff x < 0.5.
    xs = (np.arange(40) + 0.5) / 40  # 10 per x-cell of width 0.25
    ys = (np.arange(30) + 0.5) / 10  # 10 per y-cell of width 1 on [0, 3]
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    X, Y = X.ravel(), Y.ravel()
    success = X < 0.5
    grid = S.roa_grid(X, Y, success, x_edges=[0, 0.25, 0.5, 0.75, 1.0], y_edges=3, threshold=0.95)
    assert len(grid) == 12 and np.all(grid["n"] == 100)
    counts, _, _ = np.histogram2d(X, Y, bins=[[0, 0.25, 0.5, 0.75, 1.0], [0, 1, 2, 3]])
    np.testing.assert_array_equal(grid["n"].to_numpy(), counts.ravel())
    np.testing.assert_array_equal(grid["certified"].to_numpy(), grid["x_hi"].to_numpy() <= 0.5)
    good = grid[grid["x_hi"] <= 0.5]
    assert np.all(good["fraction"] == 1.0)
    np.testing.assert_allclose(good["ci_lo"], 0.025 ** (1 / 100), rtol=1e-12)  # k = n = 100
    assert np.all(grid[grid["x_lo"] >= 0.5]["ci_hi"] < 0.05)
    # a stricter threshold than 0.025^(1/100) = 0.9638 certifies nothing
    assert not S.roa_grid(X, Y, success, [0, 0.25, 0.5, 0.75, 1.0], 3, threshold=0.97)["certified"].any()
    # samples outside the grid and NaN coordinates are left out
    grid2 = S.roa_grid(np.r_[X, 5.0, np.nan], np.r_[Y, 1.0, 1.0], np.r_[success, True, True],
                       [0, 0.25, 0.5, 0.75, 1.0], [0, 1, 2, 3])
    np.testing.assert_array_equal(grid2["n"], grid["n"])


def test_certified_radius_bins_and_pooled():
    # 200 samples per shell of width 0.1 on [0, 1]; all succeed below 0.6; the shell [0.6, 0.7)
    # has 2 failures in 200; everything beyond 0.7 fails.
    r = np.repeat(np.arange(10) / 10 + 0.05, 200)
    success = r < 0.6
    shell = np.flatnonzero((r > 0.6) & (r < 0.7))
    success[shell[2:]] = True
    edges = np.linspace(0, 1, 11)
    bins = S.certified_radius(r, success, edges, rule="bins")
    pooled = S.certified_radius(r, success, edges, rule="pooled")
    # shell [0.6, 0.7): 198 / 200, lower bound below 0.95? (beta quantile computed directly)
    lo_shell = sps.beta.ppf(0.025, 198, 3)
    lo_ball = sps.beta.ppf(0.025, 1398, 3)  # ball r < 0.7: 1398 / 1400
    assert lo_shell > 0.95 and lo_ball > 0.95  # both clear: the radius is 0.7 under both rules
    assert bins["radius"] == pytest.approx(0.7) and pooled["radius"] == pytest.approx(0.7)
    # with 12 failures in the shell: the shell fails (188/200), the ball still clears (1388/1400)
    success[shell[:12]] = False
    assert sps.beta.ppf(0.025, 188, 13) < 0.95 < sps.beta.ppf(0.025, 1388, 13)
    assert S.certified_radius(r, success, edges, rule="bins")["radius"] == pytest.approx(0.6)
    assert S.certified_radius(r, success, edges, rule="pooled")["radius"] == pytest.approx(0.7)
    # nothing certified: the inner edge
    assert S.certified_radius(r, np.zeros_like(success), edges)["radius"] == 0.0
    table = bins["table"]
    assert list(table.columns) == ["r_lo", "r_hi", "n", "k", "ci_lo", "clears"] and len(table) == 10
    with pytest.raises(ValueError, match="rule must be one of"):
        S.certified_radius(r, success, edges, rule="ball")
    with pytest.raises(ValueError, match="strictly increasing"):
        S.certified_radius(r, success, [0, 0.5, 0.5])
