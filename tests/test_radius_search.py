"""The radius search (issue 27): a synthetic success function with a known edge, and a closed loop
whose region is known analytically (a saturated input against an unstable mode)."""

import math

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from clx.simulation._attraction import attraction_metrics
from clx.simulation._saturation import saturate
from clx.stats import binomial_ci, search_radius, smallest_clearing_batch

N = smallest_clearing_batch(0.95, 0.95)  # the planner's runs per probe (72)


def _synthetic(edge, p_out, seed=0):
    rng = np.random.default_rng(seed)
    calls = []

    def probe(radius, phase):
        calls.append(radius)
        p = 1.0 if radius < edge else p_out
        return int(rng.binomial(N, p))

    return probe, calls


@pytest.mark.parametrize("edge, start", [(3.3, 0.25), (0.7, 1.0), (11.0, 0.5)])
def test_a_known_edge_is_found_within_one_bisection_step(edge, start):
    probe, calls = _synthetic(edge, p_out=0.6)
    res = search_radius(probe, start=start, r_max=64.0, n=N, bisections=5)
    assert not res.censored
    assert res.lo < edge <= res.hi  # the edge in the final bracket
    expand = [p for p in res.probes if p.phase == "expand"]
    assert [p.passed for p in expand] == [True] * (len(expand) - 1) + [False]
    first_bracket = expand[-1].radius - (expand[-2].radius if len(expand) > 1 else 0.0)
    assert res.hi - res.lo == pytest.approx(first_bracket / 2**5, rel=1e-12)  # one (the last) bisection step wide
    assert all(p.n == N for p in res.probes) and len(calls) == len(res.probes)  # the planned runs, every probe
    assert sum(p.phase == "bisect" for p in res.probes) == 5
    for p in res.probes:  # each probe's interval is the exact one, and passing is its lower end >= 0.95
        lo, hi = binomial_ci(p.k, p.n, 0.95)
        assert (p.ci_lo, p.ci_hi) == (lo, hi) and p.passed == (lo >= 0.95)


def test_success_everywhere_is_censored_and_too_few_runs_are_refused():
    probe, _ = _synthetic(math.inf, p_out=0.0)
    res = search_radius(probe, start=1.0, r_max=8.0, n=N, bisections=3)
    assert res.censored and res.radius == 8.0 and math.isinf(res.hi)
    assert [p.radius for p in res.probes] == [1.0, 2.0, 4.0, 8.0]
    with pytest.raises(ValueError, match="at least 72"):
        search_radius(probe, start=1.0, r_max=8.0, n=N - 1)


@pytest.mark.slow
def test_a_saturated_scalar_loop_has_its_analytic_region():
    """``x' = a x + sat(-k x, u_max)``, ``a = 1 > 0`` (unstable mode), ``k = 3``: from ``|x(0)| < u_max / a``
    the input wins and ``x -> 0``; from beyond it ``x`` runs away. True edge ``R = u_max / a = 1``."""
    a, k, umax, t1 = 1.0, 3.0, 1.0, 20.0
    ts = jnp.linspace(0.0, t1, 81)
    signs = jnp.where(jax.random.bernoulli(jax.random.PRNGKey(0), 0.5, (N,)), 1.0, -1.0)  # the unit "sphere" {-1, 1}

    def one(x0):
        term = diffrax.ODETerm(lambda t, x, _: a * x + saturate(-k * x, umax))
        sol = diffrax.diffeqsolve(term, diffrax.Tsit5(), 0.0, t1, 0.01, x0, saveat=diffrax.SaveAt(ts=ts),
                                  stepsize_controller=diffrax.PIDController(rtol=1e-9, atol=1e-12), max_steps=100000)
        status = jnp.where(sol.result == diffrax.RESULTS.successful, 0, 1)
        return attraction_metrics(ts, jnp.abs(sol.ys), status, ball=0.05, settle_time=t1 / 2)["attracted"]

    batch = jax.jit(jax.vmap(one))
    res = search_radius(lambda r, _: int(np.sum(batch(r * signs))), start=0.3, r_max=8.0, n=N, bisections=4)
    assert res.lo < umax / a <= res.hi
    assert res.hi - res.lo <= 0.6 / 2**3  # the bracket shrank as bisection says


SEARCH = dict(name="s", n_samples=72, t1=6.0, system={"name": "two_link_planar"},
              controller={"name": "fsfb", "gains": {"kn1": {"grid": [0.1, 1.0]}}},
              sampling={"shell": {"e0": 1.0}}, success={"attraction": {"ball": 0.05}}, search={"r_max": 8.0})


@pytest.mark.parametrize("change, path, fragment", [
    (dict(n_samples=50), "n_samples", "at least 72"),
    (dict(sampling={}), "sampling.shell", "required by search"),
    (dict(sampling={"shell": {"e0": {"grid": [1.0, 2.0]}}}), "sampling.shell.e0", "must not be a grid"),
    (dict(success={}), "success.attraction", "required by search.criterion attracted"),
    (dict(search={"start": 4.0, "r_max": 2.0}), "search", "start <= r_max"),
    (dict(search={"criterion": "floor"}), "search.criterion", "attracted"),
])
def test_a_search_that_cannot_work_is_refused_before_any_run(change, path, fragment):
    from helpers import assert_refused

    assert_refused({**SEARCH, **change}, path, [fragment])
