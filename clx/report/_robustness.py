"""The report's sections on SPEC section 7: "Robustness" (tracking error, parameter floor and
distance to ``theta*`` against each robustness input's level, per law) and "What does hold" (the
three corrected claims, each with its verdict from ``clx.report._verdicts_corrected`` and its evidence).

Robustness folders are those whose summary has the level columns of a ``perturbation`` section;
each input's table takes the rows where every *other* input is off (one input at a time)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from . import _plots as P
from . import _verdicts as V
from . import _verdicts_corrected as VC
from ._analysis import ok_rows, percentile
from ._text import Writer, fmt, md_table, pct

INPUTS = {  # level column -> what it is
    "noise_rms": "sensor noise on q, RMS per joint (rad)",
    "disturbance_max": "torque disturbance bound d_max (N m)",
    "coulomb": "unmodelled Coulomb friction F_c (N m)",
    "drift": "relative drift delta of the plant parameters",
}


def robustness_rows(folders, level: str) -> pd.DataFrame:
    """One row per (folder, level value) with the other inputs off: runs, ok fraction and the
    medians of ``|e(t1)|``, ``|theta_tilde(t1)| / |theta|``, ``|theta_hat(t1) - theta*|`` and
    ``|theta - theta*|`` over the ok runs."""
    rows = []
    for f in folders:
        df = f.df
        if level not in df.columns or not np.any(df[level].to_numpy(float) > 0):
            continue
        others = [c for c in INPUTS if c != level and c in df.columns]
        quiet = df[(df[others].to_numpy(float) == 0).all(axis=1)] if others else df
        for value, g in quiet.groupby(level, sort=True):
            ok = ok_rows(g)
            rows.append(dict(label=f.label, controller=f.controller, level=float(value), n=len(g),
                             ok=(g["status"] == "ok").mean(), e_final=percentile(ok["e_final"], 50),
                             theta_rel=percentile(ok["theta_rel"], 50),
                             theta_star_error=percentile(ok.get("theta_star_error_final", pd.Series(dtype=float)), 50),
                             theta_star_floor=percentile(ok.get("theta_star_floor", pd.Series(dtype=float)), 50)))
    return pd.DataFrame(rows)


def robustness(rep: Writer):
    rep.w("## Robustness (SPEC section 7)", "",
          "Each robustness input is sampled per run from the run's key (band-limited sums of sinusoids for noise and "
          "disturbance, smoothed Coulomb friction absent from the regressor, sinusoidal parameter drift). A section with "
          "every level at 0 runs the exact loop, bit for bit; a level 0 inside a perturbed batch matches it to rounding "
          "(another XLA program). Per input, the rows where every other input is off; medians over the ok "
          "runs. `theta_tilde(t1)/theta` is the parameter floor, `|theta_hat - theta*|` the distance to the CL fixed "
          "point of the recorded stack (which the inputs move), `|theta - theta*|` that fixed point's own offset.", "")
    folders = [f for f in rep.folders if any(c in f.df.columns for c in INPUTS)]
    if not folders:
        rep.w("No results folder with a `perturbation` section.", "")
        return
    for level, what in INPUTS.items():
        table = robustness_rows(folders, level)
        if table.empty:
            continue
        rep.w(f"### `{level}`: {what}", "")
        rows = [[r.label, r.controller, fmt(r.level), r.n, pct(r.ok), fmt(r.e_final), fmt(r.theta_rel),
                 fmt(r.theta_star_error), fmt(r.theta_star_floor)] for r in table.itertuples()]
        rep.w(md_table(["batch", "controller", level, "runs", "ok", "median |e(t1)|", "median theta_tilde(t1)/theta",
                        "median |theta_hat(t1) - theta*|", "median |theta - theta*|"], rows), "")
        rep.fig(P.robustness_curves(table, level, rep.figdir / f"robustness_{level}.png", what), f"robustness: {level}")


def _corrected_folders(rep: Writer):
    """Claims 1-2: the paper's laws with the fixed desired-state stack (the theorem batches)."""
    return [f for f in rep.by("rates") if not f.refreshed and "t_reach_star" in f.df.columns]


def _recovery_folders(rep: Writer):
    """Claim 3: refreshed-stack and actual-state-stack (ICL) batches."""
    return [f for f in rep.folders if f.experiment in ("baseline", "rates") and (f.refreshed or f.controller == "icl")]


def _corrected_claim(rep: Writer, folders, heading, criterion, mask_of, verdict_of, columns, evidence_of, title,
                     claim):
    """One counted corrected claim: its criterion, a row per batch (``evidence_of(ok runs)`` under
    ``columns``) with the batch's verdict from ``verdict_of(*count(mask_of(df)))``, and the
    combined verdict."""
    rep.w(heading, "", f"**Criterion.** {criterion}", "")
    verdicts, rows = [], []
    for f in folders:
        mask = mask_of(f.df)
        v = verdict_of(*VC.count(mask), claim=f.label)
        verdicts.append(v)
        rows.append([f.label, f.controller, len(f.df), pct(mask.mean()), *evidence_of(ok_rows(f.df)), v.verdict])
    if rows:
        rep.w(md_table(["batch", "controller", "runs", "meet", *columns, "verdict"], rows), "")
    rep.verdict(title, V.combine(claim, verdicts))


def what_holds(rep: Writer):
    rep.w("## What does hold: the corrected claims (SPEC section 7)", "",
          "With a fixed desired-state stack the estimate settles at the CL term's fixed point "
          "`theta* = A^-1 b = theta + A^-1 sum_i Y_i^T Omega_i`, not at `theta`. The claims tested in its place, each "
          "with its criterion fixed in `clx/report/_verdicts_corrected.py` before the runs:", "")
    folders = _corrected_folders(rep)

    _corrected_claim(
        rep, folders, "### 1. Ultimate boundedness about theta* once the stack is complete",
        VC.THETA_STAR_CRITERION, VC.theta_star_convergence_mask, VC.theta_star_convergence_verdict,
        ["median |theta_hat(t1) - theta*|", "tolerance", "reached", "median t_reach (s)", "median rate to tol"],
        lambda ok: [fmt(percentile(ok["theta_star_error_final"], 50)), fmt(percentile(ok["theta_star_tol"], 50)),
                    pct(np.isfinite(ok["t_reach_star"]).mean() if len(ok) else None),
                    fmt(percentile(ok["t_reach_star"], 50)), fmt(percentile(ok["rate_reach_star"], 50))],
        "Corrected claim 1: theta_hat ultimately bounded about theta*", "theta_star")

    def bound_evidence(ok):
        bound = V._column(ok, "apriori_bound_appendix")
        ratio = ok["theta_star_floor"].to_numpy(float) / bound
        return [fmt(percentile(ok["theta_star_floor"], 50)), fmt(percentile(bound, 50)),
                fmt(percentile(ratio, 50)), fmt(percentile(ratio, 95)),
                fmt(percentile(V._column(ok, "apriori_bound_own"), 50)),
                fmt(percentile(V._column(ok, "lemma_margin_appendix"), 100))]

    _corrected_claim(
        rep, folders, "### 2. An a-priori floor bound from the tracking errors at the recording instants",
        VC.ULTIMATE_BOUND_CRITERION, VC.ultimate_bound_mask, VC.ultimate_bound_verdict,
        ["median |theta - theta*|", "median a-priori bound (appendix rho)", "median ratio", "95 % ratio",
         "median bound with the law's rho", "largest lemma margin (appendix rho)"], bound_evidence,
        "Corrected claim 2: a-priori bound on |theta - theta*|", "ultimate_bound")

    rep.w("### 3. Recovery with a refreshed or an actual-state stack", "", f"**Criterion.** {VC.RECOVERY_CRITERION}", "")
    verdicts, rows = [], []
    for f in _recovery_folders(rep):
        v = VC.recovery_batch_verdict(*VC.count(VC.recovery_mask(f.df)), claim=f.label)
        verdicts.append(v)
        ok = ok_rows(f.df)
        stack = f"refreshed ({fmt(f.refresh_period)} s)" if f.refreshed else "actual-state (ICL)"
        rows.append([f.label, f.controller, stack, len(f.df), fmt(percentile(ok["theta_rel"], 50)),
                     fmt(percentile(V._column(ok, "decay_rate_theta"), 50)), pct(V.converged_mask(f.df).mean()),
                     v.verdict])
    if rows:
        rep.w(md_table(["batch", "controller", "stack", "runs", "median theta_tilde(t1)/theta",
                        "median decay rate theta",
                        "converged", "verdict"], rows), "")
    rep.verdict("Corrected claim 3: recovery of theta_tilde -> 0", VC.recovery_verdict(verdicts))
