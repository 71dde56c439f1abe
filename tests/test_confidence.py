"""Verdicts with stated confidence: every rule of ``clx.report._verdicts`` on its 95 % Clopper-Pearson bound
(a case that holds, one that fails, one inconclusive where the interval straddles the threshold),
on synthetic tables; the manifest's intervals, the sample-size request, the certified radius and
the region-of-attraction figure. Intervals are checked against ``scipy.stats.binomtest``'s exact
interval, an implementation independent of ``clx.stats``."""

import json
import math
import shutil

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from scipy import stats as sps
from test_report import table
from tiny_results import tiny_results

from clx.report import _plots as P
from clx.report import _verdicts as V
from clx.report import _verdicts_region as VR
from clx.cli._main import main, print_summary
from clx._errors import ConfigError
from clx.experiments._loading import load_config
from clx.stats import binomial_ci

CONFIG = "configs/thm1_fsfb.yaml"


def exact_ci(k: int, n: int) -> tuple[float, float]:
    ci = sps.binomtest(k, n).proportion_ci(confidence_level=0.95, method="exact")
    return ci.low, ci.high


def assert_states_interval(reason: str, k: int, n: int):
    lo, hi = exact_ci(k, n)
    assert f"{k}/{n} runs" in reason and f"95 % CI [{lo:.3f}, {hi:.3f}]" in reason, reason


# ---- Theorems 1-3 ---------------------------------------------------------------------------------


def test_exponential_holds_only_when_the_lower_bound_clears_095():
    v = V.exponential_verdict(table(n=100), stalled=False)
    assert v.verdict == V.HOLDS and exact_ci(100, 100)[0] >= 0.95
    assert_states_interval(v.reason, 100, 100)
    # 24/24 meet every condition: the fraction is 1, but the lower bound is 0.858 < 0.95
    v = V.exponential_verdict(table(n=24), stalled=False)
    assert v.verdict == V.INCONCLUSIVE and exact_ci(24, 24)[0] < 0.95
    assert_states_interval(v.reason, 24, 24)
    assert v.numbers["ci"]["meets"]["ci_lo"] == pytest.approx(exact_ci(24, 24)[0], rel=1e-9)


def test_exponential_floor_rule_on_the_lower_bound():
    v = V.exponential_verdict(table(n=24, floor_frac=1.0), stalled=True)
    assert v.verdict == V.FAILS and v.reason.startswith(V.REFUTED + ": 24/24 runs on a parameter-error floor, 95 % CI [")
    assert_states_interval(v.reason, 24, 24)
    # 2/24 on a floor (8 % >= 5 %, which failed under the bare-fraction rule): lower bound 0.010 < 0.05
    v = V.exponential_verdict(table(n=24, floor_frac=2 / 24), stalled=True)
    assert exact_ci(2, 24)[0] < V.FAIL_FRACTION < 2 / 24
    assert v.verdict == V.INCONCLUSIVE and "2/24 runs on a floor" in v.reason


@pytest.mark.parametrize("in_hypotheses", [True, False])
def test_divergence_rule_on_the_lower_bound(in_hypotheses):
    v = V.exponential_verdict(table(n=100, diverged_frac=0.15), False, in_hypotheses=in_hypotheses)
    assert v.verdict == (V.FAILS if in_hypotheses else V.INCONCLUSIVE)
    assert_states_interval(v.reason, 15, 100)
    v = V.exponential_verdict(table(n=100, diverged_frac=0.06), False, in_hypotheses=True)
    assert exact_ci(6, 100)[0] < 0.05 and v.verdict == V.INCONCLUSIVE


def test_envelope_violation_rule_on_the_lower_bound():
    v = V.exponential_verdict(table(n=100, violated_frac=0.2), False)
    assert v.verdict == V.FAILS and v.reason.startswith(V.REFUTED) and "violate the theorem's envelope" in v.reason
    assert_states_interval(v.reason, 20, 100)
    # 6/100: lower bound 0.022 < 0.05, and 94 % meet: not holds either
    assert V.exponential_verdict(table(n=100, violated_frac=0.06), False).verdict == V.INCONCLUSIVE
    # the same violations outside the verified hypotheses are worded as such
    v = V.exponential_verdict(table(n=100, violated_frac=0.2), False, in_hypotheses=False)
    assert v.verdict == V.FAILS and v.reason.startswith(V.FAILS_OUTSIDE)


def test_a_positive_certified_rate_no_longer_decides_anything():
    """The old rule read ``certified_rate > 0``; now a batch whose every run has one, but which never tested
    the envelope (its horizon ends before the reveal time and it decays slower than the theorem's rate),
    cannot hold, and the verdict names the t1 that would decide."""
    df = table(n=100, reveal=70.0, t1=20.0, rate=0.5, rate_theorem=0.8)
    assert (df["certified_rate"] > 0).all()
    v = V.exponential_verdict(df, False)
    assert v.verdict == V.INCONCLUSIVE and "t1 = 70 s would decide" in v.reason
    assert V.exponential_verdict(table(n=100, reveal=15.0, t1=20.0, rate=0.5, rate_theorem=0.8), False).verdict == V.HOLDS
    assert V.exponential_verdict(table(n=100, reveal=70.0, t1=20.0, rate=0.9, rate_theorem=0.8), False).verdict == V.HOLDS
    # no rate from the theorem (gamma <= 0): inconclusive, and said so
    v = V.exponential_verdict(table(n=100, rate_theorem=np.nan), False)
    assert v.verdict == V.INCONCLUSIVE and "gives no rate" in v.reason


def test_only_verified_hypotheses_can_hold():
    assert V.exponential_verdict(table(n=100), False, in_hypotheses=True).verdict == V.HOLDS
    for inh, why in ((None, "not verified"), (False, "not inside the verified hypotheses")):
        v = V.exponential_verdict(table(n=100), False, in_hypotheses=inh)
        assert v.verdict == V.INCONCLUSIVE and why in v.reason


def test_a_floor_the_analysis_predicts_is_worded_as_an_analytic_failure():
    df = table(n=100, floor_frac=1.0)
    df["stack_floor"] = df["theta_tilde_final"] * 1.02  # measured / predicted floor 0.98
    v = V.exponential_verdict(df, True, in_hypotheses=False)
    assert v.verdict == V.FAILS and v.reason.startswith(V.FAILS_ANALYTICALLY)
    df["stack_floor"] = df["theta_tilde_final"] * 10.0  # not the predicted floor
    assert V.exponential_verdict(df, True, in_hypotheses=False).reason.startswith(V.FAILS_OUTSIDE)


def test_asymptotic_rules_on_bounds():
    assert V.asymptotic_verdict(table(n=100, theta_rel=1e-3, rate=0.05), False).verdict == V.HOLDS
    assert V.asymptotic_verdict(table(n=40, theta_rel=1e-3, rate=0.05), False).verdict == V.INCONCLUSIVE
    v = V.asymptotic_verdict(table(n=40, floor_frac=0.5), True)
    assert v.verdict == V.FAILS
    assert_states_interval(v.reason, 20, 40)


# ---- the stack -------------------------------------------------------------------------------------


def test_stack_rules_on_bounds():
    good = [dict(label=k, df=table(n=100, seed=i), lambda_min=1.0, stalled=False) for i, k in enumerate("ab")]
    v = V.stack_verdict(good)
    assert v.verdict == V.HOLDS
    assert_states_interval(v.reason, 100, 100)
    few = [dict(label=k, df=table(n=30, seed=i), lambda_min=1.0, stalled=False) for i, k in enumerate("ab")]
    v = V.stack_verdict(few)  # every run converges, but 30 runs cannot show >= 95 %
    assert v.verdict == V.INCONCLUSIVE
    assert_states_interval(v.reason, 30, 30)
    floor = good + [dict(label="c", df=table(n=30, floor_frac=0.2), lambda_min=0.5, stalled=True)]
    v = V.stack_verdict(floor)
    assert v.verdict == V.FAILS and "c: 6/30 runs on a floor" in v.reason
    straddle = good + [dict(label="c", df=table(n=30, floor_frac=2 / 30), lambda_min=0.5, stalled=True)]
    assert exact_ci(2, 30)[0] < 0.05 and V.stack_verdict(straddle).verdict == V.INCONCLUSIVE


# ---- semi-global -----------------------------------------------------------------------------------


def cells(spec):
    """``{(radius, gain): (k, n)}`` as the report's semi-global table."""
    return pd.DataFrame([dict(radius=r, gain=g, k=k, n=n, success=k / n) for (r, g), (k, n) in spec.items()])


def test_semiglobal_rules_on_bounds():
    holds = cells({(0.5, 1): (100, 100), (0.5, 2): (100, 100), (1.0, 1): (60, 100), (1.0, 2): (100, 100)})
    assert VR.semiglobal_verdict(holds).verdict == V.HOLDS
    # 99/100 at the largest radius: 99 %, but its lower bound 0.946 < 0.95
    almost = cells({(0.5, 1): (100, 100), (0.5, 2): (100, 100), (1.0, 1): (60, 100), (1.0, 2): (99, 100)})
    assert exact_ci(99, 100)[0] < 0.95 and VR.semiglobal_verdict(almost).verdict == V.INCONCLUSIVE
    # the same success fractions from 20 runs per cell: nothing clears 0.95
    few = cells({(0.5, 1): (20, 20), (0.5, 2): (20, 20), (1.0, 1): (12, 20), (1.0, 2): (20, 20)})
    v = VR.semiglobal_verdict(few)
    assert v.verdict == V.INCONCLUSIVE and "20/20" in v.reason
    fails = cells({(0.5, 1): (100, 100), (0.5, 2): (100, 100), (1.0, 1): (60, 100), (1.0, 2): (20, 100)})
    v = VR.semiglobal_verdict(fails)
    assert v.verdict == V.FAILS and v.numbers["hopeless"] == [1.0]
    # 6/10 then 2/10: the drop is not shown (upper bound of 2/10 is 0.56 > 0.26 - 0.05): inconclusive
    straddle = cells({(1.0, 1): (6, 10), (1.0, 2): (2, 10)})
    assert exact_ci(2, 10)[1] > exact_ci(6, 10)[0] - 0.05
    assert VR.semiglobal_verdict(straddle).verdict == V.INCONCLUSIVE


def test_semiglobal_break_rule():
    broken = cells({(0.5, 1): (100, 100), (0.5, 2): (70, 100)})
    v = VR.semiglobal_verdict(broken)
    assert v.verdict == V.INCONCLUSIVE and v.numbers["breaks"] == [0.5]
    slight = cells({(0.5, 1): (100, 100), (0.5, 2): (97, 100)})  # 0.97: upper bound 0.994 > 0.964 - 0.05
    assert VR.semiglobal_verdict(slight).numbers["breaks"] == []


def test_certified_radius_per_gain_on_a_known_table():
    """200 runs per 0.25-wide ``|e(0)|`` shell. Gain 1 succeeds below 1 rad and never beyond; gain 2
    everywhere; gain 3 everywhere but 10 runs of the third shell (190/200 = 0.95, whose lower bound
    is below 0.95). Certified radii: 1, 2 (the largest edge), 0.5."""
    e0 = np.repeat(np.arange(8) * 0.25 + 0.125, 200)
    runs = []
    for g in (1.0, 2.0, 3.0):
        s = e0 < 1.0 if g == 1.0 else np.ones_like(e0, bool)
        if g == 3.0:
            s[np.flatnonzero((e0 > 0.5) & (e0 < 0.75))[:10]] = False
        runs.append(pd.DataFrame(dict(e0=e0, gain=g, success=s)))
    runs = pd.concat(runs, ignore_index=True)
    edges = np.arange(9) * 0.25
    tab = runs.assign(radius=np.ceil(runs["e0"] / 0.25) * 0.25).groupby(["radius", "gain"]).agg(
        success=("success", "mean"), n=("success", "size"), k=("success", "sum")).reset_index()
    v = VR.semiglobal_verdict(tab, runs=runs, edges=edges)
    assert exact_ci(190, 200)[0] < 0.95 <= exact_ci(200, 200)[0]
    assert v.numbers["certified_radius"] == {1.0: 1.0, 2.0: 2.0, 3.0: 0.5}
    assert "1: 1 rad" in v.reason and "2: 2 rad" in v.reason and "3: 0.5 rad" in v.reason
    few = runs[runs.index % 4 == 0]  # 50 runs per shell: no shell can clear 0.95, radius 0
    assert VR.semiglobal_verdict(tab, runs=few, edges=edges).numbers["certified_radius"][2.0] == 0.0


# ---- the RoA figure ---------------------------------------------------------------------------------


def test_roa_cells_and_figure(tmp_path):
    rng = np.random.default_rng(1)
    x, y = rng.uniform(0, 2, 3000), rng.uniform(0, 1, 3000)
    success = x < 1.0
    c = VR.roa_cells(x, y, success, bins=4)
    for r in c.itertuples():  # certified iff the exact lower bound clears 0.95
        assert r.certified == (r.n > 0 and exact_ci(r.k, r.n)[0] >= V.HOLD_FRACTION)
    assert c[c["x_hi"] <= 1.0]["certified"].all() and not c[c["x_lo"] >= 1.0]["certified"].any()
    name = P.roa_map([("a", c), ("b", c)], tmp_path / "roa.png", "synthetic")
    assert (tmp_path / name).stat().st_size > 5000


# ---- the run's manifest and printout, the report (one tiny simulated tree) -------------------------


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return tiny_results(tmp_path_factory)


def test_manifest_intervals_match_the_table(tiny):
    for folder in ("thm1", "kt"):
        m = json.loads((tiny / folder / "manifest.json").read_text())
        t = pd.read_parquet(tiny / folder / "summary.parquet")
        k, n = int(t["success"].sum()), len(t)
        assert m["success_ci95"] == pytest.approx(list(binomial_ci(k, n)), abs=1e-12)
        assert m["success_ci95"] == pytest.approx(list(exact_ci(k, n)), abs=1e-9)
        for status, ci in m["counts_ci95"].items():
            assert ci == pytest.approx(list(exact_ci(int((t["status"] == status).sum()), n)), abs=1e-9)


def test_run_summary_prints_the_intervals(tiny, capsys):
    print_summary(tiny / "thm1")
    out = capsys.readouterr().out
    m = json.loads((tiny / "thm1" / "manifest.json").read_text())
    lo, hi = m["success_ci95"]
    assert "95% CI" in out and f"[{lo:.3f}, {hi:.3f}]" in out


def test_merge_writes_the_roa_figure_and_the_initial_errors(tiny, tmp_path):
    """Re-merging the tiny folder with plots on (no simulation) draws ``plots/roa.png``; the stored
    ``e0`` (``|e(0)|`` of the simulated trajectory) equals ``|q_d(0) - q(0)|`` from the facts."""
    import clx
    from clx.report._inputs import prepare

    folder = tmp_path / "thm1"
    shutil.copytree(tiny / "thm1", folder)
    clx.run_experiment(folder / "config.yaml", folder, overrides=["output.plots=true"], progress=False)
    assert (folder / "plots" / P.ROA_PLOT).stat().st_size > 5000
    t = pd.read_parquet(folder / "summary.parquet")
    m = json.loads((folder / "manifest.json").read_text())
    import yaml

    ref = prepare(t.drop(columns=["e0", "theta_tilde0"]), yaml.safe_load((folder / "config.yaml").read_text()),
                  m["facts"])
    np.testing.assert_allclose(t["e0"], ref["e0"], rtol=1e-10)
    np.testing.assert_allclose(t["theta_tilde0"], ref["theta_tilde0"], rtol=1e-10)


def test_report_verdict_lines_state_their_interval(tiny, tmp_path):
    from clx.report._report import report

    text = report([tiny], out=tmp_path / "report.md").read_text()
    lines = [ln for ln in text.splitlines() if ln.startswith("Verdict: ") and "runs" in ln]
    assert lines and all("95 % CI [" in ln for ln in lines), lines
    assert "Rate quantiles over the ok runs" in text and "order-statistic" in text


# ---- sample-size planning ---------------------------------------------------------------------------


@pytest.mark.parametrize("eps,conf", [(0.01, 0.999), (0.05, 0.95), (0.1, 0.5)])
def test_n_samples_request_resolves_to_the_chernoff_count(eps, conf):
    by_hand = math.ceil(math.log(2 / (1 - conf)) / (2 * eps**2))
    cfg = load_config(CONFIG, [f"n_samples={{accuracy: {eps}, confidence: {conf}}}"])
    assert cfg.n_samples == by_hand and cfg.n_total == by_hand * cfg.n_grid
    d = cfg.to_dict()
    assert d["n_samples"] == by_hand and d["n_samples_request"] == dict(accuracy=eps, confidence=conf)
    again = load_config(d)  # the resolved config (config.yaml of a run) loads back to the same run
    assert again.n_samples == by_hand and again.fingerprint() == cfg.fingerprint()
    assert load_config(CONFIG, [f"n_samples={by_hand}"]).fingerprint() == cfg.fingerprint()


def test_bad_n_samples_request_is_refused_with_its_key_path():
    for bad, words in [("{accuracy: 0.01}", "got keys"), ("{accuracy: 1.5, confidence: 0.9}", "accuracy must"),
                       ("{accuracy: 0.1, confidence: 0.9, extra: 1}", "got keys")]:
        with pytest.raises(ConfigError) as err:
            load_config(CONFIG, [f"n_samples={bad}"])
        assert "n_samples:" in str(err.value) and words in str(err.value)
    d = load_config(CONFIG, ["n_samples={accuracy: 0.1, confidence: 0.9}"]).to_dict()
    d["n_samples"] = 7
    with pytest.raises(ConfigError, match="needs n_samples = 150"):
        load_config(d)


def test_validate_prints_the_count():
    by_hand = math.ceil(math.log(2 / 0.001) / (2 * 0.01**2))
    r = CliRunner().invoke(main, ["validate", CONFIG, "--set", "n_samples={accuracy: 0.01, confidence: 0.999}"])
    assert r.exit_code == 0, r.output
    assert f"needs n_samples = {by_hand}" in r.output
    r = CliRunner().invoke(main, ["validate", CONFIG, "--accuracy", "0.05", "--confidence", "0.95"])
    assert r.exit_code == 0 and f"needs n_samples = {math.ceil(math.log(40) / 0.005)}" in r.output
    r = CliRunner().invoke(main, ["validate", CONFIG, "--accuracy", "0.05"])
    assert r.exit_code != 0


def test_report_semiglobal_section_on_a_synthetic_folder(tmp_path):
    """The semi-global section on a synthetic sweep (no simulation): per-cell intervals, the RoA
    figure per gain and the certified radius in the verdict (gain 2 works everywhere tested, 200 runs
    per 0.25-rad bin up to |e(0)| = 0.875, the last edge; gain 1 nowhere)."""
    import pathlib

    from clx.report import _sections as S
    from clx.report._inputs import Folder
    from clx.report._text import Writer

    e0 = np.tile(np.repeat(np.arange(4) * 0.25 + 0.125, 200), 2)
    gain = np.repeat([1.0, 2.0], 800)
    ok = (gain == 2.0)
    df = pd.DataFrame(dict(sample=np.arange(e0.size), status="ok", e0=e0, theta_tilde0=np.tile(np.linspace(0, 1, 800), 2),
                           e_final=np.where(ok, 1e-6, 1.0), rate_e=np.where(ok, 1.0, -1.0), theta_rel=1e-3, k_n1=gain))
    f = Folder(path=pathlib.Path(tmp_path / "sg"), config=dict(name="sg", controller=dict(name="fsfb", gains=dict(
        k_n1=dict(grid=[1.0, 2.0])))), manifest={}, facts=[{}], df=df,
        meta=dict(experiment="semiglobal", claim="thm1", label="synthetic sg"), ts=None, traj=None)
    rep = Writer([f], tmp_path / "report.md")
    S.semiglobal(rep)
    text = "\n".join(rep.lines)
    lo, hi = exact_ci(200, 200)
    assert f"100.0 % [{100 * lo:.1f}, {100 * hi:.1f}]" in text
    assert "radius certified at 95 % per gain: 1: 0 rad, 2: 0.875 rad" in text
    assert (tmp_path / "figures" / "roa_thm1_sg.png").exists()
    title, v = rep.verdicts[0]
    assert v.numbers["certified_radius"] == {1.0: 0.0, 2.0: 0.875} and v.verdict == V.HOLDS


@pytest.mark.parametrize("threshold", [0.5, 0.9, 0.95, 0.99])
def test_the_smallest_batch_that_can_clear_is_computed_from_the_interval(threshold):
    """Two-sided 95 %: ``n/n`` has lower bound ``0.025^(1/n)`` (scipy's exact interval, independent of
    clx), so the smallest clearing ``n`` is ``ceil(ln 0.025 / ln threshold)``: 72 for 0.95 (the one-sided
    rule's 59 does not clear)."""
    from clx.stats import smallest_clearing_batch

    n = smallest_clearing_batch(threshold, 0.95)
    assert exact_ci(n, n)[0] >= threshold > exact_ci(n - 1, n - 1)[0]
    assert n == math.ceil(math.log(0.025) / math.log(threshold))
    if threshold == 0.95:
        assert n == 72 and exact_ci(59, 59)[0] < 0.95
