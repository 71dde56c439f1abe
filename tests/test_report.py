"""Verdict criteria on synthetic tables built to hold / fail, and the report on tiny results folders."""

import json
import pathlib
import re
import shutil

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner
from tiny_results import tiny_results

from clx.report import _verdicts as V
from clx.report import _verdicts_region as VR
from clx.cli._main import main
from clx.report._report import report
from clx.report._inputs import MissingFactsError, add_stall_columns, load_folder

ROOT = pathlib.Path(__file__).resolve().parents[1]


def table(n=200, *, theta_rel=1e-5, rate=0.5, certified=0.3, status="ok", seed=0, floor_frac=0.0, diverged_frac=0.0,
          rate_theorem=0.2, reveal=10.0, t1=30.0, violated_frac=0.0):
    """A synthetic per-run table with the columns the verdicts read: every run converged, inside a
    tested envelope (rate ``rate_theorem``, revealed at ``reveal`` < ``t1``) unless told otherwise."""
    rng = np.random.default_rng(seed)
    theta_norm = 4.0 + rng.uniform(-0.2, 0.2, n)
    df = pd.DataFrame(dict(
        sample=np.arange(n), status=[status] * n,
        e_final=np.full(n, 1e-6), e0=rng.uniform(0.1, 0.7, n),
        theta_tilde_final=theta_rel * theta_norm, theta_norm=theta_norm, theta_tilde0=theta_norm,
        rate_e=np.full(n, rate), rate_theta=np.full(n, rate), rate_y=np.full(n, rate),
        decay_rate_e=np.full(n, rate), decay_rate_theta=np.full(n, rate), decay_rate_y=np.full(n, rate),
        certified_rate=np.full(n, certified), rate_theorem=np.full(n, rate_theorem),
        envelope_violated_at=np.full(n, np.nan), envelope_reveal_time=np.full(n, reveal), t_end=np.full(n, t1),
    ))
    k = int(round(floor_frac * n))
    df.loc[: k - 1, "theta_tilde_final"] = 0.05 * df.loc[: k - 1, "theta_norm"]
    v = int(round(violated_frac * n))
    df.loc[: v - 1, "envelope_violated_at"] = 1.0
    d = int(round(diverged_frac * n))
    if d:
        df.loc[n - d:, "status"] = "diverged"
        df.loc[n - d:, ["e_final", "theta_tilde_final", "certified_rate"]] = np.nan
    return df


def test_exponential_holds_on_a_converging_batch():
    v = V.exponential_verdict(table(), stalled=False, claim="thm1")
    assert v.verdict == V.HOLDS and v.numbers["meets"] == 1.0
    assert v.line().startswith("Verdict: holds")


def test_exponential_fails_on_a_stalled_floor():
    v = V.exponential_verdict(table(floor_frac=0.3), stalled=True)
    assert v.verdict == V.FAILS and "floor" in v.reason
    assert v.numbers["floor"] == pytest.approx(0.3)


def test_large_final_error_still_decreasing_is_inconclusive_not_fails():
    v = V.exponential_verdict(table(floor_frac=0.3), stalled=False)
    assert v.verdict == V.INCONCLUSIVE


def test_per_run_stall_series():
    df = table(n=100, floor_frac=0.5)
    stalled = pd.Series(np.r_[np.ones(3), np.zeros(97)])  # only 3 of the 50 high runs stalled
    assert V.exponential_verdict(df, stalled).verdict == V.INCONCLUSIVE
    stalled = pd.Series(np.r_[np.ones(15), np.full(85, np.nan)])  # 15/100: 95 % lower bound 0.086 >= 0.05
    v = V.exponential_verdict(df, stalled)
    assert v.verdict == V.FAILS and v.numbers["floor"] == pytest.approx(0.15)


def test_stall_tests():
    assert V.stalled_from_median([0, 1, 2], [1.0, 0.5, 0.45]) is True
    assert V.stalled_from_median([0, 1, 2], [1.0, 0.5, 0.1]) is False
    assert V.stalled_from_median([0, 1, 2], [1.0, np.nan, 0.1]) is None
    np.testing.assert_array_equal(V.stalled_per_run([1.0, 1.0, np.nan], [0.9, 0.1, 1.0]), [1.0, 0.0, np.nan])


def test_exponential_fails_when_the_envelope_is_violated_and_ignores_the_certified_rate():
    assert V.exponential_verdict(table(violated_frac=1.0), stalled=False).verdict == V.FAILS
    assert V.exponential_verdict(table(certified=-0.1), stalled=False).verdict == V.HOLDS


def test_divergence_counts_only_inside_the_hypotheses():
    df = table(diverged_frac=0.2)
    assert V.exponential_verdict(df, False, in_hypotheses=True).verdict == V.FAILS
    v = V.exponential_verdict(df, False, in_hypotheses=False)
    assert v.verdict == V.INCONCLUSIVE and "conditions" in v.reason


def test_asymptotic_verdicts():
    assert V.asymptotic_verdict(table(theta_rel=1e-3, rate=0.05), False).verdict == V.HOLDS
    assert V.asymptotic_verdict(table(floor_frac=0.5), True).verdict == V.FAILS
    assert V.asymptotic_verdict(table(theta_rel=0.05), False).verdict == V.INCONCLUSIVE


def test_stack_verdicts():
    good = [dict(label=k, df=table(seed=i), lambda_min=1.0, stalled=False) for i, k in enumerate(["early", "late"])]
    assert V.stack_verdict(good).verdict == V.HOLDS
    bad = good + [dict(label="early2", df=table(floor_frac=1.0), lambda_min=0.5, stalled=True)]
    v = V.stack_verdict(bad)
    assert v.verdict == V.FAILS and "early2" in v.reason
    singular = [dict(label="x", df=table(), lambda_min=0.0, stalled=False)]
    assert V.stack_verdict(singular).verdict == V.FAILS
    assert V.stack_verdict([]).verdict == V.INCONCLUSIVE


def test_semiglobal_verdicts():
    rows = [dict(radius=r, gain=g, success=1.0, n=100) for r in (0.5, 1.0) for g in (1, 2)]
    assert VR.semiglobal_verdict(pd.DataFrame(rows)).verdict == V.HOLDS
    rows = [dict(radius=1.0, gain=1, success=0.6, n=100), dict(radius=1.0, gain=2, success=0.2, n=100),
            dict(radius=0.5, gain=1, success=1.0, n=100), dict(radius=0.5, gain=2, success=1.0, n=100)]
    assert VR.semiglobal_verdict(pd.DataFrame(rows)).verdict == V.FAILS
    rows = [dict(radius=1.0, gain=1, success=0.2, n=10), dict(radius=1.0, gain=2, success=0.6, n=10)]
    assert VR.semiglobal_verdict(pd.DataFrame(rows)).verdict == V.INCONCLUSIVE


def test_combine():
    h = V.Verdict("a", V.HOLDS, "x", "")
    f = V.Verdict("b", V.FAILS, "y", "")
    i = V.Verdict("c", V.INCONCLUSIVE, "z", "")
    assert V.combine("t", [h, h]).verdict == V.HOLDS
    assert V.combine("t", [h, f]).verdict == V.FAILS
    assert V.combine("t", [h, i]).verdict == V.INCONCLUSIVE
    assert V.combine("t", []).verdict == V.INCONCLUSIVE


# ----------------------------------------------------------------------------------------------
# The report on real (tiny) results folders
# ----------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return tiny_results(tmp_path_factory)


def test_report_has_a_verdict_per_claim(tiny, tmp_path):
    path = report([tiny], out=tmp_path / "report.md")
    text = path.read_text()
    verdicts = re.findall(r"^Verdict: (holds|fails|inconclusive) \(.+\)$", text, flags=re.M)
    # Theorems 1-3, the stack claim, the semi-global region of each of the three laws, the three
    # corrected claims of SPEC section 7
    assert len(verdicts) == 10
    assert "## Summary of verdicts" in text and text.index("Summary of verdicts") < text.index("## Theorem 1")
    # the criterion is stated before the evidence in every theorem section
    for key in ("Theorem 1", "Theorem 2", "Theorem 3"):
        sec = text[text.index(f"## {key}"):]
        assert sec.index("**Criterion.**") < sec.index("**Evidence.**") < sec.index("Verdict: ")
    # the Theorem-1 folder is measured (4 runs), the others have no folder
    thm1 = text[text.index("## Theorem 1"):text.index("## Theorem 2")]
    assert "| tiny thm1 | 4 |" in thm1 and "do not satisfy" in thm1  # default gains: k_n1 = k_n2 = 0
    assert "Floor against k_theta" in text and "| 0.3 | 3 |" in text
    for fig in re.findall(r"\]\((figures/[^)]+)\)", text):
        assert (tmp_path / fig).is_file(), fig


def test_report_reads_radius_search_folders_beside_the_results(tiny, tmp_path):
    """A recorded ``clx search`` folder (the shipped Theorem 2 search, whose misses were all still
    converging at t1) gets its section, with the verdict its failure kinds allow."""
    search = tmp_path / "search"
    shutil.copytree(pathlib.Path(__file__).resolve().parents[1] / "experiments/results/region/region_ofb_gradient", search)
    text = report([tiny, search], out=tmp_path / "report.md").read_text()
    section = text[text.index("## The semi-global region measured to its edge"):]
    assert "### region-ofb-gradient" in section and "not losses of attraction" in section
    assert (tmp_path / "figures" / "radius.png").is_file()


def test_report_cli(tiny, tmp_path):
    out = tmp_path / "r.md"
    res = CliRunner().invoke(main, ["report", str(tiny / "thm1"), str(tiny / "kt"), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "10 verdicts" in res.output and out.is_file()
    res = CliRunner().invoke(main, ["report", str(tmp_path)])  # no results folder there
    assert res.exit_code != 0 and "no results folder" in res.output


def test_prepared_columns(tiny):
    f = load_folder(tiny / "thm1")
    th = f.df[[f"theta_{i}" for i in range(5)]].to_numpy()
    np.testing.assert_allclose(f.df["theta_norm"], np.linalg.norm(th, axis=1))
    np.testing.assert_allclose(f.df["e0"], np.linalg.norm(f.df[["q0_0", "q0_1"]].to_numpy(), axis=1))  # q_d(0) = 0
    # the tiny stack completes at 2 s, after t1/2 = 1.25 s: the second-half stall test is void there
    assert max(f.facts[0]["stack_times"]) > f.t1 / 2 and f.df["stalled"].isna().all()
    df = f.df.copy()
    add_stall_columns(df, f.traj, f.ts)  # without the stack's completion: every run's trajectory is saved
    assert df["stalled"].notna().all()
    add_stall_columns(df, f.traj, f.ts, stack_complete=f.t1 / 2)  # completed by t1/2: the test applies
    assert df["stalled"].notna().all()
    kt = load_folder(tiny / "kt")
    assert kt.grid_columns() == ["k_theta"]


ROOT_CONFIGS = ROOT / "configs"


def test_shipped_experiment_configs_validate_at_every_scale():
    import importlib.util

    spec = importlib.util.spec_from_file_location("run_all", ROOT_CONFIGS.parent / "experiments" / "run_all.py")
    run_all = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(run_all)
    from clx.experiments import load_config

    for name, (file, group) in run_all.EXPERIMENTS.items():
        for scale in run_all.SCALES:
            cfg = load_config(ROOT_CONFIGS / file, run_all.overrides_for(ROOT_CONFIGS / file, group, scale))
            assert cfg.n_samples >= 1, name
        # the folder's role in the report is the config's own report: section (no side-car, no name guessing)
        assert cfg.report is not None, name
        assert cfg.report.experiment in ("rates", "baseline", "stack", "semiglobal", "robustness"), name
    # the same-batch folders share what determines the random inputs
    base = load_config(ROOT_CONFIGS / run_all.EXPERIMENTS["thm1"][0])
    for name in run_all.SAME_BATCH:
        cfg = load_config(ROOT_CONFIGS / run_all.EXPERIMENTS[name][0])
        assert (cfg.seed, cfg.n_samples, cfg.t1) == (base.seed, base.n_samples, base.t1), name
        assert cfg.sampling.model_dump() == base.sampling.model_dump(), name


def test_facts_recorded_by_the_run_match_the_store(tiny):
    """The manifest's facts (written once at run time) agree with what the run measured per sample."""
    kt = load_folder(tiny / "kt")
    assert [f["grid_index"] for f in kt.facts] == [0, 1]
    for facts in kt.facts:
        rows = kt.df[kt.df["grid_point"] == facts["grid_index"]]
        assert facts["gains"]["k_theta"] == pytest.approx(float(rows["k_theta"].iloc[0]))
        np.testing.assert_allclose(facts["lambda_min"], rows["lambda_min_stack"], rtol=1e-6)
        np.testing.assert_allclose(facts["stack_times"], np.linspace(0.5, 2.0, 5))  # tiny_results' stack
        assert facts["e0_max"] == pytest.approx(float(rows["e0"].max()))
        assert facts["m1"] == pytest.approx(float(rows["m1"].min())) and facts["m2"] == pytest.approx(float(rows["m2"].max()))
        assert [c["name"] for c in facts["conditions"]] == ["kn01", "kn02"]
    json.dumps(kt.facts, allow_nan=False)  # plain JSON


def test_folder_without_facts_is_refused_with_the_way_to_redo_it(tiny, tmp_path):
    old = tmp_path / "old"
    shutil.copytree(tiny / "thm1", old)
    manifest = json.loads((old / "manifest.json").read_text())
    del manifest["facts"]
    (old / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(MissingFactsError, match="clx resume"):
        report([old], out=tmp_path / "r.md")
    res = CliRunner().invoke(main, ["report", str(old)])
    assert res.exit_code != 0 and "clx resume" in res.output and "clx run" in res.output




def test_a_batch_is_verified_only_when_its_bounding_function_held_along_every_run():
    from clx.report._analysis import lemma_verified

    df = table(n=10)
    assert lemma_verified(df) is None  # not measured
    df["lemma_margin_own"] = 0.5
    assert lemma_verified(df) is True
    df.loc[3, "lemma_margin_own"] = 1.2  # one run where |Omega| > rho(s) w
    assert lemma_verified(df) is False
