"""The report's section on users' folders: a folder whose config has no ``report:`` section gets a
section of its own, with the claim its config declares (``claim:``, judged by
``clx.report._verdicts_user``) or, failing that, its law's ``theorem`` (judged by the paper's
rule for that theorem), its measured fractions with their 95 % intervals, and its verdict."""

from __future__ import annotations

from . import _plots as P
from . import _verdicts as V
from ._analysis import batch_stats, theorem_batch
from ._inputs import USER
from ._text import CLAIMS, Writer, fmt, md_table, pct_ci
from ._verdicts_user import claim_text, user_claim_verdict


def user_folders(rep: Writer) -> list:
    return [f for f in rep.folders if f.experiment == USER]


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _measurements(rep: Writer, f) -> None:
    s = batch_stats(f.df)
    rep.w(md_table(["runs", "ok", "diverged", "max_steps", "median |e(t1)| (rad)", "median decay rate of |e| (1/s)",
                    "median theta_tilde(t1)/theta", "converged"],
                   [[s["n"], pct_ci(s, "ok"), pct_ci(s, "diverged"), pct_ci(s, "max_steps"), fmt(s["e_final"]),
                     fmt(s["rate_e"]), fmt(s["theta_rel"]), pct_ci(s, "converged")]]), "")


def _own_claim(rep: Writer, f, claim: dict) -> None:
    v = user_claim_verdict(f.df, claim, f.label, f.df["stalled"])
    statement = _one_line(claim.get("statement") or "") or "(no statement given)"
    rep.w(f"**Claim** (the config's `claim:` section). {statement} As clx reads it: {claim_text(claim)}.", "",
          f"**Criterion.** {v.criterion}", "", "**Evidence.**", "")
    _measurements(rep, f)
    rep.w(md_table(["runs", "meet the claim", "contradict it"],
                   [[v.numbers["n"], pct_ci(v.numbers, "meets"), pct_ci(v.numbers, "contradicts")]]), "")
    rep.verdict(f"{f.label} (user's claim, {claim['kind']})", v)


def _theorem_claim(rep: Writer, f) -> None:
    spec = CLAIMS[f.theorem]
    b = theorem_batch(f, spec["kind"])
    rep.w(f"**Claim** (the law's `theorem = {f.theorem!r}`). {spec['title']}: {spec['paper']}", "",
          f"**Criterion.** {b.verdict.criterion}", "", "**Evidence.**", "")
    _measurements(rep, f)
    rep.w(md_table(["runs", "meet every condition", "on a floor", "envelope violated"],
                   [[b.stats["n"], pct_ci(b.verdict.numbers, "meets"), pct_ci(b.verdict.numbers, "floor"),
                     pct_ci(b.verdict.numbers, "violated")]]), "")
    rep.verdict(f"{f.label} (user's law, {f.theorem})", b.verdict)


def user_claims(rep: Writer) -> None:
    """One sub-section per user folder (none: nothing written)."""
    folders = user_folders(rep)
    if not folders:
        return
    rep.w("## Users' folders and their own claims", "",
          "Folders whose config has no `report:` section: each is judged on the claim its config declares "
          "(`claim:`), else on its law's `theorem`, else only measured. The thresholds and intervals are the "
          f"paper's verdicts' (`HOLD_FRACTION = {V.HOLD_FRACTION}`, `FAIL_FRACTION = {V.FAIL_FRACTION}`, "
          f"{V.CONFIDENCE_TEXT} Clopper-Pearson bounds).", "")
    for i, f in enumerate(folders):
        where = f"Folder `{rep.rel(f.path)}`: {f.controller}, {len(f.df)} runs, t1 = {fmt(f.t1)} s."
        rep.w(f"### `{f.label}`", "", where, "")
        if f.user_claim is not None:
            _own_claim(rep, f, f.user_claim)
        elif f.theorem in CLAIMS:
            _theorem_claim(rep, f)
        else:
            rep.w("**Claim.** None declared (no `claim:` section in its config, and its law's `theorem` is None): "
                  "its measurements only, no verdict.", "")
            _measurements(rep, f)
        title = f"{f.label}: median and 5-95 % bands of |e|, |theta_tilde|, |y| over time"
        rep.fig(P.batch_envelopes([(f.label, f.ts)], rep.figdir / f"user_{i}_envelopes.png", title),
                f"error bands, {f.label}")
