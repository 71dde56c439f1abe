"""The report's history-stack section: the stack claim's verdict and the answer to SPEC section 5's
open question (does ``theta_tilde`` reach zero or settle at a floor, and on what does the floor
depend), from the numbers of ``clx.report._analysis``."""

from __future__ import annotations

import numpy as np

from . import _plots as P
from . import _verdicts as V
from ._analysis import (
    batch_stats,
    by_grid_value,
    floor_by_radius,
    floor_by_theta_hat0,
    is_fixed_thm1_default,
    k_theta_column,
    mechanism_ratio,
    ok_rows,
    percentile,
    placements,
    reference_k_theta_rows,
    stack_groups,
)
from ._text import STACK_PAPER, Writer, fmt, md_table, pct, pct_ci

TITLE = "History stack: lambda_min > 0 by choice of instants removes the need for initial excitation"


def stack(rep: Writer):
    rep.w(f"## {TITLE}", "", f"**Paper.** {STACK_PAPER}", "", f"**Criterion.** {V.STACK_CRITERION}", "")
    folders = rep.by("stack")
    placement = placements(folders, rep.by("rates", "thm1"))
    rows = []
    for f in placement:
        s = batch_stats(f.df)
        t = f.stack_times
        rows.append([f.label, f"{t[0]:g} to {t[-1]:g} s ({len(t)})", fmt(s["lambda_min"]), s["n"], pct_ci(s, "ok"),
                     fmt(s["theta_rel"]), fmt(s["theta_rel_p5"]), fmt(s["theta_rel_p95"]), fmt(s["floor_pred"]),
                     pct(s["stalled"]), pct_ci(s, "converged"), pct_ci(s, "floor")])
    if rows:
        rep.w("**Evidence: stack placement** (Theorem-1 law, same batch of initial conditions and plants):", "",
              md_table(["placement", "instants", "lambda_min", "runs", "ok", "median theta_tilde(t1)/theta", "5 %",
                        "95 %", "predicted floor/theta", "stalled", "converged", "on a floor"], rows), "")
    v = V.stack_verdict(stack_groups(placement))
    floor_answer(rep, folders, placement)
    rep.fig(stack_figure(rep, folders, placement), "floor against placement, k_theta, radius; fixed against refreshed stack")
    rep.verdict(TITLE, v)


def _fixed_and_refreshed(rep: Writer):
    fixed = [f for f in rep.folders if is_fixed_thm1_default(f)]
    return fixed[:1] + [f for f in rep.folders if f.refreshed]


def floor_answer(rep: Writer, folders, placement=()):
    rep.w("### Does theta_tilde reach zero, or settle at a floor?", "")
    answer = []
    if placement:
        answer.append("with a fixed desired-state stack, median `|theta_tilde(t1)|/|theta|` by placement: " + ", ".join(
            f"{f.label} {fmt(batch_stats(f.df)['theta_rel'])} (on a floor: {pct_ci(batch_stats(f.df), 'floor')})"
            for f in placement))
    for f in [f for f in folders if f.meta.get("variable") == "k_theta"]:
        col = k_theta_column(f)
        if col is None:
            continue
        rows = [[fmt(val), s["n"], pct_ci(s, "ok"), fmt(s["theta_rel"]), fmt(s["theta_rel_p95"]), fmt(s["floor_pred"]),
                 pct(s["stalled"]), pct_ci(s, "converged"), pct_ci(s, "floor")] for val, s in by_grid_value(f.df, col)]
        answer.append(f"against k_theta ({f.label}): " + ", ".join(f"{r[0]}: {r[3]}" for r in rows))
        rep.w(f"**Floor against k_theta** (`{f.label}`, {f.controller}):", "",
              md_table(["k_theta", "runs", "ok", "median theta_tilde(t1)/theta", "95 %", "predicted floor/theta",
                        "stalled", "converged", "on a floor"], rows), "")
    for f in [f for f in folders if f.meta.get("variable") in ("radius", "k_theta")]:
        rf = floor_by_radius(f)
        rows = [[f"<= {r['radius']:g}", r["n"], fmt(r["median"]), fmt(r["p95"]), fmt(r["predicted"])] for r in rf.rows]
        rep.w(f"**Floor against the initial error `|e(0)|`** (`{f.label}`, {rf.which}; ok runs):", "",
              md_table(["|e(0)| bin (rad)", "runs", "median theta_tilde(t1)/theta", "95 %", "predicted floor/theta"],
                       rows), "",
              f"Log-log slope of `|theta_tilde(t1)|/|theta|` against `|e(0)|`: {fmt(rf.slope)} (1 = proportional).", "")
        answer.append(f"against |e(0)| ({f.label}, {rf.which}): " + ", ".join(f"{r[0]} rad: {r[2]}" for r in rows)
                      + f" (log-log slope {fmt(rf.slope)})")
    for f in [f for f in folders if f.meta.get("variable") == "theta_hat0"]:
        rows = []
        for r in floor_by_theta_hat0(f):
            s = r["stats"]
            rows.append([r["grid_point"], s["n"], fmt(r["initial"]), fmt(s["theta_rel"]), fmt(s["theta_rel_p95"]),
                         fmt(s["floor_pred"]), pct_ci(s, "converged"), pct_ci(s, "floor")])
        answer.append(f"against the initial parameter error ({f.label}): " + ", ".join(
            f"|theta_tilde(0)|/|theta| {r[2]}: {r[3]}" for r in rows))
        rep.w(f"**Floor against the initial parameter error** (`{f.label}`, {f.controller}; grid points of "
              "`theta_hat0`):", "",
              md_table(["grid point", "runs", "median theta_tilde(0)/theta", "median theta_tilde(t1)/theta", "95 %",
                        "predicted floor/theta", "converged", "on a floor"], rows), "")
    # damping / feedback gains: the gain sweeps of the semi-global experiment and the in-hypothesis batch
    rows = []
    for f in rep.by("semiglobal"):
        col = (f.grid_columns() or [None])[0]
        if col is None:
            continue
        for val, s in by_grid_value(f.df, col):
            rows.append([f.label, f"{col} = {fmt(val)}", s["n"], fmt(s["theta_rel"]), fmt(s["theta_rel_p95"]),
                         pct_ci(s, "converged"), pct_ci(s, "floor")])
    for f in rep.by("rates", "thm1"):
        s = batch_stats(f.df)
        kn = f"k_n1 = {fmt(f.gain('kn1') or 0.0)}, k_n2 = {fmt(f.gain('kn2') or 0.0)}"
        rows.append([f.label, kn, s["n"], fmt(s["theta_rel"]), fmt(s["theta_rel_p95"]), pct_ci(s, "converged"),
                     pct_ci(s, "floor")])
    if rows:
        rep.w("**Floor against the damping / feedback gains** (semi-global sweeps over all their `|e(0)|`, and "
              "Theorem 1 with and without the damping of (kn01)/(kn02)):", "",
              md_table(["batch", "gain", "runs", "median theta_tilde(t1)/theta", "95 %", "converged", "on a floor"],
                       rows), "")
        answer.append("against damping / feedback gains: " + ", ".join(f"{r[0]} {r[1]}: {r[3]}" for r in rows))
    compared = _fixed_and_refreshed(rep)
    if any(f.refreshed for f in compared) and not compared[0].refreshed:
        rows = []
        for f in compared:
            s = batch_stats(f.df)
            kind = "refreshed, period " + fmt(f.refresh_period) + " s" if f.refreshed else "fixed"
            rows.append([f.label, kind, s["n"], fmt(s["theta_rel"]), fmt(s["theta_rel_p95"]), fmt(s["floor_pred"]),
                         pct(s["stalled"]), pct_ci(s, "converged"), pct_ci(s, "floor")])
        answer.append("fixed against refreshed stack: " + ", ".join(f"{r[0]} ({r[1]}): {r[3]}" for r in rows))
        rep.w("**Fixed against refreshed stack** (same batch):", "",
              md_table(["batch", "stack", "runs", "median theta_tilde(t1)/theta", "95 %",
                        "predicted floor/theta", "stalled", "converged", "on a floor"], rows), "")
    ratio = mechanism_ratio(rep.folders)
    if ratio is not None:
        rep.w(f"**Mechanism.** Over {len(ratio)} ok runs of the paper's three laws, the measured "
              f"`|theta_tilde(t1)|` divided by the floor predicted from the recorded stack, "
              f"`|theta - A^-1 b|`, has median {fmt(percentile(ratio, 50))} (5-95 %: {fmt(percentile(ratio, 5))} to "
              f"{fmt(percentile(ratio, 95))}). A ratio near 1 means the estimate sits at the CL term's fixed point "
              "`A^-1 b = theta + A^-1 sum Y_i^T Omega_i`, whose offset is set by the residuals `Omega_i` frozen "
              "at the recording instants. (boundYdfS) bounds that constant sum by the current `|r(t)|`, "
              "which tends to zero; a non-zero floor is the measured contradiction.", "")
        answer.append(f"measured/predicted floor ratio median {fmt(percentile(ratio, 50))} over {len(ratio)} runs")
    # the exact loop only: the robustness batches' ICL runs have U_i != Y_f theta by design
    for f in [f for f in rep.folders if f.controller == "icl" and f.experiment != "robustness"]:
        answer.append(f"the actual-state stack ({f.label}, `U_i = Y_f(t_i) theta` exactly) reaches "
                      f"{fmt(batch_stats(f.df)['theta_rel'])}")
    if answer:
        rep.w("**Answer.** " + "; ".join(answer) + ".", "")


def stack_figure(rep: Writer, folders, placement) -> str | None:
    """The floor figure's data, drawn by ``clx.report._plots.stack_floor``."""
    kt = [f for f in folders if f.meta.get("variable") == "k_theta"]
    refreshed = [f for f in rep.folders if f.refreshed]
    if not (placement or kt or refreshed):
        return None
    curves = []
    for f in kt:
        col = k_theta_column(f)
        if col is None:
            continue
        g = ok_rows(f.df).groupby(col)["theta_rel"]
        med = g.median()
        curves.append((med.index, med.to_numpy(), g.quantile(0.05).to_numpy(), g.quantile(0.95).to_numpy()))
    by_radius = []
    for f in [f for f in folders if f.meta.get("variable") in ("radius", "k_theta")]:
        df, _ = reference_k_theta_rows(f)
        by_radius.append((f.label, df["e0"], df["theta_rel"]))
    medians = []
    for f in _fixed_and_refreshed(rep):
        if f.ts is None:
            continue
        ds = f.ts.isel(grid_point=0) if "grid_point" in f.ts.dims else f.ts
        medians.append((("refreshed: " if f.refreshed else "fixed: ") + f.label, np.asarray(ds["time"]),
                        np.asarray(ds["theta_tilde_norm"].sel(quantile=0.5))))
    return P.stack_floor(rep.figdir / "stack_floor.png",
                         [(f.label, ok_rows(f.df)["theta_rel"].to_numpy(float)) for f in placement],
                         curves, by_radius, medians)
