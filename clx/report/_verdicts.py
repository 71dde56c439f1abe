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

The semi-global / region-of-attraction rules are in ``clx.report._verdicts_region``, SPEC section 7's
corrected claims in ``clx.report._verdicts_corrected``; both read the thresholds and helpers here.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pandas as pd

from ..stats._confidence import binomial_ci, fraction_ci

HOLD_FRACTION = 0.95
FAIL_FRACTION = 0.05
ZERO_TOL = 1e-3  # converged: |theta_tilde(t1)| <= ZERO_TOL |theta|
FLOOR_TOL = 1e-2  # floor: |theta_tilde(t1)| > FLOOR_TOL |theta| and stalled
STALL_RATIO = 0.8  # stalled: median |theta_tilde|(t1) > STALL_RATIO * median |theta_tilde|(t1/2)
ASYMPTOTIC_REDUCTION = 1e-2  # Theorem 3: final error <= 1e-2 of the initial error
E_ABS_TOL = 1e-4  # rad: tracking error counted as zero below this, whatever |e(0)|
LAMBDA_MIN_POSITIVE = 1e-10  # lambda_min(sum Y_i^T Y_i) counted as positive above this

CONFIDENCE = 0.95  # two-sided level of every interval a verdict rests on

HOLDS, FAILS, INCONCLUSIVE = "holds", "fails", "inconclusive"
CONFIDENCE_TEXT = f"{100 * CONFIDENCE:g} %"
CI_TEXT = f"{CONFIDENCE_TEXT} CI"


def interval(mask) -> dict:
    """``{k, n, fraction, ci_lo, ci_hi}`` of a per-run boolean column at ``CONFIDENCE``."""
    return fraction_ci(np.asarray(mask), CONFIDENCE)


def counts_interval(k: int, n: int) -> dict:
    """``{k, n, fraction, ci_lo, ci_hi}`` of ``k`` runs out of ``n`` at ``CONFIDENCE`` (``interval``'s
    dict, from counts)."""
    lo, hi = binomial_ci(k, n, CONFIDENCE)
    return dict(k=int(k), n=int(n), fraction=k / n if n else math.nan, ci_lo=lo, ci_hi=hi)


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
