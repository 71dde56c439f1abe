"""A user's own claim (the config's ``claim:`` section): its rules on synthetic batches built to
hold / fail, and the report over users' folders: a section each, its verdict, no paper section."""

import json
import re
import shutil

import numpy as np
import pandas as pd
import pytest
import yaml
from tiny_results import tiny_results

from clx.report import _verdicts as V
from clx.report import _verdicts_user as VU
from clx.report._report import report


def batch(n=200, *, e0=0.5, e_final=1e-6, rate=1.0, theta_rel=1e-5, diverged=0, seed=0):
    """Per-run columns the user's rules read; the last ``diverged`` runs diverged."""
    rng = np.random.default_rng(seed)
    theta_norm = 4.0 + rng.uniform(-0.2, 0.2, n)
    df = pd.DataFrame(dict(status=["ok"] * n, e0=np.full(n, e0), e_final=np.full(n, e_final),
                           decay_rate_e=np.full(n, rate), theta_norm=theta_norm,
                           theta_tilde_final=theta_rel * theta_norm))
    if diverged:
        df.loc[n - diverged:, "status"] = "diverged"
        df.loc[n - diverged:, ["e_final", "decay_rate_e", "theta_tilde_final"]] = np.nan
    return df


def verdict(df, stalled=None, **claim):
    return VU.user_claim_verdict(df, claim, "mine", stalled).verdict


def test_each_kind_holds_fails_and_stays_inconclusive_when_it_should():
    # exponential: the fitted rate against the claimed one
    assert verdict(batch(rate=1.0), kind="exponential", rate=0.5) == V.HOLDS
    assert verdict(batch(rate=0.3), kind="exponential", rate=0.5) == V.FAILS
    assert verdict(batch(rate=np.nan, e_final=0.6), kind="exponential", rate=0.5) == V.FAILS  # no decay at all
    assert verdict(batch(rate=np.nan), kind="exponential", rate=0.5) == V.INCONCLUSIVE  # decayed, no rate fitted
    # asymptotic: the reduction of |e| over the horizon
    assert verdict(batch(e_final=1e-3), kind="asymptotic") == V.HOLDS
    assert verdict(batch(e_final=0.7), kind="asymptotic") == V.FAILS
    assert verdict(batch(e_final=0.1), kind="asymptotic") == V.INCONCLUSIVE  # reduced, not to 1 %
    # ultimately bounded: |e(t1)| against the claimed bound
    assert verdict(batch(e_final=1e-3), kind="ultimately_bounded", bound=1e-2) == V.HOLDS
    assert verdict(batch(e_final=1e-1), kind="ultimately_bounded", bound=1e-2) == V.FAILS
    # parameter convergence: converged against a stalled floor
    assert verdict(batch(theta_rel=1e-5), kind="parameter_convergence") == V.HOLDS
    floor = batch(theta_rel=0.05)
    assert verdict(floor, stalled=True, kind="parameter_convergence") == V.FAILS
    assert verdict(floor, stalled=False, kind="parameter_convergence") == V.INCONCLUSIVE  # still decreasing


def test_divergence_counts_against_every_kind_and_the_bounds_decide():
    for claim in ({"kind": "exponential", "rate": 0.5}, {"kind": "asymptotic"},
                  {"kind": "ultimately_bounded", "bound": 1.0}, {"kind": "parameter_convergence"}):
        assert verdict(batch(diverged=40), **claim) == V.FAILS, claim
        assert verdict(batch(n=8), **claim) == V.INCONCLUSIVE, claim  # 8 of 8: the lower bound is 0.63
    # the threshold sits on the interval: 72 of 72 clears 0.95, 71 of 71 does not
    assert verdict(batch(n=72), kind="asymptotic") == V.HOLDS
    assert verdict(batch(n=71), kind="asymptotic") == V.INCONCLUSIVE


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return tiny_results(tmp_path_factory)


def user_folder(src, dst, claim, copies=1, no_theorem=False):
    """A copy of the recorded folder ``src`` as a user's: no report: section, ``claim`` recorded as
    the run records it, its rows repeated ``copies`` times (a batch large enough to clear a bound);
    ``no_theorem``: as recorded for a law whose ``theorem`` is None."""
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("chunks"))
    table = pd.read_parquet(dst / "summary.parquet")
    table = pd.concat([table] * copies, ignore_index=True).assign(sample=lambda t: np.arange(len(t)))
    table.to_parquet(dst / "summary.parquet")
    manifest = json.loads((dst / "manifest.json").read_text())
    manifest.update(report=None, claim=claim, n_samples_total=len(table))
    if no_theorem:
        for facts in manifest["facts"]:
            facts["theorem"] = None
    (dst / "manifest.json").write_text(json.dumps(manifest))
    config = yaml.safe_load((dst / "config.yaml").read_text())
    config.pop("report")
    config["name"] = dst.name
    if claim is not None:
        config["claim"] = claim
    (dst / "config.yaml").write_text(yaml.safe_dump(config, sort_keys=False))
    return dst


def section(text, name):
    return text[text.index(f"### `{name}`"):]


def test_a_users_folders_get_their_own_sections_and_no_paper_verdicts(tiny, tmp_path):
    e_final = pd.read_parquet(tiny / "thm1" / "summary.parquet")["e_final"]
    assert (e_final > 1e-9).all() and (e_final < 1.0).all()  # what the two claims below are built around
    good = user_folder(tiny / "thm1", tmp_path / "good", {"kind": "ultimately_bounded", "bound": 1.0,
                                                          "statement": "stays within 1 rad"}, copies=18)
    bad = user_folder(tiny / "thm1", tmp_path / "bad", {"kind": "ultimately_bounded", "bound": 1e-9})
    plain = user_folder(tiny / "thm1", tmp_path / "plain", None, no_theorem=True)
    text = report([good, bad, plain], out=tmp_path / "r.md").read_text()
    assert text.startswith("# clx: verdicts on users' own claims")
    assert "## Theorem" not in text and "no results folder" not in text and "Semi-global" not in text
    assert "Baselines" not in text and "Where the paper's argument breaks" not in text
    verdicts = re.findall(r"^Verdict: (\w+) \((.+)\)$", text, flags=re.M)
    assert [v for v, _ in verdicts] == [V.HOLDS, V.FAILS]  # `plain` declares nothing: no verdict
    assert "72/72 runs meet the claim" in section(text, "good") and "stays within 1 rad" in section(text, "good")
    assert "4/4 runs contradict the claim" in section(text, "bad")
    assert "None declared" in section(text, "plain")
    summary = text[text.index("## Summary of verdicts"):text.index("## Users' folders")]
    assert "good (user's claim, ultimately_bounded) | holds" in summary
    assert "bad (user's claim, ultimately_bounded) | fails" in summary
    for fig in re.findall(r"\]\((figures/[^)]+)\)", text):
        assert (tmp_path / fig).is_file(), fig


def test_a_law_declaring_a_theorem_is_judged_by_that_theorems_rule(tiny, tmp_path):
    law = user_folder(tiny / "thm1", tmp_path / "law", None)  # the fsfb law declares theorem = 'thm1'
    text = report([law], out=tmp_path / "r.md").read_text()
    assert "the law's `theorem = 'thm1'`" in text and V.EXPONENTIAL_CRITERION in text
    assert len(re.findall(r"^Verdict: ", text, flags=re.M)) == 1


def test_a_paper_folder_beside_a_users_keeps_the_paper_sections(tiny, tmp_path):
    mine = user_folder(tiny / "thm1", tmp_path / "mine", {"kind": "asymptotic"})
    text = report([tiny / "thm1", mine], out=tmp_path / "r.md").read_text()
    assert text.startswith("# clx: verdicts on the paper's claims") and "## Theorem 1" in text
    assert "## Users' folders and their own claims" in text and "### `mine`" in text
    thm1 = text[text.index("## Theorem 1"):text.index("## Theorem 2")]
    assert "| tiny thm1 | 4 |" in thm1 and "| mine |" not in thm1 and "`mine`" not in thm1
