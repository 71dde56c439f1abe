"""The report's analysis: batch statistics, grouped tables and verdict inputs, as numbers.

Everything here reads prepared ``Folder`` tables (``clx.report._inputs``) and returns numbers or
DataFrames; formatting them is ``clx.report._report``'s, drawing them ``clx.report._plots``'.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pandas as pd

from . import _verdicts as V
from . import _verdicts_region as VR
from ._inputs import Folder, indexed_columns
from ..stats._confidence import quantile_intervals

RADIUS_EDGES = (0.0, 0.25, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0, np.inf)
MIN_BIN = 5  # radius bins with fewer runs are left out of tables
PAPER_LAWS = ("fsfb", "ofb_gradient", "ofb_composite")
RATE_COLUMNS = ("decay_rate_e", "decay_rate_theta", "decay_rate_y", "rate_theorem")
RATE_QUANTILES = (0.05, 0.5, 0.95)


def percentile(series, p) -> float:
    """``p``-th percentile of the finite values (NaN if none)."""
    v = np.asarray(series, float)
    v = v[np.isfinite(v)]
    return float(np.percentile(v, p)) if v.size else math.nan


def ok_rows(df: pd.DataFrame) -> pd.DataFrame:
    return df[df["status"] == "ok"]


def radius_bins(e0) -> pd.Series:
    """Upper edge of the ``RADIUS_EDGES`` bin of each ``|e(0)|``."""
    edges = np.asarray(RADIUS_EDGES)
    idx = np.clip(np.searchsorted(edges, np.asarray(e0, float), side="right") - 1, 0, len(edges) - 2)
    return pd.Series(edges[1:][idx], index=getattr(e0, "index", None))


def fraction_intervals(df: pd.DataFrame) -> dict[str, dict]:
    """The batch's fractions, each ``clx.report._verdicts.interval`` (``{k, n, fraction, ci_lo, ci_hi}``)."""
    st = df.get("stalled")
    ok = df["status"] == "ok"
    violated = pd.Series(np.isfinite(V._column(df, "envelope_violated_at")), index=df.index)
    masks = dict(ok=ok, diverged=df["status"] == "diverged", max_steps=df["status"] == "max_steps",
                 converged=V.converged_mask(df), floor=V.floor_mask(df, st if st is not None else None),
                 violated=violated)
    return {key: V.interval(mask) for key, mask in masks.items()}


def batch_stats(df: pd.DataFrame) -> dict:
    """Medians and fractions of a batch; ``ci``: the fractions' 95 % intervals (``fraction_intervals``)."""
    n = len(df)
    ok = ok_rows(df)
    st = df.get("stalled")
    cis = fraction_intervals(df)
    return dict(
        n=n,
        ci=cis,
        **{key: ci["fraction"] for key, ci in cis.items()},
        rate_e=percentile(V._column(ok, "decay_rate_e"), 50),
        rate_theta=percentile(V._column(ok, "decay_rate_theta"), 50),
        rate_y=percentile(V._column(ok, "decay_rate_y"), 50),
        rate_theorem=percentile(V._column(df, "rate_theorem"), 50),
        rate_ratio=percentile(V._column(ok, "decay_rate_y") / V._column(ok, "rate_theorem"), 50),
        reveal=percentile(V._column(df, "envelope_reveal_time"), 50),
        lemma_own=percentile(V._column(ok, "lemma_margin_own"), 100),
        lemma_appendix=percentile(V._column(ok, "lemma_margin_appendix"), 100),
        omega_ratio=percentile(V._column(ok, "omega_ratio_max"), 50),
        e_final=percentile(ok["e_final"], 50),
        theta_rel=percentile(ok["theta_rel"], 50),
        theta_rel_p5=percentile(ok["theta_rel"], 5),
        theta_rel_p95=percentile(ok["theta_rel"], 95),
        floor_pred=percentile(ok["floor_pred_rel"], 50) if "floor_pred_rel" in df else math.nan,
        kappa=percentile(df["kappa"], 50),
        lambda_min=percentile(df["lambda_min_stack"], 50),
        stalled=float(np.nanmean(st)) if st is not None and np.isfinite(st).any() else math.nan,
    )


def rate_quantiles(df: pd.DataFrame, columns=RATE_COLUMNS) -> dict[str, pd.DataFrame]:
    """Per rate column of the ok runs: the 5 %, 50 %, 95 % quantiles with their distribution-free
    order-statistic intervals at ``clx.report._verdicts.CONFIDENCE`` (``clx.stats.quantile_intervals``)."""
    ok = ok_rows(df)
    return {c: quantile_intervals(ok[c].to_numpy(float), RATE_QUANTILES, V.CONFIDENCE) for c in columns if c in ok}


# ---- theorems -----------------------------------------------------------------------------------


@dataclasses.dataclass
class ConditionCheck:
    """The recorded gain conditions of a folder: ``satisfied`` over all grid points (``None``: not
    one of the paper's laws), and the facts of the grid point shown (the first failing one)."""

    satisfied: bool | None
    shown: dict | None
    n_grid: int
    n_satisfied: int


def condition_check(folder: Folder) -> ConditionCheck:
    with_conditions = [f for f in folder.facts if f.get("conditions")]
    if not with_conditions:
        return ConditionCheck(None, None, len(folder.facts), 0)
    flags = [bool(f["conditions_satisfied"]) for f in with_conditions]
    shown = next((f for f, ok in zip(with_conditions, flags) if not ok), with_conditions[0])
    return ConditionCheck(all(flags), shown, len(with_conditions), sum(flags))


@dataclasses.dataclass
class TheoremBatch:
    folder: Folder
    conditions: ConditionCheck
    in_hypotheses: bool | None
    stats: dict
    verdict: V.Verdict


def lemma_verified(df: pd.DataFrame) -> bool | None:
    """Whether the bounding function the batch's gains use held along every ok run
    (``lemma_margin_own <= 1``): None when the folder has no such measurement (a law without the
    lemma, or a folder that predates it)."""
    margins = V._column(ok_rows(df), "lemma_margin_own")
    if not np.isfinite(margins).any():
        return None
    return bool(np.all(margins[np.isfinite(margins)] <= 1.0))


def theorem_batch(folder: Folder, kind: str) -> TheoremBatch:
    """A rates folder's evidence for its theorem (``kind``: ``exponential`` or ``asymptotic``).
    Inside the verified hypotheses: the gain conditions hold (run facts) and the bounding function
    they rest on held along the runs (``lemma_verified``); None: the conditions hold, the lemma
    was not measured."""
    check = condition_check(folder)
    inh = folder.meta.get("in_hypotheses")
    conditions = bool(check.satisfied) if inh is None else bool(inh)
    verified = lemma_verified(folder.df)
    inh = False if not conditions or verified is False else (True if verified else None)
    fn = V.exponential_verdict if kind == "exponential" else V.asymptotic_verdict
    verdict = fn(folder.df, folder.df["stalled"], claim=folder.label, in_hypotheses=inh)
    return TheoremBatch(folder, check, inh, batch_stats(folder.df), verdict)


# ---- stack and floor ---------------------------------------------------------------------------


def is_fixed_thm1_default(f: Folder) -> bool:
    """The Theorem-1 default batch with the paper's fixed stack (the reference for baselines)."""
    return (f.experiment in ("rates", "baseline") and f.controller == "fsfb" and not f.refreshed
            and f.claim == "thm1" and not f.meta.get("in_hypotheses"))


def placements(stack_folders: list[Folder], thm1_rates: list[Folder]) -> list[Folder]:
    """The stack-placement folders, led by the Theorem-1 default batch (the default placement)."""
    placement = [f for f in stack_folders if f.meta.get("variable") == "placement"]
    default = [f for f in thm1_rates if not f.meta.get("in_hypotheses") and not f.refreshed]
    if placement and default:
        t = default[0].stack_times
        d = dataclasses.replace(default[0], meta={**default[0].meta, "variable": "placement",
                                                  "label": f"default ({t[0]:g}-{t[-1]:g} s, {default[0].label})"})
        placement = [d] + placement
    return placement


def stack_groups(placement: list[Folder]) -> list[dict]:
    """``clx.report._verdicts.stack_verdict``'s input."""
    return [dict(label=f.label, df=f.df, lambda_min=percentile(f.df["lambda_min_stack"], 50), stalled=f.df["stalled"])
            for f in placement]


def k_theta_column(f: Folder) -> str | None:
    return next((c for c in f.grid_columns() if c.endswith("k_theta")), None)


def by_grid_value(df: pd.DataFrame, col: str) -> list[tuple[float, dict]]:
    return [(val, batch_stats(g)) for val, g in df.groupby(col)]


def reference_k_theta_rows(f: Folder) -> tuple[pd.DataFrame, str]:
    """The ok runs of a folder, at one ``k_theta`` when it is swept (1.0 if present, else the median)."""
    df = ok_rows(f.df)
    col = k_theta_column(f)
    if col is None:
        return df, "all runs"
    ref = 1.0 if (df[col] == 1.0).any() else float(np.median(df[col]))
    return df[df[col] == ref], f"k_theta = {ref:g}"


@dataclasses.dataclass
class RadiusFloor:
    which: str
    rows: list[dict]  # radius, n, median, p95, predicted
    slope: float  # log-log slope of theta_rel against e0
    df: pd.DataFrame


def floor_by_radius(f: Folder) -> RadiusFloor:
    df, which = reference_k_theta_rows(f)
    rows = []
    for r, g in df.groupby(radius_bins(df["e0"])):
        if len(g) < MIN_BIN:
            continue
        rows.append(dict(radius=r, n=len(g), median=percentile(g["theta_rel"], 50),
                         p95=percentile(g["theta_rel"], 95),
                         predicted=percentile(g.get("floor_pred_rel", pd.Series(dtype=float)), 50)))
    pos = df[(df["theta_rel"] > 0) & (df["e0"] > 0)]
    slope = np.polyfit(np.log(pos["e0"]), np.log(pos["theta_rel"]), 1)[0] if len(pos) >= 5 else math.nan
    return RadiusFloor(which, rows, float(slope), df)


def floor_by_theta_hat0(f: Folder) -> list[dict]:
    key = "grid_point" if "grid_point" in f.df.columns else None
    rows = []
    for gp, g in (f.df.groupby(key) if key else [(0, f.df)]):
        rows.append(dict(grid_point=gp, initial=percentile(g["theta_tilde0"] / g["theta_norm"], 50),
                         stats=batch_stats(g)))
    return rows


def mechanism_ratio(folders: list[Folder]) -> pd.Series | None:
    """Measured ``|theta_tilde(t1)|`` over the floor predicted from the recorded stack, ok runs
    of the paper's three laws."""
    parts = [ok_rows(f.df) for f in folders if f.controller in PAPER_LAWS and "floor_pred_rel" in f.df]
    if not parts:
        return None
    good = pd.concat(parts, ignore_index=True)
    good = good[np.isfinite(good["floor_pred_rel"]) & (good["floor_pred_rel"] > 0)]
    return good["theta_rel"] / good["floor_pred_rel"]


# ---- semi-global --------------------------------------------------------------------------------


def semiglobal_table(f: Folder) -> tuple[str | None, pd.DataFrame]:
    """Per (``|e(0)|`` bin, swept gain) cell with at least ``MIN_BIN`` runs: the fraction meeting
    ``clx.report._verdicts_region.semiglobal_success_mask`` and medians; returns the swept column and the table."""
    gcols = f.grid_columns()
    gcol = gcols[0] if gcols else None
    df = f.df.assign(radius=radius_bins(f.df["e0"]).to_numpy(), succ=VR.semiglobal_success_mask(f.df).to_numpy())
    df["gain"] = df[gcol] if gcol else 0.0
    t = df.groupby(["radius", "gain"]).agg(success=("succ", "mean"), n=("succ", "size"), k=("succ", "sum"),
                                           rate_e=("rate_e", "median"),
                                           e_final=("e_final", "median"),
                                           theta_rel=("theta_rel", "median"),
                                           diverged=("status", lambda s: (s == "diverged").mean()),
                                           n_diverged=("status", lambda s: int((s == "diverged").sum()))).reset_index()
    return gcol, t[t["n"] >= MIN_BIN]


def semiglobal_runs(f: Folder) -> pd.DataFrame:
    """Per run: ``e0``, the swept ``gain`` and the semi-global ``success`` (the input of the
    certified radius and the region-of-attraction map)."""
    gcols = f.grid_columns()
    return pd.DataFrame(dict(e0=f.df["e0"].to_numpy(float), theta_tilde0=f.df["theta_tilde0"].to_numpy(float),
                             gain=(f.df[gcols[0]] if gcols else pd.Series(0.0, index=f.df.index)).to_numpy(float),
                             success=VR.semiglobal_success_mask(f.df).to_numpy(bool)))


def radius_edges(e0) -> np.ndarray:
    """``RADIUS_EDGES`` cut at the largest tested ``|e(0)|`` (finite shells for the certified radius)."""
    top = float(np.nanmax(e0))
    edges = [e for e in RADIUS_EDGES if e < top] + [top]
    return np.asarray(edges if len(edges) >= 2 else [0.0, top if top > 0 else 1.0], float)


# ---- baselines ----------------------------------------------------------------------------------


def same_batch(group: list[Folder]) -> str:
    """Whether the folders ran the same random batch (identical ``q0_*`` and ``theta_*`` columns)."""
    if len(group) < 2:
        return "n/a"
    cols = indexed_columns(group[0].df, "q0") + indexed_columns(group[0].df, "theta")
    a = group[0].df.set_index("sample")[cols]
    for f in group[1:]:
        b = f.df.set_index("sample")
        if len(b) != len(a) or not set(cols) <= set(b.columns):
            return f"no (`{f.label}` has another size or columns)"
        if not np.array_equal(a.to_numpy(float), b[cols].to_numpy(float)):
            return f"no (`{f.label}` differs)"
    return "yes (q0_* and theta_* columns identical)"
