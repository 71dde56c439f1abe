"""Rates judged against the theorem's own rate (clx/simulation/_decay.py): the decay-phase fit on
signals with a known rate and a known floor, the envelope test on signals that violate a known
envelope at a known time, the reveal time, and a law slower than its claim failing the verdict."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_report import table

import clx
from clx.report import _verdicts as V
from clx.simulation import decay_fit, decay_rate, envelope_reveal_time, envelope_violation_time, paper_rate
from clx.simulation._decay import MIN_DECADES, theorem_rate_metrics

TS = np.linspace(0.0, 30.0, 301)


@pytest.mark.parametrize("rate", [0.2, 0.5, 2.0, 5.0])
@pytest.mark.parametrize("floor", [0.0, 1e-5, 1e-3, 1e-2])
def test_the_decay_phase_fit_recovers_a_known_rate_within_1_percent(rate, floor):
    """``a exp(-c t) + floor`` with 0.1 % multiplicative noise: the fit returns ``c`` within 1 %, floor
    or not; a straight line through all of log x (the old ``fitted_rate``) is off by far more as soon as
    the floor holds for half the run."""
    if math.log10(1.0 / max(floor, math.exp(-rate * TS[-1]))) < MIN_DECADES + 0.2:
        pytest.skip("less than a decade of decay within the horizon: covered by the next test")
    noise = 1.0 + 1e-3 * np.random.default_rng(int(1e3 * rate) + int(1e6 * floor)).standard_normal(TS.size)
    x = (3.0 * np.exp(-rate * TS) + floor) * noise
    fit = jax.jit(decay_fit)(TS, x)
    assert float(fit["rate"]) == pytest.approx(rate, rel=1e-2)
    if floor >= 1e-3:
        assert float(fit["floor"]) == pytest.approx(floor, rel=5e-2)
    if 3.0 * np.exp(-rate * TS[-1] / 2) < floor:  # on the floor for half the run or more
        assert abs(float(clx.fitted_rate(TS, x)) / rate - 1) > 0.3


def test_a_horizon_without_a_decade_of_decay_gives_no_rate():
    assert np.isnan(float(decay_rate(TS, np.exp(-0.05 * TS))))  # 0.65 decades in 30 s
    assert np.isnan(float(decay_rate(TS, 0.1 * np.exp(-2.0 * TS) + 0.05)))  # 0.3 decades above the floor
    assert np.isnan(float(decay_rate(TS, np.exp(0.1 * TS))))  # growing
    assert float(decay_rate(TS, np.exp(-0.1 * TS))) == pytest.approx(0.1, rel=1e-6)  # 1.3 decades: enough


def test_the_decay_phase_starts_at_the_peak_and_ignores_an_oscillating_floor():
    x = (1.0 - np.exp(-3.0 * TS)) * np.exp(-0.5 * TS) + 1e-3 * (1.5 + np.sin(2.0 * TS))
    assert float(decay_rate(TS, x)) == pytest.approx(0.5, rel=2e-2)


def test_the_envelope_test_finds_a_known_violation_time():
    """``y = exp(-0.5 t)`` against ``2 exp(-t)``: violated from ``t = 2 ln 2`` on; against ``2 exp(-0.4 t)``
    never. The first saved time after the crossing is returned."""
    y = np.exp(-0.5 * TS)
    t_cross = 2.0 * math.log(2.0)
    expected = TS[np.argmax(TS > t_cross)]
    assert float(envelope_violation_time(TS, y, 2.0, 1.0)) == expected
    assert np.isnan(float(envelope_violation_time(TS, y, 2.0, 0.4)))
    assert np.isnan(float(envelope_violation_time(TS, y, 2.0, jnp.nan)))  # no rate: nothing tested
    assert float(envelope_violation_time(TS, y, 1.0, 1.0)) == TS[1]  # kappa = 1: exceeded at once
    y_bad = y.copy()
    y_bad[150:] = np.nan  # a run that failed at t = 15 violates it there
    assert float(envelope_violation_time(TS, y_bad, 2.0, 0.4)) == TS[150]


def test_the_reveal_time_is_where_the_envelope_meets_the_level():
    """Independent route: bisection on ``kappa y0 exp(-c t) - level``."""
    kappa, y0, c, level = 3.0, 1.5, 0.047, 0.13
    lo, hi = 0.0, 1e4
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if kappa * y0 * math.exp(-c * mid) > level else (lo, mid)
    assert float(envelope_reveal_time(y0, kappa, c, level)) == pytest.approx(lo, rel=1e-12)
    assert np.isnan(float(envelope_reveal_time(y0, kappa, jnp.nan, level)))
    assert float(paper_rate(0.047)) == pytest.approx(0.094)


def _batch(true_rate, claimed_rate, n=80, kappa=2.0, floor=1e-9):
    """Per-run columns measured by ``theorem_rate_metrics`` on signals decaying at ``true_rate`` (with
    a per-run spread), for a law that claims ``claimed_rate``."""
    rng = np.random.default_rng(0)
    scale, speed = rng.uniform(0.5, 1.5, (n, 1)), rng.uniform(1.0, 1.2, (n, 1))
    y = scale * np.exp(-true_rate * speed * TS) + floor
    measure = jax.jit(jax.vmap(lambda s: theorem_rate_metrics(TS, s, s, s, kappa, claimed_rate, 0)))
    df = table(n=n)
    for k, v in measure(y).items():
        df[k] = np.asarray(v, float)
    return df


def test_a_law_slower_than_its_claim_fails_the_rate_criterion():
    slow = _batch(true_rate=0.5, claimed_rate=1.0)
    assert np.isfinite(slow["envelope_violated_at"]).all()
    v = V.exponential_verdict(slow, False)
    assert v.verdict == V.FAILS and "violate the theorem's envelope" in v.reason
    honest = _batch(true_rate=0.5, claimed_rate=0.25)
    assert not np.isfinite(honest["envelope_violated_at"]).any()
    assert (honest["decay_rate_y"] / honest["rate_theorem"]).min() > 1.9  # measured / predicted
    assert V.exponential_verdict(honest, False).verdict == V.HOLDS
    # a law claiming more than it does, seen over a horizon too short to cross its envelope: not tested
    short = _batch(true_rate=0.5, claimed_rate=0.7, kappa=1e4)
    assert not np.isfinite(short["envelope_violated_at"]).any()
    assert (short["envelope_reveal_time"] > TS[-1]).all() and (short["decay_rate_y"] < 0.7).all()
    v = V.exponential_verdict(short, False)
    assert v.verdict == V.INCONCLUSIVE and "would decide" in v.reason


def test_fsfb_envelope_rate_is_gamma_over_two_lambda2():
    """Theorem 1 inside (kn01)/(kn02): ``gamma = min(min(alpha kp, kr) - 1/(4 kn1), k_theta lambda_ -
    1/(4 kn2))`` and ``lambda2 = max(kp, m2, 1/gamma_min) / 2``, by hand; NaN without the damping terms."""
    ctrl = clx.controllers.FSFB(alpha=2.0, kp=20.0, kr=20.0, gamma=5.0, k_theta=1.0, kn1=0.125, kn2=2.384)
    lam = 1.0487
    gamma = min(min(2.0 * 20.0, 20.0) - 1 / (4 * 0.125), 1.0 * lam - 1 / (4 * 2.384))
    lam2 = 0.5 * max(20.0, 4.0, 1 / 5.0)
    assert float(ctrl.envelope_rate(1.0, 4.0, 2, 5, lam)) == pytest.approx(gamma / (2 * lam2), rel=1e-12)
    # where the tracking term is the smaller one (k_n1 near its bound, a large k_theta)
    fast_cl = clx.controllers.FSFB(alpha=2.0, kp=20.0, kr=20.0, gamma=5.0, k_theta=10.0, kn1=0.02, kn2=2.384)
    gamma = min(20.0 - 1 / (4 * 0.02), 10.0 * lam - 1 / (4 * 2.384))
    assert gamma == pytest.approx(7.5)
    assert float(fast_cl.envelope_rate(1.0, 4.0, 2, 5, lam)) == pytest.approx(gamma / (2 * lam2), rel=1e-12)
    assert np.isnan(float(clx.controllers.FSFB().envelope_rate(1.0, 4.0, 2, 5, lam)))
    assert np.isnan(float(clx.controllers.OFBGradient().envelope_rate(1.0, 4.0, 2, 5, lam)))
