"""The report's sections on the theorems, the semi-global regions, the baselines and the bound
check (the stack sections are ``clx.report._stack_sections``): numbers from ``clx.report._analysis``,
verdicts from ``clx.report._verdicts``, figures from ``clx.report._plots``, written as Markdown."""

from __future__ import annotations

import datetime

import numpy as np
import pandas as pd

from . import _plots as P
from . import _verdicts as V
from . import _verdicts_region as VR
from ._analysis import (
    MIN_BIN,
    batch_stats,
    ok_rows,
    radius_edges,
    rate_quantiles,
    same_batch,
    semiglobal_runs,
    semiglobal_table,
    theorem_batch,
)
from ._text import (
    CLAIMS,
    SEMIGLOBAL_PAPER,
    Writer,
    conditions_text,
    fmt,
    max_steps_advice,
    md_table,
    pct_ci,
    pct_interval,
    quantile_cell,
    stalled_inertia_ratio,
)
from ..stats._confidence import binomial_ci, smallest_clearing_batch


def header(rep: Writer, paper: bool = True):
    rep.w("# clx: verdicts on the paper's claims" if paper else "# clx: verdicts on users' own claims", "")
    rep.w(f"Generated {datetime.datetime.now().astimezone().isoformat(timespec='seconds')} by `clx report` "
          f"from {len(rep.folders)} results folders. Every criterion below is fixed in `clx/report/_verdicts*.py` "
          "before the runs it judges (some cite a pilot measurement that motivated them, and say so); the "
          "thresholds are "
          f"`HOLD_FRACTION = {V.HOLD_FRACTION}`, `FAIL_FRACTION = {V.FAIL_FRACTION}`, `ZERO_TOL = {V.ZERO_TOL}`, "
          f"`FLOOR_TOL = {V.FLOOR_TOL}`, `STALL_RATIO = {V.STALL_RATIO}`, "
          f"`ASYMPTOTIC_REDUCTION = {V.ASYMPTOTIC_REDUCTION}`. Every fraction is shown as `x % [lo, hi]`, its "
          f"exact two-sided {V.CONFIDENCE_TEXT} Clopper-Pearson interval (`clx.stats.binomial_ci`), and every "
          "verdict rests on those bounds: a verdict is only as strong as the number of runs allows (an "
          f"all-successful batch clears {V.HOLD_FRACTION} only from {smallest_clearing_batch(V.HOLD_FRACTION)} runs "
          "on). Multiplicity: each claim's verdict combines its batches by `COMBINE_RULE` (any failing batch fails "
          "it); the intervals are per batch, not adjusted for the number of batches, so across the report's "
          "verdicts the chance that some interval misses is larger than 5 %.", "")
    commits = sorted({(f.manifest.get("git_commit") or "-")[:8] for f in rep.folders})
    if len(commits) > 1:
        rep.w(f"**The folders ran at {len(commits)} commits** ({', '.join(commits)}): their columns may differ.", "")
    rows = []
    for f in rep.folders:
        m = f.manifest
        dev = (m.get("device") or {}).get("jax_backend", "-")
        rt = m.get("all_chunks", {}).get("wall_s")
        rows.append([f"`{rep.rel(f.path)}`", f.experiment, f.label, f.controller, len(f.df), f.config.get("seed"),
                     fmt(f.t1), (f.config.get("solver") or {}).get("method", "-"), dev, fmt(rt, ".0f"),
                     (m.get("git_commit") or "-")[:8]])
    rep.w("## Results folders", "", md_table(["folder", "experiment", "label", "controller", "runs", "seed", "t1 (s)",
                                              "solver", "backend", "run s", "commit"], rows), "")
    stalled_runs(rep)
    user_laws(rep)
    rep.summary_at = len(rep.lines)


def stalled_runs(rep: Writer):
    """One line per folder whose runs stopped at the step limit: how many, on which solver, and
    what to try (``max_steps_advice``)."""
    lines = []
    for f in rep.folders:
        stalled = f.manifest.get("counts_by_status", {}).get("max_steps", 0)
        if stalled:
            solver = f.config.get("solver") or {}
            method = solver.get("method", "auto")
            advice = max_steps_advice(method, solver.get("max_steps"), stalled_inertia_ratio(f.df))
            lines.append(f"- `{f.label}`: {stalled} of {len(f.df)} runs stopped at `max_steps` "
                         f"({solver.get('max_steps', '-')}) on solver `{method}`: {advice}.")
    if lines:
        rep.w("Runs that stopped at the step limit (their rows are kept, with status `max_steps`):", "", *lines, "")


def user_laws(rep: Writer):
    """One line per folder of a user's law: which claim it is judged against (its own ``theorem``)."""
    lines = []
    for f in rep.folders:
        if not f.controller.startswith("user law: "):
            continue
        claim = f.theorem
        if f.experiment == "user":
            how = "a user's folder (no `report:` section): in its own section, on its own claim"
        elif claim is not None:
            how = f"judged against its own `theorem = {claim!r}`"
        else:
            how = f"declares no theorem (`theorem = None`): reported in the paper's `{f.experiment}` section"
        lines.append(f"- `{f.label}` ({f.controller}): {how}.")
    if lines:
        rep.w("User laws (written against `clx.controllers.AbstractController`, loaded from the user's code):", "",
              *lines, "")


def _rates_figure(rep: Writer, folders, name: str, title: str) -> str:
    return P.batch_rates([(f.label, ok_rows(f.df)) for f in folders], rep.figdir / name, title)


def _envelopes_figure(rep: Writer, folders, name: str, title: str) -> str | None:
    return P.batch_envelopes([(f.label, f.ts) for f in folders], rep.figdir / name, title)


def hypotheses_text(b) -> str:
    """What was verified along the runs: the lemma's margins with the law's and the appendix's
    bounding functions (above 1: the lemma fails along a run)."""
    s = b.stats
    if not np.isfinite(s["lemma_own"]):
        return "The bounding functions were not measured along these runs (hypotheses unverified)."
    held = "held" if s["lemma_own"] <= 1 else "failed"
    return (f"Along the runs the lemma |Omega| <= rho(s) w {held} with the law's bounding function (largest "
            f"margin {s['lemma_own']:.3g}; median max |Omega|/w {s['omega_ratio']:.3g}); with the appendix's, "
            f"derived from the plant's constants, the largest margin was {s['lemma_appendix']:.3g} (above 1: violated). "
            f"Inside the verified hypotheses: **{ {True: 'yes', False: 'no', None: 'unverified'}[b.in_hypotheses] }**.")


def measurement_rules(folders, *names) -> list[str]:
    """The rules that defined the measured columns, as the folders' manifests recorded them (one
    line per distinct text)."""
    texts = []
    for f in folders:
        for name in names:
            text = (f.manifest.get("rules") or {}).get(name)
            if text and text not in texts:
                texts.append(text)
    return texts or ["(These folders predate the recorded measurement rules: rerun them for the decay-phase rates "
                     "and the envelope test.)"]


def theorem(rep: Writer, key: str):
    spec = CLAIMS[key]
    rep.w(f"## {spec['title']}", "", f"**Paper.** {spec['paper']}", "")
    crit = V.EXPONENTIAL_CRITERION if spec["kind"] == "exponential" else V.ASYMPTOTIC_CRITERION
    rep.w(f"**Criterion.** {crit}", "", f"{V.COMBINE_RULE}", "")
    folders = rep.by("rates", key)
    if not folders:
        rep.w("**Evidence.** No results folder for this claim.", "")
        rep.verdict(spec["title"], V.Verdict(key, V.INCONCLUSIVE, "no results folder for this claim", crit))
        return
    batches = [theorem_batch(f, spec["kind"]) for f in folders]
    cond_lines = [f"- `{b.folder.label}`: gains {'satisfy' if b.conditions.satisfied else 'do not satisfy'} the "
                  f"conditions: {conditions_text(b.conditions)}. {hypotheses_text(b)}" for b in batches]
    rows = []
    for b in batches:
        s, v = b.stats, b.verdict
        rows.append([b.folder.label, s["n"], pct_ci(s, "ok"), pct_ci(s, "diverged"), pct_ci(s, "max_steps"), fmt(s["rate_e"]),
                     fmt(s["rate_theta"]), fmt(s["rate_y"]), fmt(s["rate_theorem"]), fmt(s["rate_ratio"]),
                     pct_ci(s, "violated"), fmt(s["reveal"]), fmt(s["kappa"]),
                     fmt(s["theta_rel"]), fmt(s["theta_rel_p95"]), fmt(s["floor_pred"]), pct_ci(s, "converged"),
                     pct_ci(s, "floor"), pct_ci(v.numbers, "meets"), v.verdict])
    rep.w("**Evidence.** Gain conditions:", "", *cond_lines, "")
    rep.w(md_table(["batch", "runs", "ok", "diverged", "max_steps", "median decay rate e", "median decay rate theta",
                    "median decay rate y", "theorem's rate", "measured / theorem's rate (y)", "envelope violated",
                    "median reveal time (s)", "median kappa",
                    "median theta_tilde(t1)/theta", "95 %", "predicted floor/theta (median)", "converged",
                    "on a floor", "meet all", "batch verdict"], rows), "")
    rep.w(*measurement_rules(folders, "decay", "envelope", "lemma"), "")
    rate_quantile_table(rep, [b.folder for b in batches])
    rep.w("`predicted floor` is `|theta - A^-1 b|` from the recorded stack (`A = sum Y_i^T Y_i`, "
          "`b = sum Y_i^T U_i`): the estimate the CL term drives to, up to the persistent disturbance that the "
          "residual tracking error leaves through the gradient term.", "")
    rep.fig(_rates_figure(rep, folders, f"rates_{key}.png", spec["title"]), f"rate distributions, {key}")
    rep.fig(_envelopes_figure(rep, folders, f"envelopes_{key}.png", spec["title"]), f"envelopes, {key}")
    for b in batches:
        rep.w(f"- batch `{b.verdict.claim}`: {b.verdict.verdict}: {b.verdict.reason}")
    rep.w("")
    rep.verdict(spec["title"], V.combine(key, [b.verdict for b in batches]))


def rate_quantile_table(rep: Writer, folders):
    """5 %, median and 95 % of each rate over the ok runs, with order-statistic intervals."""
    rows = []
    for f in folders:
        for col, q in rate_quantiles(f.df).items():
            rows.append([f.label, col, int(q["n"].iloc[0])] + [quantile_cell(r) for _, r in q.iterrows()])
    rep.w(f"Rate quantiles over the ok runs, each with its distribution-free {V.CONFIDENCE_TEXT} order-statistic "
          "interval `[x_(l), x_(u)]` (`clx.stats.quantile_intervals`; none below 6 runs for the median, 72 for "
          "the 5 % and 95 % quantiles):", "",
          md_table(["batch", "rate (1/s)", "ok runs", "5 %", "median", "95 %"], rows), "")


def _radius_rows(piv, cell) -> list[list]:
    return [[f"<= {r:g}"] + [cell(piv.loc[r, g]) for g in piv.columns] for r in piv.index]


def _roa_figure(rep: Writer, f, gcol, law) -> str:
    """The region of attraction per gain: semi-global success on (``|e(0)|``, ``|theta_tilde(0)|``)."""
    runs = semiglobal_runs(f)
    panels = [(f"{gcol} = {fmt(g)}" if gcol else f.label,
               VR.roa_cells(r["e0"].to_numpy(float), r["theta_tilde0"].to_numpy(float), r["success"].to_numpy(bool)))
              for g, r in list(runs.groupby("gain"))[:P.ROA_MAX_PANELS]]
    return P.roa_map(panels, rep.figdir / f"roa_{law}_{f.path.name}.png", f"{f.label}: semi-global success per cell")


def semiglobal(rep: Writer):
    folders = rep.by("semiglobal")
    laws = sorted({f.claim or f.controller for f in folders}) or ["thm1", "thm2", "thm3"]
    rep.w("## Semi-global regions: success against initial-error radius and gains", "",
          f"**Paper.** {SEMIGLOBAL_PAPER}", "", f"**Criterion.** {VR.SEMIGLOBAL_CRITERION}", "")
    for law in laws:
        title = f"Semi-global region, {law} law"
        fs = [f for f in folders if (f.claim or f.controller) == law]
        rep.w(f"### {title}", "")
        if not fs:
            rep.w("No results folder.", "")
            rep.verdict(title, V.Verdict(f"semiglobal-{law}", V.INCONCLUSIVE, "no results folder", VR.SEMIGLOBAL_CRITERION))
            continue
        tables = [(f, *semiglobal_table(f)) for f in fs]
        for f, gcol, t in tables:
            if t.empty:
                rep.w(f"`{f.label}`: fewer than {MIN_BIN} runs in every (radius bin, gain) cell: nothing to read.", "")
                continue
            piv = t.pivot(index="radius", columns="gain", values="success")
            cells = VR.semiglobal_cells(t)
            cells["cell"] = [pct_interval(r.success, r.ci_lo, r.ci_hi) for r in cells.itertuples()]
            piv_ci = cells.pivot(index="radius", columns="gain", values="cell")
            heads = ["|e(0)|"] + [fmt(g) for g in piv.columns]
            rep.w(f"Success fraction with its {V.CONFIDENCE_TEXT} interval, `{f.label}` ({f.controller}; rows: `|e(0)|` "
                  f"bin in rad, columns: `{gcol}`):", "", md_table(heads, _radius_rows(piv_ci, str)), "")
            piv_r = t.pivot(index="radius", columns="gain", values="rate_e")
            rep.w("Median fitted rate of `|e|` (1/s):", "", md_table(heads, _radius_rows(piv_r, fmt)), "")
            piv_e = t.pivot(index="radius", columns="gain", values="e_final")
            rep.w("Median `|e(t1)|` (rad); success needs `|e(t1)| <= max(1e-2 |e(0)|, 1e-4)`, so a residual "
                  "tracking error (e.g. left by a parameter-error floor) fails small-`|e(0)|` bins first:", "",
                  md_table(heads, _radius_rows(piv_e, fmt)), "")
            piv_d = t.pivot(index="radius", columns="gain", values="diverged")
            lo, hi = binomial_ci(t["n_diverged"].to_numpy(int), t["n"].to_numpy(int), V.CONFIDENCE)
            div_cells = t.assign(cell=[pct_interval(f, a, b) for f, a, b in zip(t["diverged"], lo, hi)])
            rep.w(f"Diverged fraction with its {V.CONFIDENCE_TEXT} interval:", "",
                  md_table(heads, _radius_rows(div_cells.pivot(index="radius", columns="gain", values="cell"), str)),
                  "")
            stops = []
            for g in piv.columns:
                bad = [f"<= {fmt(r)}" for r in piv.index if not piv.loc[r, g] >= V.HOLD_FRACTION]
                div = [f"<= {fmt(r)}" for r in piv_d.index if piv_d.loc[r, g] > 0]
                stops.append(f"`{gcol}` = {fmt(g)}: " + (f"below 95 % success in bins {', '.join(bad)}" if bad
                                                          else "at least 95 % success in every bin")
                             + (f", divergence in bins {', '.join(div)}" if div else ", no divergence"))
            rep.w("Where it stops working: " + "; ".join(stops) + ".", "")
            name = P.semiglobal_map(piv.to_numpy(float), [fmt(g) for g in piv.columns],
                                    [f"<= {r:g}" for r in piv.index], gcol,
                                    rep.figdir / f"semiglobal_{law}_{f.path.name}.png", f"{f.label}")
            rep.fig(name, f"success map {law}")
            runs_f = semiglobal_runs(f)
            if not any(VR.constant_axis(r[a]) for _, r in runs_f.groupby("gain") for a in ("e0", "theta_tilde0")):
                rep.fig(_roa_figure(rep, f, gcol, law), f"region of attraction {law}")
        table = pd.concat([t for _, _, t in tables], ignore_index=True)
        runs = pd.concat([semiglobal_runs(f) for f in fs], ignore_index=True)
        v = VR.semiglobal_verdict(table, claim=f"semiglobal-{law}", runs=runs, edges=radius_edges(runs["e0"]))
        e0max = max(float(np.nanmax(f.df["e0"])) for f in fs)
        v.reason += f"; tested |e(0)| <= {e0max:.2f} rad, {sum(len(f.df) for f in fs)} runs"
        rep.verdict(title, v)


def baselines(rep: Writer):
    rep.w("## Baselines on the same batch (SPEC section 6)", "")
    ref = [f for f in rep.by("rates", "thm1") if not f.meta.get("in_hypotheses")]
    base = rep.by("baseline")
    group = ref[:1] + base
    if not base:
        rep.w("No baseline results folder.", "")
        return
    rows = []
    for f in group:
        s = batch_stats(f.df)
        stack = "refreshed" if f.refreshed else ("none (k_theta = 0)" if f.controller == "no_cl" else "fixed")
        rows.append([f.label, f.controller, stack, s["n"], pct_ci(s, "ok"), pct_ci(s, "diverged"), fmt(s["e_final"]),
                     fmt(s["rate_e"]), fmt(s["rate_theta"]), fmt(s["theta_rel"]), fmt(s["theta_rel_p95"]),
                     pct_ci(s, "converged"), pct_ci(s, "floor")])
    rep.w(f"Same random batch of initial conditions and plants in every row: **{same_batch(group)}**.", "",
          md_table(["batch", "controller", "stack", "runs", "ok", "diverged", "median |e(t1)|", "median rate_e",
                    "median rate_theta", "median theta_tilde(t1)/theta", "95 %", "converged", "on a floor"],
                   rows), "",
          *measurement_rules(group, "decay"), "")
    title = "baselines and Theorem 1 on the same batch"
    rep.fig(_envelopes_figure(rep, group, "envelopes_baselines.png", title), "baselines")
    rep.fig(_rates_figure(rep, group, "rates_baselines.png", title), "baseline rates")


def bound_check(rep: Writer):
    rep.w("## Theorem-envelope check: `|y(t)| <= kappa |y(0)| exp(-c t)` with the theorem's own `kappa` and `c`", "",
          *measurement_rules(rep.folders, "envelope"), "",
          "The largest `c` for which the bound holds over a finite horizon (`certified_rate`, kept in every table) is "
          "about `log(kappa |y(0)| / |y(t1)|) / t1`: positive for any run that ends below its start, so it decides "
          "nothing and no rule reads it.", "")
    rows = []
    for f in rep.folders:
        if f.experiment not in ("rates", "baseline"):
            continue
        s = batch_stats(f.df)
        rows.append([f.label, f.controller, s["n"], fmt(s["kappa"]), fmt(s["rate_theorem"]), pct_ci(s, "violated"),
                     fmt(s["reveal"]), fmt(float(np.nanmax(f.df["t_end"]))), fmt(s["rate_y"]), fmt(s["rate_ratio"])])
    rep.w(md_table(["batch", "controller", "runs", "median kappa", "theorem's rate c", "envelope violated",
                    "median reveal time (s)", "t1 (s)", "median decay rate of |y|", "measured / theorem's rate"],
                   rows), "")


PAPER_FLAWS = (
    "- (boundYdfS) bounds `sum_i Y_i^T Omega_i`, a constant frozen at the recording instants, by the current "
    "`|r(t)|`, which tends to zero: the estimate settles at `theta* = A^-1 b`, not at `theta` (measured above).",
    "- (th01)'s rate: `V <= lambda2 |y|^2` and `V' <= -gamma |y|^2` give `V(t) <= V(0) exp(-gamma t / lambda2)`, "
    "so `|y|` decays at `gamma / (2 lambda2)`, half the printed `gamma / lambda2` (the report tests the halved rate).",
    "- Theorem 3's `V_2` holds `P^-1(t)`, which grows without bound (`P' = -P Y_df^T Y_df P`): `V_2` is not "
    "decrescent, so the *uniform* asymptotic stability claimed does not follow from the argument given.",
    "- The appendix bounds a convolution pointwise, `|g1 * g2| <= |g1| |g2|`, and uses `|e'| <= |r|` and "
    "`|e| <= |r| / alpha` pointwise; these hold for norms over time, not at each instant. Measured along the runs, "
    "the lemma `|Omega| <= rho1 |r|` fails even with the appendix's own constants (`lemma_margin_appendix` above 1).",
    "- `rho1_bar` is the supremum of `rho1(|x(t_i)|)` over the recording instants, which lie in the future of the "
    "design: the gains that (kn02) and (gradGains) ask for depend on the states they are meant to control.",
)


def paper_flaws(rep: Writer):
    rep.w("## Where the paper's argument breaks", "", *PAPER_FLAWS, "")


def summary(rep: Writer):
    rows = [[t, v.verdict, v.reason] for t, v in rep.verdicts]
    block = ["## Summary of verdicts", "", md_table(["claim", "verdict", "reason"], rows), ""]
    rep.lines[rep.summary_at:rep.summary_at] = block
