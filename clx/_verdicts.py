"""Verdict criteria for the paper's claims, fixed in code before any result is looked at.

Every function takes a per-sample table (one row per run, the columns of ``summary.parquet``
plus ``theta_norm``, ``e0``, ``theta_tilde0`` added by the report) and returns a ``Verdict``
whose ``criterion`` text is printed in the report *before* the evidence. The thresholds below
are the whole of the decision rule; they are not tuned to any data.

Vocabulary (all fractions are over *all* runs of the batch unless "of ok runs" is said):

- *converged*: ``theta_tilde_final <= ZERO_TOL * |theta|`` (the estimate reached the true value
  within the horizon).
- *floor*: ``theta_tilde_final > FLOOR_TOL * |theta|`` while the parameter error has *stalled*:
  ``|theta_tilde(t1)| > STALL_RATIO |theta_tilde(t1/2)|`` (less than a 20 % decrease over the
  second half of the run), judged per run from its saved trajectory, or, for runs whose
  trajectory is not saved, from the batch's median band. A large final error that is still
  decreasing is "not converged yet", which is never evidence of failure.
- *certified*: ``certified_rate > 0``, i.e. ``|y(t)| <= kappa |y(0)| exp(-c t)`` holds over the
  whole run for some ``c > 0`` with the theorem's own ``kappa``.

Every rule is stated on the exact two-sided ``CONFIDENCE`` (95 %) Clopper-Pearson interval
``[lo, hi]`` of the fraction it reads (``clx.stats.binomial_ci`` of ``k`` runs out of ``n``), in the
direction that makes a verdict only as strong as its evidence (with few runs the answer is
*inconclusive*):

- a fraction *clears* a threshold when ``lo >= threshold`` (shown to be at least it);
- a fraction is *below* a threshold when ``hi < threshold`` (shown to be under it).

The rules (``*_CRITERION`` below are the texts the report prints):

- Theorems 1/2 (exponential) and 3 (asymptotic): **holds** if the meeting fraction clears
  ``HOLD_FRACTION`` (0.95); **fails** if the floor fraction clears ``FAIL_FRACTION`` (0.05), or the
  diverged fraction does (gains inside the theorem's conditions), or (Theorems 1/2) the fraction
  violating the bound for every ``c > 0`` does; otherwise **inconclusive**.
- The stack: **holds** if every placement has ``lambda_min > 0`` and its converged fraction clears
  ``HOLD_FRACTION``; **fails** if some placement with ``lambda_min > 0`` has a floor fraction that
  clears ``FAIL_FRACTION``, or none has ``lambda_min > 0``; otherwise **inconclusive**.
- Semi-global: a radius bin is *covered* when some gain's success fraction there clears
  ``HOLD_FRACTION``, *hopeless* when every gain's is below it; a larger gain *breaks* a run when
  the smaller gain clears ``HOLD_FRACTION`` and the larger's upper bound is below the smaller's
  lower bound minus ``FAIL_FRACTION``; the largest gains *do worse* when their upper bound is below
  the best gain's lower bound minus ``FAIL_FRACTION``. **holds** if every bin is covered and no
  gain breaks a run; **fails** if some bin is hopeless and its largest gains do worse; otherwise
  **inconclusive**. The verdict also reports, per gain, the largest ``|e(0)|`` radius certified
  at 95 % (``clx.stats.certified_radius``, rule ``RADIUS_RULE``: every shell below it clears
  ``HOLD_FRACTION`` on its own).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pandas as pd

from ._stats import binomial_ci, certified_radius, fraction_ci, roa_grid

HOLD_FRACTION = 0.95
FAIL_FRACTION = 0.05
ZERO_TOL = 1e-3  # converged: |theta_tilde(t1)| <= ZERO_TOL |theta|
FLOOR_TOL = 1e-2  # floor: |theta_tilde(t1)| > FLOOR_TOL |theta| and stalled
STALL_RATIO = 0.8  # stalled: median |theta_tilde|(t1) > STALL_RATIO * median |theta_tilde|(t1/2)
ASYMPTOTIC_REDUCTION = 1e-2  # Theorem 3: final error <= 1e-2 of the initial error
E_ABS_TOL = 1e-4  # rad: tracking error counted as zero below this, whatever |e(0)|
LAMBDA_MIN_POSITIVE = 1e-10  # lambda_min(sum Y_i^T Y_i) counted as positive above this

CONFIDENCE = 0.95  # two-sided level of every interval a verdict rests on
RADIUS_RULE = "bins"  # clx.stats.certified_radius: every |e(0)| shell must clear on its own

HOLDS, FAILS, INCONCLUSIVE = "holds", "fails", "inconclusive"
CONFIDENCE_TEXT = f"{100 * CONFIDENCE:g} %"
CI_TEXT = f"{CONFIDENCE_TEXT} CI"


def interval(mask) -> dict:
    """``{k, n, fraction, ci_lo, ci_hi}`` of a per-run boolean column at ``CONFIDENCE``."""
    return fraction_ci(np.asarray(mask), CONFIDENCE)


def clears(ci: dict, threshold: float) -> bool:
    """The fraction is shown to be at least ``threshold``: its lower bound is ``>= threshold``."""
    return bool(ci["n"] > 0 and ci["ci_lo"] >= threshold)


def below(ci: dict, threshold: float) -> bool:
    """The fraction is shown to be under ``threshold``: its upper bound is ``< threshold``."""
    return bool(ci["n"] > 0 and ci["ci_hi"] < threshold)


def evidence(ci: dict, what: str) -> str:
    """``"256/256 runs on a floor, 95 % CI [0.986, 1.000]"``."""
    return f"{ci['k']}/{ci['n']} runs {what}, {CI_TEXT} [{ci['ci_lo']:.3f}, {ci['ci_hi']:.3f}]"


@dataclasses.dataclass
class Verdict:
    claim: str
    verdict: str
    reason: str
    criterion: str
    numbers: dict = dataclasses.field(default_factory=dict)

    def line(self) -> str:
        return f"Verdict: {self.verdict} ({self.reason})"


def _status(df: pd.DataFrame) -> pd.Series:
    return df["status"].astype(str)


def converged_mask(df: pd.DataFrame) -> pd.Series:
    ok = _status(df) == "ok"
    return ok & (df["theta_tilde_final"] <= ZERO_TOL * df["theta_norm"])


def floor_mask(df: pd.DataFrame, stalled) -> pd.Series:
    """Runs ending above the floor tolerance whose parameter error has stalled. ``stalled``: a
    bool (the batch's median band), ``None`` (unknown: no floor can be confirmed), or a per-run
    boolean Series aligned with ``df`` (NaN entries: unknown)."""
    ok = _status(df) == "ok"
    high = ok & (df["theta_tilde_final"] > FLOOR_TOL * df["theta_norm"])
    if isinstance(stalled, pd.Series):
        st = stalled.reindex(df.index)
        return high & (st.to_numpy(float) == 1.0)
    return high & bool(stalled)


def stalled_per_run(theta_half, theta_end) -> np.ndarray:
    """Per-run stall test ``|theta_tilde(t1)| > STALL_RATIO |theta_tilde(t1/2)|`` (NaN if unknown)."""
    half, end = np.asarray(theta_half, float), np.asarray(theta_end, float)
    out = np.where(end > STALL_RATIO * half, 1.0, 0.0)
    return np.where(np.isfinite(half) & np.isfinite(end) & (half > 0), out, np.nan)


def _stall_summary(stalled):
    if isinstance(stalled, pd.Series):
        known = stalled.dropna()
        return float(known.mean()) if len(known) else None
    return stalled


def semiglobal_success_mask(df: pd.DataFrame) -> pd.Series:
    """The semi-global claim's per-run success (``SEMIGLOBAL_CRITERION``): ok, tracking error
    reduced to ``max(1e-2 |e(0)|, 1e-4)`` with a decreasing trend (``rate_e > 0``). Not the
    ``success`` column of ``summary.parquet``, which is the config's absolute thresholds."""
    ok = _status(df) == "ok"
    e_tol = np.maximum(ASYMPTOTIC_REDUCTION * df["e0"], E_ABS_TOL)
    return ok & (df["e_final"] <= e_tol) & (df["rate_e"] > 0)


def stalled_from_median(ts, median) -> bool | None:
    """Whether the median parameter error stalled over the second half: ``m(t1) > STALL_RATIO
    m(t1/2)``. ``None`` when it cannot be told (no series, non-finite values)."""
    if ts is None or median is None:
        return None
    ts, median = np.asarray(ts, float), np.asarray(median, float)
    if ts.size < 3:
        return None
    half = median[np.argmin(np.abs(ts - ts[-1] / 2))]
    end = median[-1]
    if not (np.isfinite(half) and np.isfinite(end)) or half <= 0:
        return None
    return bool(end > STALL_RATIO * half)


_BOUNDS = (
    f"Every fraction is read through its exact two-sided {CONFIDENCE_TEXT} Clopper-Pearson interval "
    f"[lo, hi]: a fraction *clears* x when lo >= x, and is *below* x when hi < x."
)
_FLOOR_TEXT = (
    f"`|theta_tilde(t1)| > {FLOOR_TOL:g} |theta|` and stalled: `|theta_tilde(t1)| > {STALL_RATIO:g} "
    f"|theta_tilde(t1/2)|`, per run where its trajectory is saved, else for the batch median"
)

EXPONENTIAL_CRITERION = (
    f"Decided before the runs. {_BOUNDS} Let *meets* = status ok, `rate_e > 0`, `rate_theta > 0`, "
    f"`|theta_tilde(t1)| <= {ZERO_TOL:g} |theta|` and `certified_rate > 0` (the bound with the "
    f"theorem's own kappa holds for some c > 0). **holds** if the fraction of all runs that meet it "
    f"clears {HOLD_FRACTION:g} (its {CONFIDENCE_TEXT} lower bound is >= {HOLD_FRACTION:g}). **fails** if "
    f"the fraction of runs that diverge clears {FAIL_FRACTION:g} in a batch whose gains satisfy the "
    f"theorem's gain conditions (divergence with other gains only makes it inconclusive), or the "
    f"fraction that violate the bound for every c > 0 (`certified_rate <= 0`) clears {FAIL_FRACTION:g}, "
    f"or the fraction on a floor ({_FLOOR_TEXT}) clears {FAIL_FRACTION:g}. Otherwise **inconclusive** "
    f"(too few runs to clear a bound, too many runs hit the step limit, or errors still decreasing at t1)."
)

ASYMPTOTIC_CRITERION = (
    f"Decided before the runs. {_BOUNDS} Theorem 3 claims asymptotic (not exponential) convergence, so "
    f"rates are not required. Let *meets* = status ok, `|e(t1)| <= max({ASYMPTOTIC_REDUCTION:g} "
    f"|e(0)|, {E_ABS_TOL:g})`, `|theta_tilde(t1)| <= {ASYMPTOTIC_REDUCTION:g} |theta_tilde(0)|` and "
    f"a decreasing trend (`rate_e > 0`, `rate_theta > 0`). **holds** if the meeting fraction clears "
    f"{HOLD_FRACTION:g}. **fails** if the diverged fraction clears {FAIL_FRACTION:g} in a batch whose "
    f"gains satisfy the theorem's conditions, or the fraction on a floor ({_FLOOR_TEXT}) clears "
    f"{FAIL_FRACTION:g}. Otherwise **inconclusive**."
)


def _base_numbers(df: pd.DataFrame) -> dict:
    """The batch's fractions (``numbers[key]``) and their intervals (``numbers["ci"][key]``:
    ``{k, n, fraction, ci_lo, ci_hi}``)."""
    st = _status(df)
    n = len(df)
    ok = st == "ok"
    rel = df["theta_tilde_final"] / df["theta_norm"]
    masks = dict(
        ok=ok,
        diverged=st == "diverged",
        max_steps=st == "max_steps",
        rate_e_pos=ok & (df["rate_e"] > 0),
        rate_theta_pos=ok & (df["rate_theta"] > 0),
        converged=converged_mask(df),
        certified=ok & (df["certified_rate"] > 0),
        bound_violated=ok & (df["certified_rate"] <= 0),
    )
    nums = dict(n=n, ci={})
    for key, mask in masks.items():
        _put(nums, key, mask)
    nums.update(
        theta_rel_median=float(np.nanmedian(rel[ok])) if ok.any() else math.nan,
        theta_rel_p95=float(np.nanpercentile(rel[ok], 95)) if ok.any() else math.nan,
    )
    return nums


def _put(nums: dict, key: str, mask) -> dict:
    ci = interval(mask)
    nums[key] = ci["fraction"]
    nums["ci"][key] = ci
    return ci


def _convergence_verdict(df, stalled, claim, in_hypotheses, meets, criterion, bound_rule: bool) -> Verdict:
    """The shared rule of Theorems 1-3 (``EXPONENTIAL_CRITERION`` / ``ASYMPTOTIC_CRITERION``)."""
    nums = _base_numbers(df)
    ci_meets = _put(nums, "meets", meets)
    ci_floor = _put(nums, "floor", floor_mask(df, stalled))
    nums["stalled"] = _stall_summary(stalled)
    if nums["n"] == 0:
        return Verdict(claim, INCONCLUSIVE, "no runs", criterion, nums)
    ci = nums["ci"]
    fails = []
    if in_hypotheses and clears(ci["diverged"], FAIL_FRACTION):
        fails.append(evidence(ci["diverged"], "diverged"))
    if bound_rule and clears(ci["bound_violated"], FAIL_FRACTION):
        fails.append(evidence(ci["bound_violated"], "violate the bound with the theorem's kappa for every c > 0"))
    if clears(ci_floor, FAIL_FRACTION):
        fails.append(evidence(ci_floor, "on a parameter-error floor") + f" (median |theta_tilde|/|theta| "
                     f"{nums['theta_rel_median']:.3g}, stalled over the second half)")
    if fails:
        return Verdict(claim, FAILS, "; ".join(fails) + f": lower bound >= {FAIL_FRACTION:g}", criterion, nums)
    if clears(ci_meets, HOLD_FRACTION):
        return Verdict(claim, HOLDS, evidence(ci_meets, "meet every condition") + f": lower bound >= {HOLD_FRACTION:g}",
                       criterion, nums)
    why = evidence(ci_meets, "meet every condition") + f": lower bound < {HOLD_FRACTION:g}"
    if ci_floor["k"]:
        why += f"; {evidence(ci_floor, 'on a floor')}: lower bound < {FAIL_FRACTION:g}"
    if clears(ci["diverged"], FAIL_FRACTION) and not in_hypotheses:
        why += f"; {evidence(ci['diverged'], 'diverged')}, but these gains do not satisfy the theorem's conditions"
    if bound_rule and nums["max_steps"] > 0:
        why += f"; {evidence(ci['max_steps'], 'hit the step limit')}"
    st = _stall_summary(stalled)
    if st is False or (isinstance(st, float) and st < FAIL_FRACTION):
        why += "; parameter errors still decreasing at t1 (no floor), horizon too short to tell"
    elif st is None and bound_rule:
        why += "; stall of the parameter error could not be assessed"
    return Verdict(claim, INCONCLUSIVE, why, criterion, nums)


def exponential_verdict(df: pd.DataFrame, stalled, claim: str = "exponential", in_hypotheses: bool = True) -> Verdict:
    """Theorems 1 and 2: exponential convergence of ``y`` (or ``v``) with the bound (th01)/(th02).
    ``in_hypotheses``: whether the batch's gains satisfy the theorem's gain conditions; only then
    does divergence count against the claim (outside them it makes the verdict inconclusive)."""
    meets = converged_mask(df) & (df["rate_e"] > 0) & (df["rate_theta"] > 0) & (df["certified_rate"] > 0)
    return _convergence_verdict(df, stalled, claim, in_hypotheses, meets, EXPONENTIAL_CRITERION, bound_rule=True)


def asymptotic_verdict(df: pd.DataFrame, stalled, claim: str = "asymptotic", in_hypotheses: bool = True) -> Verdict:
    """Theorem 3: uniform asymptotic convergence of ``e`` and ``theta_tilde`` to zero
    (``in_hypotheses`` as for ``exponential_verdict``)."""
    ok = _status(df) == "ok"
    e_tol = np.maximum(ASYMPTOTIC_REDUCTION * df["e0"], E_ABS_TOL)
    meets = (
        ok
        & (df["e_final"] <= e_tol)
        & (df["theta_tilde_final"] <= ASYMPTOTIC_REDUCTION * df["theta_tilde0"])
        & (df["rate_e"] > 0)
        & (df["rate_theta"] > 0)
    )
    return _convergence_verdict(df, stalled, claim, in_hypotheses, meets, ASYMPTOTIC_CRITERION, bound_rule=False)


STACK_CRITERION = (
    f"Decided before the runs. {_BOUNDS} The claim: instants chosen offline make "
    f"`lambda_min(sum Y_i^T Y_i) > 0`, which removes the need for initial excitation, i.e. the "
    f"estimate converges to the true parameters with no excitation condition on the actual "
    f"states. Evaluated per stack placement (early, late, spread instants) on the Theorem-1 law. "
    f"**holds** if every placement has `lambda_min > {LAMBDA_MIN_POSITIVE:g}` and, for each, the "
    f"fraction of runs that converge (`|theta_tilde(t1)| <= {ZERO_TOL:g} |theta|`) clears {HOLD_FRACTION:g}. "
    f"**fails** if some placement with `lambda_min > 0` has a fraction on a floor "
    f"(`|theta_tilde(t1)| > {FLOOR_TOL:g} |theta|` and stalled, "
    f"`|theta_tilde(t1)| > {STALL_RATIO:g} |theta_tilde(t1/2)|`) that clears {FAIL_FRACTION:g}, or no "
    f"placement reaches `lambda_min > 0`. Otherwise **inconclusive**."
)


def stack_verdict(groups: list[dict]) -> Verdict:
    """``groups``: one dict per stack placement with ``label``, ``df``, ``lambda_min`` (of the
    offline stack) and ``stalled``."""
    claim = "stack"
    if not groups:
        return Verdict(claim, INCONCLUSIVE, "no stack-placement results", STACK_CRITERION, {})
    rows = {}
    for g in groups:
        df = g["df"]
        conv, floor = interval(converged_mask(df)), interval(floor_mask(df, g["stalled"]))
        rows[g["label"]] = dict(lambda_min=float(g["lambda_min"]), converged=conv["fraction"], floor=floor["fraction"],
                                stalled=_stall_summary(g["stalled"]), ci=dict(converged=conv, floor=floor))
    nums = dict(placements=rows)
    positive = {k: v for k, v in rows.items() if v["lambda_min"] > LAMBDA_MIN_POSITIVE}
    if not positive:
        return Verdict(claim, FAILS, "no placement gives lambda_min > 0", STACK_CRITERION, nums)
    floors = {k: v for k, v in positive.items() if clears(v["ci"]["floor"], FAIL_FRACTION)}
    if floors:
        desc = "; ".join(f"{k}: {evidence(v['ci']['floor'], 'on a floor')}" for k, v in floors.items())
        return Verdict(claim, FAILS, f"lambda_min > 0 yet theta_tilde settles at a floor ({desc}: lower bound >= "
                                     f"{FAIL_FRACTION:g})", STACK_CRITERION, nums)
    desc = "; ".join(f"{k}: {evidence(v['ci']['converged'], 'converged')}" for k, v in rows.items())
    if len(positive) == len(rows) and all(clears(v["ci"]["converged"], HOLD_FRACTION) for v in rows.values()):
        return Verdict(claim, HOLDS, f"every placement has lambda_min > 0 and converges ({desc}: lower bounds >= "
                                     f"{HOLD_FRACTION:g})", STACK_CRITERION, nums)
    return Verdict(claim, INCONCLUSIVE, desc, STACK_CRITERION, nums)


SEMIGLOBAL_CRITERION = (
    f"Decided before the runs. {_BOUNDS} Semi-global: for every initial-error radius some gain works. "
    f"A run *succeeds* if ok, `|e(t1)| <= max({ASYMPTOTIC_REDUCTION:g} |e(0)|, {E_ABS_TOL:g})` and "
    f"`rate_e > 0`. Per radius bin: *covered* if some gain's success fraction clears {HOLD_FRACTION:g}; "
    f"*hopeless* if every gain's is below {HOLD_FRACTION:g}; a larger gain *breaks* a working run if "
    f"the next smaller gain clears {HOLD_FRACTION:g} and the larger's upper bound is below the smaller's "
    f"lower bound minus {FAIL_FRACTION:g}; the largest gain *does worse* if its upper bound is below the best "
    f"gain's lower bound minus {FAIL_FRACTION:g}. **holds** if every bin is covered and no gain breaks a "
    f"working run. **fails** if some bin is hopeless and its largest gain does worse (raising the gain, as "
    f"the remark prescribes, does not recover the run). Otherwise **inconclusive** (a finite grid cannot "
    f"refute the existence of a larger working gain). Reported with it, per gain: the largest `|e(0)|` "
    f"radius certified at {CONFIDENCE_TEXT}, the largest bin edge below which every bin's success fraction "
    f"clears {HOLD_FRACTION:g} (`clx.stats.certified_radius`, rule `{RADIUS_RULE}`)."
)


def semiglobal_cells(table: pd.DataFrame) -> pd.DataFrame:
    """``table`` (rows: radius bin, gain; ``success`` fraction, ``n`` and optionally ``k``) with
    ``k``, ``ci_lo``, ``ci_hi`` at ``CONFIDENCE``."""
    t = table.copy()
    if "k" not in t:
        t["k"] = np.round(t["success"] * t["n"]).astype(int)
    t["ci_lo"], t["ci_hi"] = binomial_ci(t["k"].to_numpy(int), t["n"].to_numpy(int), CONFIDENCE)
    return t


def radius_certificates(runs: pd.DataFrame, edges) -> dict:
    """Per gain, ``clx.stats.certified_radius`` of the semi-global success (``runs``: columns
    ``e0``, ``gain``, ``success``) over the ``|e(0)|`` shells ``edges``."""
    return {g: certified_radius(r["e0"].to_numpy(float), r["success"].to_numpy(bool), edges,
                                threshold=HOLD_FRACTION, confidence=CONFIDENCE, rule=RADIUS_RULE)
            for g, r in runs.groupby("gain")}


def roa_cells(x, y, success, bins=6) -> pd.DataFrame:
    """Region-of-attraction cells of two per-run inputs (``clx.stats.roa_grid``): a cell is
    certified when its success fraction clears ``HOLD_FRACTION`` at ``CONFIDENCE``."""
    return roa_grid(x, y, success, bins, bins, threshold=HOLD_FRACTION, confidence=CONFIDENCE)


def _cell(t: pd.DataFrame, r, g) -> dict:
    row = t[(t["radius"] == r) & (t["gain"] == g)].iloc[0]
    return dict(k=int(row["k"]), n=int(row["n"]), fraction=float(row["success"]), ci_lo=float(row["ci_lo"]),
                ci_hi=float(row["ci_hi"]))


def semiglobal_verdict(table: pd.DataFrame, claim: str = "semiglobal", runs: pd.DataFrame | None = None,
                       edges=None) -> Verdict:
    """``table``: rows (radius bin, gain) with columns ``radius``, ``gain``, ``success``, ``n``
    (and ``k``). ``runs`` (columns ``e0``, ``gain``, ``success`` per run) with ``edges`` adds the
    certified radius per gain (``numbers["certified_radius"]``) to the reason."""
    if table is None or len(table) == 0:
        return Verdict(claim, INCONCLUSIVE, "no semi-global grid results", SEMIGLOBAL_CRITERION, {})
    t = semiglobal_cells(table)
    gains = sorted(t["gain"].unique())
    uncovered, hopeless, breaks, worse_with_gain, best = [], [], [], [], {}
    for r in sorted(t["radius"].unique()):
        cells = [(g, _cell(t, r, g)) for g in gains if ((t["radius"] == r) & (t["gain"] == g)).any()]
        top = max(cells, key=lambda gc: gc[1]["ci_lo"])
        best[r] = top[1]
        if not clears(top[1], HOLD_FRACTION):
            uncovered.append(r)
        if all(below(c, HOLD_FRACTION) for _, c in cells):
            hopeless.append(r)
        for (_, a), (_, b) in zip(cells[:-1], cells[1:]):
            if clears(a, HOLD_FRACTION) and b["ci_hi"] < a["ci_lo"] - FAIL_FRACTION:
                breaks.append(r)
                break
        if len(cells) >= 2 and cells[-1][1]["ci_hi"] < top[1]["ci_lo"] - FAIL_FRACTION:
            worse_with_gain.append(r)
    nums = dict(best_success={r: c["fraction"] for r, c in best.items()}, best_ci=best, uncovered=uncovered,
                hopeless=hopeless, breaks=breaks, worse_with_gain=worse_with_gain)
    radius_text = ""
    if runs is not None and edges is not None and len(runs):
        certs = radius_certificates(runs, edges)
        nums["certified_radius"] = {g: c["radius"] for g, c in certs.items()}
        radius_text = (f"; largest |e(0)| radius certified at {CONFIDENCE_TEXT} per gain: "
                       + ", ".join(f"{g:g}: {c['radius']:.3g} rad" for g, c in certs.items()))

    def at(rs):
        return ", ".join(f"{r:.3g} ({best[r]['k']}/{best[r]['n']}, {CI_TEXT} [{best[r]['ci_lo']:.3f}, "
                         f"{best[r]['ci_hi']:.3f}] for the best gain)" for r in rs)

    hard = [r for r in hopeless if r in worse_with_gain]
    if hard:
        return Verdict(claim, FAILS, f"at radius {at(hard)} every gain is below {HOLD_FRACTION:g} and the largest gain "
                                     f"does worse{radius_text}", SEMIGLOBAL_CRITERION, nums)
    if not uncovered and not breaks:
        return Verdict(claim, HOLDS, f"every radius has a gain whose success clears {HOLD_FRACTION:g} (weakest: "
                                     f"{at([min(best, key=lambda r: best[r]['ci_lo'])])}); more gain never breaks it"
                                     f"{radius_text}", SEMIGLOBAL_CRITERION, nums)
    why = []
    if uncovered:
        why.append(f"no gain in the grid clears {HOLD_FRACTION:g} at radius {at(uncovered)}")
    if breaks:
        why.append(f"raising the gain breaks a working run at radius {', '.join(f'{r:.3g}' for r in breaks)}")
    return Verdict(claim, INCONCLUSIVE, "; ".join(why) + radius_text, SEMIGLOBAL_CRITERION, nums)


COMBINE_RULE = (
    "A claim tested on several batches (the theorem's default configuration and, where it can be "
    "simulated, a batch whose gains satisfy the theorem's conditions): **fails** if any batch fails, "
    "**holds** if every batch holds, otherwise **inconclusive**."
)


def combine(claim: str, verdicts: list[Verdict]) -> Verdict:
    """Overall verdict of a claim from the verdicts of its batches (``COMBINE_RULE``)."""
    if not verdicts:
        return Verdict(claim, INCONCLUSIVE, "no results for this claim", COMBINE_RULE, {})
    if len(verdicts) == 1:
        v = verdicts[0]
        return Verdict(claim, v.verdict, v.reason, v.criterion, v.numbers)
    failing = [v for v in verdicts if v.verdict == FAILS]
    if failing:
        return Verdict(claim, FAILS, "; ".join(f"[{v.claim}] {v.reason}" for v in failing), COMBINE_RULE, {})
    if all(v.verdict == HOLDS for v in verdicts):
        return Verdict(claim, HOLDS, "every batch holds", COMBINE_RULE, {})
    return Verdict(
        claim, INCONCLUSIVE, "; ".join(f"[{v.claim}] {v.verdict}: {v.reason}" for v in verdicts if v.verdict != HOLDS),
        COMBINE_RULE, {},
    )


# ---- SPEC section 7: the corrected claims (new rules, on 95 % confidence bounds) ---------------
#
# Written before any run of the corrected-claim columns. Each rule counts the runs that *meet* a
# per-run condition (k of n, every run of the batch in n) and decides on the exact two-sided 95 %
# Clopper-Pearson interval of the meeting fraction (``clx.stats.binomial_ci``):
# **holds** if its lower bound >= HOLD_FRACTION (we are 95 % sure that at least 95 % of such runs
# meet it), **fails** if its upper bound < HOLD_FRACTION (95 % sure that more than 5 % do not),
# otherwise **inconclusive** (too few runs to tell: 8 of 8 runs gives a lower bound of 0.63; 59 of
# 59 is the smallest batch that can hold).

CI_CONFIDENCE = 0.95

BOUNDS_RULE = (
    f"Decision on the exact two-sided {CI_CONFIDENCE:.0%} Clopper-Pearson interval [lo, hi] of the fraction of runs "
    f"that meet the condition (k of n, all runs of the batch): **holds** if lo >= {HOLD_FRACTION:.0%}, **fails** if "
    f"hi < {HOLD_FRACTION:.0%}, otherwise **inconclusive** (59 of 59 is the smallest batch that can hold)."
)

THETA_STAR_CRITERION = (
    "Decided before the runs (SPEC section 7, claim 1: exponential convergence to the CL fixed point "
    "`theta* = A^-1 b` of the active stack window, once the stack is complete at `t_c`). Phase 1 measured that "
    "`|theta_hat - theta*|` falls to about 1e-5 within a second of `t_c` and then plateaus at the solver's "
    "tolerance, so a rate fitted over all of `[t_c, t1]` measures the plateau, not the convergence. The claim "
    "is therefore tested as: a run *meets* it when status ok, `|theta_hat - theta*|` reaches "
    "`theta_star_tol = 100 (rtol |theta| + atol)` at some saved `t >= t_c` (`t_reach_star` finite), is still "
    "within it at `t1` (`theta_star_error_final <= theta_star_tol`), and the theorem's bound with its own "
    "kappa, restarted at `t_c`, holds for the error vector about theta* over all of `[t_c, t1]` for some "
    "`c > 0` (`certified_rate_star > 0`; `y` with `theta_tilde` replaced by `theta* - theta_hat`). The mean "
    "rate until the tolerance is reached (`rate_reach_star`) is reported as evidence, not thresholded. "
    + BOUNDS_RULE
)

ULTIMATE_BOUND_CRITERION = (
    "Decided before the runs (SPEC section 7, claim 2): a run *meets* it when status ok, `A = sum Y_i^T Y_i` of "
    "the active window is non-singular (the bound is finite) and `|theta - theta*| <= ||A^-1|| sum_i |Y_i| "
    "|Omega_i|` (2-norms, `Omega_i = U_i - Y_i theta` at the recording instants), with 1e-9 relative slack for "
    "rounding. The ratio `|theta - theta*| / bound` (how tight the bound is) is reported as evidence. "
    + BOUNDS_RULE
)

RECOVERY_CRITERION = (
    "Decided before the runs (SPEC section 7, claim 3): with a refreshed stack or an actual-state stack (ICL), "
    "the original claim, `theta_tilde -> 0` exponentially, holds. Each such batch is judged by the exponential "
    "rule of Theorems 1-2 (`exponential_verdict`; a baseline has no gain conditions, so divergence only makes it "
    "inconclusive). The claim **holds** if every recovery batch holds, **fails** if any fails, otherwise (or with "
    "no recovery batch) **inconclusive**."
)


def count(mask) -> tuple[int, int]:
    """``(k, n)``: the runs where ``mask`` is True (NaN: False) and all runs."""
    m = np.asarray(pd.Series(mask).fillna(False), bool) if not isinstance(mask, np.ndarray) else np.asarray(mask, bool)
    return int(m.sum()), int(m.size)


def fraction_verdict(claim: str, k: int, n: int, criterion: str, what: str, numbers: dict | None = None) -> Verdict:
    """``BOUNDS_RULE`` on ``k`` of ``n`` runs meeting the claim's condition ``what``."""
    from ._stats import binomial_ci

    nums = dict(numbers or {}, k=int(k), n=int(n))
    if n == 0:
        return Verdict(claim, INCONCLUSIVE, "no runs", criterion, nums)
    lo, hi = binomial_ci(k, n, CI_CONFIDENCE)
    nums.update(fraction=k / n, ci_lo=lo, ci_hi=hi)
    text = f"{k} of {n} runs {what} ({k / n:.1%}, {CI_CONFIDENCE:.0%} CI [{lo:.1%}, {hi:.1%}])"
    if lo >= HOLD_FRACTION:
        return Verdict(claim, HOLDS, text, criterion, nums)
    if hi < HOLD_FRACTION:
        return Verdict(claim, FAILS, text, criterion, nums)
    return Verdict(claim, INCONCLUSIVE, text + f": the interval straddles {HOLD_FRACTION:.0%}", criterion, nums)


def theta_star_convergence_mask(df: pd.DataFrame) -> pd.Series:
    """Per run: claim 1's condition (``THETA_STAR_CRITERION``)."""
    ok = _status(df) == "ok"
    reached = np.isfinite(df["t_reach_star"].to_numpy(float))
    stays = df["theta_star_error_final"] <= df["theta_star_tol"]
    return ok & reached & stays & (df["certified_rate_star"] > 0)


def theta_star_convergence_verdict(k: int, n: int, claim: str = "theta_star", numbers: dict | None = None) -> Verdict:
    """Claim 1 from ``k`` of ``n`` runs meeting ``theta_star_convergence_mask``."""
    return fraction_verdict(claim, k, n, THETA_STAR_CRITERION, "converge to theta* within the bound", numbers)


def ultimate_bound_mask(df: pd.DataFrame) -> pd.Series:
    """Per run: claim 2's condition (``ULTIMATE_BOUND_CRITERION``)."""
    ok = _status(df) == "ok"
    bound = df["ultimate_bound"].to_numpy(float)
    floor = df["theta_star_floor"].to_numpy(float)
    with np.errstate(invalid="ignore"):
        holds = np.isfinite(bound) & np.isfinite(floor) & (floor <= bound * (1.0 + 1e-9))
    return ok & holds


def ultimate_bound_verdict(k: int, n: int, claim: str = "ultimate_bound", numbers: dict | None = None) -> Verdict:
    """Claim 2 from ``k`` of ``n`` runs meeting ``ultimate_bound_mask``."""
    return fraction_verdict(claim, k, n, ULTIMATE_BOUND_CRITERION, "obey |theta - theta*| <= the bound", numbers)


def recovery_verdict(batch_verdicts: list[Verdict], claim: str = "recovery") -> Verdict:
    """Claim 3 from the exponential verdicts of the refreshed / actual-state-stack batches."""
    if not batch_verdicts:
        return Verdict(claim, INCONCLUSIVE, "no refreshed-stack or actual-state-stack batch", RECOVERY_CRITERION, {})
    desc = "; ".join(f"[{v.claim}] {v.verdict}: {v.reason}" for v in batch_verdicts)
    if any(v.verdict == FAILS for v in batch_verdicts):
        return Verdict(claim, FAILS, desc, RECOVERY_CRITERION, {})
    if all(v.verdict == HOLDS for v in batch_verdicts):
        return Verdict(claim, HOLDS, desc, RECOVERY_CRITERION, {})
    return Verdict(claim, INCONCLUSIVE, desc, RECOVERY_CRITERION, {})
