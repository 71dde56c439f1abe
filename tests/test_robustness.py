"""Robustness inputs through the runner (config -> sampling -> measure -> store), the corrected-claim
verdict rules on synthetic tables, and the report's Robustness / What-does-hold sections."""

import re

import numpy as np
import pandas as pd
import pytest

import clx
from clx.report import _verdicts as V
from clx.report import _verdicts_corrected as VC
from clx.experiments import ConfigError, load_config, report
from tiny_results import ROOT, THM1, TINY, tiny_results

CFG = ROOT / "configs" / "thm1_fsfb.yaml"
LEVELS = ("noise_rms", "noise_cutoff", "disturbance_max", "disturbance_cutoff", "coulomb", "coulomb_eps", "drift",
          "drift_omega")
ZERO = "perturbation={noise_rms: 0.0, disturbance_max: 0.0, coulomb: 0.0, drift: 0.0}"
NOISE = "perturbation={noise_rms: {grid: [0.0, 0.003]}, disturbance_max: 0.0}"


def run(path, *overrides):
    return clx.run_experiment(CFG, path, overrides=TINY + list(overrides), progress=False)


def summary(path) -> pd.DataFrame:
    return pd.read_parquet(path / "summary.parquet")


@pytest.fixture(scope="module")
def report_runs(tmp_path_factory):
    """The exact loop and a noisy one: what the report test needs. The exact loop is the shared tiny
    tree's ``thm1`` folder (the same config and overrides, built once per test run); read only."""
    root = tmp_path_factory.mktemp("robust")
    return dict(exact=tiny_results(tmp_path_factory) / "thm1",
                noise4=run(root / "noise4", "n_samples=2", "chunk_size=4", NOISE,
                           "report={experiment: robustness, variable: noise_rms, label: tiny noise}"))


@pytest.fixture(scope="module")
def runs(report_runs, tmp_path_factory):
    return dict(report_runs, zero=run(tmp_path_factory.mktemp("robust") / "zero", *THM1, ZERO))


@pytest.fixture(scope="module")
def noise2(tmp_path_factory):
    return run(tmp_path_factory.mktemp("robust") / "noise2", "n_samples=2", "chunk_size=2", NOISE)


@pytest.mark.slow  # three experiment programs (~75 s); the default run keeps test_perturbation's zero-level identity
def test_all_zero_levels_give_exactly_the_exact_table(runs):
    exact, zero = summary(runs["exact"]), summary(runs["zero"])
    levels = [c for c in zero.columns if c in LEVELS]
    assert sorted(levels) == sorted(LEVELS) and not any(c in exact.columns for c in LEVELS)
    assert np.all(zero[["noise_rms", "disturbance_max", "coulomb", "drift"]].to_numpy() == 0.0)
    pd.testing.assert_frame_equal(zero.drop(columns=levels), exact, check_exact=True)
    for col in ("theta_star_error_final", "ultimate_bound", "theta_star_floor", "certified_rate_star"):
        assert col in exact.columns and np.isfinite(exact[col]).all()
    assert "t_reach_star" in exact.columns  # NaN here: 0.5 s after the stack completes is too short
    assert exact["ultimate_bound_holds"].dtype == bool


@pytest.mark.slow  # another XLA program (~20 s): the default run stays under 10 minutes on 2 cores
def test_noise_table_independent_of_the_chunk_size(runs, noise2):
    a, b = summary(runs["noise4"]), summary(noise2)
    assert list(a.columns) == list(b.columns) and list(a["status"]) == list(b["status"])
    sampled = re.compile(r"(q0_|dq0_|theta_|theta_hat0_)\d+$|m1$|m2$|sample$|grid_point$")
    inputs = [c for c in a.columns if sampled.match(c) or c in LEVELS]
    pd.testing.assert_frame_equal(a[inputs], b[inputs], check_exact=True)
    floats = [c for c in a.columns if a[c].dtype.kind == "f" and c not in inputs]
    # another batch size is another XLA program: equal to rounding (as tests/test_montecarlo.py)
    np.testing.assert_allclose(a[floats].to_numpy(), b[floats].to_numpy(), rtol=1e-7, atol=1e-12)


@pytest.mark.slow  # three experiment programs (~75 s); the default run keeps test_perturbation's zero-level identity
def test_zero_noise_is_the_exact_loop_and_noise_reaches_it(runs):
    a = summary(runs["noise4"])
    assert a["noise_rms"].tolist() == [0.0, 0.0, 0.003, 0.003]
    # grid point 0 (noise 0) is the exact loop on the same draws (common random numbers), to rounding
    exact = summary(runs["exact"]).iloc[:2].reset_index(drop=True)
    quiet = a.iloc[:2].reset_index(drop=True)
    np.testing.assert_array_equal(quiet[["q0_0", "q0_1", "theta_1"]], exact[["q0_0", "q0_1", "theta_1"]])
    for col in ("e_final", "theta_tilde_final", "rate_e", "theta_star_error_final", "ultimate_bound"):
        np.testing.assert_allclose(quiet[col], exact[col], rtol=1e-9)
    noisy = a.iloc[2:].reset_index(drop=True)
    np.testing.assert_array_equal(noisy["q0_0"], quiet["q0_0"])
    assert np.all(np.abs(noisy["e_final"] / quiet["e_final"] - 1) > 1e-6)  # the noise reaches the loop


def test_bad_perturbation_sections_are_refused_with_the_key_path():
    with pytest.raises(ConfigError, match=r"perturbation\.noise_level"):
        load_config(CFG, ["perturbation={noise_level: 0.1}"])
    with pytest.raises(ConfigError, match=r"perturbation\.drift.*< 1"):
        load_config(CFG, ["perturbation={drift: {grid: [0.0, 1.5]}}"])
    with pytest.raises(ConfigError, match=r"perturbation\.coulomb.*normal"):
        load_config(CFG, ["perturbation={coulomb: {normal: [0.1, 0.1]}}"])
    cfg = load_config(CFG, ["perturbation={noise_rms: {grid: [0.0, 0.001, 0.01]}}"])
    assert cfg.grid_shape == (3,) and cfg.to_dict()["perturbation"]["noise_rms"] == {"grid": [0.0, 0.001, 0.01]}
    assert "perturbation" not in load_config(CFG).to_dict()  # old fingerprints stay valid


# ---- verdict rules of the corrected claims, on synthetic tables -------------------------------------


def star_table(n, *, meets_frac=1.0, seed=0):
    rng = np.random.default_rng(seed)
    miss = rng.random(n) >= meets_frac
    tol = np.full(n, 4e-4)
    return pd.DataFrame(dict(
        status="ok", theta_norm=3.6, theta_star_tol=tol,
        t_reach_star=np.where(miss, np.nan, 6.0),
        theta_star_error_final=np.where(miss, 0.3, 1e-5),
        certified_rate_star=np.full(n, 0.2),
        rate_reach_star=np.full(n, 9.0),
        theta_star_floor=np.full(n, 0.1),
        ultimate_bound=np.full(n, 0.4),
        apriori_bound_appendix=np.where(miss, 0.05, 0.4),
    ))


def test_theta_star_convergence_rule():
    holds = VC.theta_star_convergence_verdict(*VC.count(VC.theta_star_convergence_mask(star_table(200))))
    assert holds.verdict == V.HOLDS
    failing = star_table(200, meets_frac=0.7)
    fails = VC.theta_star_convergence_verdict(*VC.count(VC.theta_star_convergence_mask(failing)))
    assert fails.verdict == V.FAILS
    small = VC.theta_star_convergence_verdict(*VC.count(VC.theta_star_convergence_mask(star_table(8))))
    assert small.verdict == V.INCONCLUSIVE  # 8 of 8: the 95 % lower bound is only 0.63
    # posed as ultimate boundedness: the horizon-limited certified rate about theta* decides nothing
    no_rate = star_table(200)
    no_rate["certified_rate_star"] = -0.1
    assert VC.theta_star_convergence_verdict(*VC.count(VC.theta_star_convergence_mask(no_rate))).verdict == V.HOLDS


def test_ultimate_bound_rule():
    assert VC.ultimate_bound_verdict(*VC.count(VC.ultimate_bound_mask(star_table(200)))).verdict == V.HOLDS
    assert VC.ultimate_bound_verdict(*VC.count(VC.ultimate_bound_mask(star_table(200, meets_frac=0.8)))).verdict == V.FAILS
    singular = star_table(200)
    singular["apriori_bound_appendix"] = np.nan  # A singular: the bound is not established
    assert VC.ultimate_bound_verdict(*VC.count(VC.ultimate_bound_mask(singular))).verdict == V.FAILS
    # the triangle-inequality form (|Omega_i| in place of rho |r|) is not what is judged
    tautology = star_table(200, meets_frac=0.8)
    tautology["ultimate_bound"] = 1.0
    assert VC.ultimate_bound_verdict(*VC.count(VC.ultimate_bound_mask(tautology))).verdict == V.FAILS


def test_recovery_rule():
    def v(verdict):
        return V.Verdict("b", verdict, "r", "c")

    assert VC.recovery_verdict([v(V.HOLDS), v(V.HOLDS)]).verdict == V.HOLDS
    assert VC.recovery_verdict([v(V.HOLDS), v(V.FAILS)]).verdict == V.FAILS
    assert VC.recovery_verdict([v(V.HOLDS), v(V.INCONCLUSIVE)]).verdict == V.INCONCLUSIVE
    assert VC.recovery_verdict([]).verdict == V.INCONCLUSIVE


# ---- the report's two sections on tiny folders --------------------------------------------------------


def test_report_has_robustness_and_what_holds_sections(report_runs, tmp_path):
    runs = report_runs
    path = report([runs["exact"], runs["noise4"]], out=tmp_path / "report.md")
    text = path.read_text()
    assert "## Robustness" in text and "## What does hold" in text
    robust = text.split("## Robustness")[1].split("\n## ")[0]
    assert "noise_rms" in robust and "| tiny noise |" in robust and "figures/robustness_noise_rms.png" in robust
    assert (tmp_path / "figures" / "robustness_noise_rms.png").exists()
    holds = text.split("## What does hold")[1].split("\n## Summary")[0]
    assert holds.count("Verdict: ") == 3
    assert "theta*" in holds and "tiny" in holds


# ---- the new per-sample metrics against numpy ---------------------------------------------------------


def test_theta_star_reach_and_stack_completion_against_numpy():
    import jax.numpy as jnp

    from clx.simulation._metrics import stack_completion_time, theta_star_reach

    ts = np.linspace(0.0, 10.0, 101)
    t_c, rate, plateau = 2.0, 4.0, 3e-6
    dist = np.where(ts < t_c, 1.0, np.maximum(0.5 * np.exp(-rate * (ts - t_c)), plateau))  # decay then plateau
    tol = 1e-4
    got = {k: float(v) for k, v in theta_star_reach(jnp.asarray(ts), jnp.asarray(dist), t_c, tol).items()}
    i_c = np.argmax(ts >= t_c)
    i_r = np.flatnonzero((ts >= t_c) & (dist <= tol))[0]
    assert got["t_reach_star"] == ts[i_r]
    np.testing.assert_allclose(got["rate_reach_star"], np.log(dist[i_c] / dist[i_r]) / (ts[i_r] - ts[i_c]), rtol=1e-12)
    np.testing.assert_allclose(got["rate_reach_star"], rate, rtol=1e-9)  # the decay's own rate, not the plateau's
    never = theta_star_reach(jnp.asarray(ts), jnp.asarray(np.full_like(ts, 1e-2)), t_c, tol)
    assert np.isnan(float(never["t_reach_star"])) and np.isnan(float(never["rate_reach_star"]))
    times = jnp.array([0.5, 1.0, 2.0])
    recorded = jnp.array([[True, True, True], [True, True, True], [True, False, False]])
    assert float(stack_completion_time(times, recorded, 5.0)) == 2.0 + 5.0  # window 1 is the newest complete
    assert float(stack_completion_time(times, recorded[:1], None)) == 2.0


def test_recovery_needs_convergence_and_a_fitted_decay_phase():
    """Claim 3: a converged batch with a fitted exponential decay holds; the same final errors with no
    decade of decay resolved (NaN rate) or a batch on a floor cannot."""
    from test_report import table

    assert VC.recovery_batch_verdict(*VC.count(VC.recovery_mask(table(n=100)))).verdict == V.HOLDS
    no_rate = table(n=100)
    no_rate["decay_rate_theta"] = np.nan
    assert VC.recovery_batch_verdict(*VC.count(VC.recovery_mask(no_rate))).verdict == V.FAILS
    assert VC.recovery_batch_verdict(*VC.count(VC.recovery_mask(table(n=100, floor_frac=0.2)))).verdict == V.FAILS
