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
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pandas as pd

HOLD_FRACTION = 0.95
FAIL_FRACTION = 0.05
ZERO_TOL = 1e-3  # converged: |theta_tilde(t1)| <= ZERO_TOL |theta|
FLOOR_TOL = 1e-2  # floor: |theta_tilde(t1)| > FLOOR_TOL |theta| and stalled
STALL_RATIO = 0.8  # stalled: median |theta_tilde|(t1) > STALL_RATIO * median |theta_tilde|(t1/2)
ASYMPTOTIC_REDUCTION = 1e-2  # Theorem 3: final error <= 1e-2 of the initial error
E_ABS_TOL = 1e-4  # rad: tracking error counted as zero below this, whatever |e(0)|
LAMBDA_MIN_POSITIVE = 1e-10  # lambda_min(sum Y_i^T Y_i) counted as positive above this

HOLDS, FAILS, INCONCLUSIVE = "holds", "fails", "inconclusive"


@dataclasses.dataclass
class Verdict:
    claim: str
    verdict: str
    reason: str
    criterion: str
    numbers: dict = dataclasses.field(default_factory=dict)

    def line(self) -> str:
        return f"Verdict: {self.verdict} ({self.reason})"


def _frac(mask, total) -> float:
    total = int(total)
    return float(np.sum(np.asarray(mask, bool))) / total if total else math.nan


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


EXPONENTIAL_CRITERION = (
    f"Decided before the runs. Let *meets* = status ok, `rate_e > 0`, `rate_theta > 0`, "
    f"`|theta_tilde(t1)| <= {ZERO_TOL:g} |theta|` and `certified_rate > 0` (the bound with the "
    f"theorem's own kappa holds for some c > 0). **holds** if >= {HOLD_FRACTION:.0%} of all runs "
    f"meet it. **fails** if >= {FAIL_FRACTION:.0%} of all runs diverge in a batch whose gains "
    f"satisfy the theorem's gain conditions (divergence with other gains only makes it "
    f"inconclusive), or >= {FAIL_FRACTION:.0%} violate the bound for every c > 0 "
    f"(`certified_rate <= 0`), or >= {FAIL_FRACTION:.0%} end on a floor "
    f"(`|theta_tilde(t1)| > {FLOOR_TOL:g} |theta|` and stalled: "
    f"`|theta_tilde(t1)| > {STALL_RATIO:g} |theta_tilde(t1/2)|`, per run where its trajectory is saved, "
    f"else for the batch median). Otherwise **inconclusive** (e.g. too many runs hit the "
    f"step limit, or errors still decreasing at t1)."
)

ASYMPTOTIC_CRITERION = (
    f"Decided before the runs. Theorem 3 claims asymptotic (not exponential) convergence, so "
    f"rates are not required. Let *meets* = status ok, `|e(t1)| <= max({ASYMPTOTIC_REDUCTION:g} "
    f"|e(0)|, {E_ABS_TOL:g})`, `|theta_tilde(t1)| <= {ASYMPTOTIC_REDUCTION:g} |theta_tilde(0)|` and "
    f"a decreasing trend (`rate_e > 0`, `rate_theta > 0`). **holds** if >= {HOLD_FRACTION:.0%} of "
    f"runs meet it. **fails** if >= {FAIL_FRACTION:.0%} diverge in a batch whose gains satisfy the "
    f"theorem's conditions, or >= {FAIL_FRACTION:.0%} end on a floor (`|theta_tilde(t1)| > {FLOOR_TOL:g} |theta|` and stalled, "
    f"`|theta_tilde(t1)| > {STALL_RATIO:g} |theta_tilde(t1/2)|`). Otherwise **inconclusive**."
)


def _base_numbers(df: pd.DataFrame) -> dict:
    st = _status(df)
    n = len(df)
    ok = st == "ok"
    rel = df["theta_tilde_final"] / df["theta_norm"]
    return dict(
        n=n,
        ok=_frac(ok, n),
        diverged=_frac(st == "diverged", n),
        max_steps=_frac(st == "max_steps", n),
        rate_e_pos=_frac(ok & (df["rate_e"] > 0), n),
        rate_theta_pos=_frac(ok & (df["rate_theta"] > 0), n),
        converged=_frac(converged_mask(df), n),
        certified=_frac(ok & (df["certified_rate"] > 0), n),
        bound_violated=_frac(ok & (df["certified_rate"] <= 0), n),
        theta_rel_median=float(np.nanmedian(rel[ok])) if ok.any() else math.nan,
        theta_rel_p95=float(np.nanpercentile(rel[ok], 95)) if ok.any() else math.nan,
    )


def exponential_verdict(df: pd.DataFrame, stalled, claim: str = "exponential", in_hypotheses: bool = True) -> Verdict:
    """Theorems 1 and 2: exponential convergence of ``y`` (or ``v``) with the bound (th01)/(th02).
    ``in_hypotheses``: whether the batch's gains satisfy the theorem's gain conditions; only then
    does divergence count against the claim (outside them it makes the verdict inconclusive)."""
    nums = _base_numbers(df)
    n = nums["n"]
    meets = converged_mask(df) & (df["rate_e"] > 0) & (df["rate_theta"] > 0) & (df["certified_rate"] > 0)
    nums["meets"] = _frac(meets, n)
    nums["floor"] = _frac(floor_mask(df, stalled), n)
    nums["stalled"] = _stall_summary(stalled)
    if n == 0:
        return Verdict(claim, INCONCLUSIVE, "no runs", EXPONENTIAL_CRITERION, nums)
    fails = []
    if nums["diverged"] >= FAIL_FRACTION and in_hypotheses:
        fails.append(f"{nums['diverged']:.1%} of runs diverged")
    if nums["bound_violated"] >= FAIL_FRACTION:
        fails.append(f"bound with the theorem's kappa violated for every c > 0 in {nums['bound_violated']:.1%}")
    if nums["floor"] >= FAIL_FRACTION:
        fails.append(
            f"{nums['floor']:.1%} end on a parameter-error floor (median |theta_tilde|/|theta| "
            f"{nums['theta_rel_median']:.3g}, stalled over the second half)"
        )
    if fails:
        return Verdict(claim, FAILS, "; ".join(fails), EXPONENTIAL_CRITERION, nums)
    if nums["meets"] >= HOLD_FRACTION:
        return Verdict(claim, HOLDS, f"{nums['meets']:.1%} of runs meet every condition", EXPONENTIAL_CRITERION, nums)
    why = f"only {nums['meets']:.1%} meet every condition"
    if nums["diverged"] >= FAIL_FRACTION and not in_hypotheses:
        why += f"; {nums['diverged']:.1%} diverged, but these gains do not satisfy the theorem's conditions"
    if nums["max_steps"] > 0:
        why += f"; {nums['max_steps']:.1%} hit the step limit"
    st = _stall_summary(stalled)
    if st is False or (isinstance(st, float) and st < FAIL_FRACTION):
        why += "; parameter errors still decreasing at t1 (no floor), horizon too short to tell"
    elif st is None:
        why += "; stall of the parameter error could not be assessed"
    return Verdict(claim, INCONCLUSIVE, why, EXPONENTIAL_CRITERION, nums)


def asymptotic_verdict(df: pd.DataFrame, stalled, claim: str = "asymptotic", in_hypotheses: bool = True) -> Verdict:
    """Theorem 3: uniform asymptotic convergence of ``e`` and ``theta_tilde`` to zero
    (``in_hypotheses`` as for ``exponential_verdict``)."""
    nums = _base_numbers(df)
    n = nums["n"]
    ok = _status(df) == "ok"
    e_tol = np.maximum(ASYMPTOTIC_REDUCTION * df["e0"], E_ABS_TOL)
    meets = (
        ok
        & (df["e_final"] <= e_tol)
        & (df["theta_tilde_final"] <= ASYMPTOTIC_REDUCTION * df["theta_tilde0"])
        & (df["rate_e"] > 0)
        & (df["rate_theta"] > 0)
    )
    nums["meets"] = _frac(meets, n)
    nums["floor"] = _frac(floor_mask(df, stalled), n)
    nums["stalled"] = _stall_summary(stalled)
    if n == 0:
        return Verdict(claim, INCONCLUSIVE, "no runs", ASYMPTOTIC_CRITERION, nums)
    fails = []
    if nums["diverged"] >= FAIL_FRACTION and in_hypotheses:
        fails.append(f"{nums['diverged']:.1%} of runs diverged")
    if nums["floor"] >= FAIL_FRACTION:
        fails.append(
            f"{nums['floor']:.1%} end on a parameter-error floor (median |theta_tilde|/|theta| "
            f"{nums['theta_rel_median']:.3g}, stalled over the second half)"
        )
    if fails:
        return Verdict(claim, FAILS, "; ".join(fails), ASYMPTOTIC_CRITERION, nums)
    if nums["meets"] >= HOLD_FRACTION:
        return Verdict(claim, HOLDS, f"{nums['meets']:.1%} of runs meet every condition", ASYMPTOTIC_CRITERION, nums)
    why = f"only {nums['meets']:.1%} meet every condition"
    if nums["diverged"] >= FAIL_FRACTION and not in_hypotheses:
        why += f"; {nums['diverged']:.1%} diverged, but these gains do not satisfy the theorem's conditions"
    st = _stall_summary(stalled)
    if st is False or (isinstance(st, float) and st < FAIL_FRACTION):
        why += "; errors still decreasing at t1, horizon too short to tell"
    return Verdict(claim, INCONCLUSIVE, why, ASYMPTOTIC_CRITERION, nums)


STACK_CRITERION = (
    f"Decided before the runs. The claim: instants chosen offline make "
    f"`lambda_min(sum Y_i^T Y_i) > 0`, which removes the need for initial excitation, i.e. the "
    f"estimate converges to the true parameters with no excitation condition on the actual "
    f"states. Evaluated per stack placement (early, late, spread instants) on the Theorem-1 law. "
    f"**holds** if every placement has `lambda_min > {LAMBDA_MIN_POSITIVE:g}` and, for each, "
    f">= {HOLD_FRACTION:.0%} of runs converge (`|theta_tilde(t1)| <= {ZERO_TOL:g} |theta|`). "
    f"**fails** if some placement with `lambda_min > 0` has >= {FAIL_FRACTION:.0%} of runs on a "
    f"floor (`|theta_tilde(t1)| > {FLOOR_TOL:g} |theta|` and stalled, "
    f"`|theta_tilde(t1)| > {STALL_RATIO:g} |theta_tilde(t1/2)|`), or no placement reaches `lambda_min > 0`. Otherwise "
    f"**inconclusive**."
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
        rows[g["label"]] = dict(
            lambda_min=float(g["lambda_min"]),
            converged=_frac(converged_mask(df), len(df)),
            floor=_frac(floor_mask(df, g["stalled"]), len(df)),
            stalled=_stall_summary(g["stalled"]),
        )
    nums = dict(placements=rows)
    positive = {k: v for k, v in rows.items() if v["lambda_min"] > LAMBDA_MIN_POSITIVE}
    if not positive:
        return Verdict(claim, FAILS, "no placement gives lambda_min > 0", STACK_CRITERION, nums)
    floors = {k: v for k, v in positive.items() if v["floor"] >= FAIL_FRACTION}
    if floors:
        desc = ", ".join(f"{k}: {v['floor']:.0%} on a floor" for k, v in floors.items())
        return Verdict(
            claim, FAILS, f"lambda_min > 0 yet theta_tilde settles at a floor ({desc})", STACK_CRITERION, nums
        )
    if len(positive) == len(rows) and all(v["converged"] >= HOLD_FRACTION for v in rows.values()):
        return Verdict(claim, HOLDS, "every placement has lambda_min > 0 and converges", STACK_CRITERION, nums)
    desc = ", ".join(f"{k}: {v['converged']:.0%} converged" for k, v in rows.items())
    return Verdict(claim, INCONCLUSIVE, desc, STACK_CRITERION, nums)


SEMIGLOBAL_CRITERION = (
    f"Decided before the runs. Semi-global: for every initial-error radius some gain works. "
    f"A run *succeeds* if ok, `|e(t1)| <= max({ASYMPTOTIC_REDUCTION:g} |e(0)|, {E_ABS_TOL:g})` and "
    f"`rate_e > 0`. **holds** if every radius bin has a gain in the grid with >= {HOLD_FRACTION:.0%} "
    f"success and, at every radius, success does not drop by more than {FAIL_FRACTION:.0%} from a "
    f"gain to the next larger one when the smaller already succeeds (more gain never breaks it). "
    f"**fails** if at some radius the largest gains do worse than smaller ones by more than "
    f"{FAIL_FRACTION:.0%} *and* no gain reaches {HOLD_FRACTION:.0%} there (raising the gain, as the "
    f"remark prescribes, does not recover the run). Otherwise **inconclusive** (a finite grid "
    f"cannot refute the existence of a larger working gain)."
)


def semiglobal_verdict(table: pd.DataFrame, claim: str = "semiglobal") -> Verdict:
    """``table``: rows (radius bin, gain) with columns ``radius``, ``gain``, ``success``, ``n``."""
    if table is None or len(table) == 0:
        return Verdict(claim, INCONCLUSIVE, "no semi-global grid results", SEMIGLOBAL_CRITERION, {})
    piv = table.pivot_table(index="radius", columns="gain", values="success", aggfunc="mean").sort_index(axis=1)
    best = piv.max(axis=1)
    nums = dict(best_success=best.to_dict())
    uncovered = [r for r, b in best.items() if not (b >= HOLD_FRACTION)]
    worse_with_gain, breaks = [], []
    for r, row in piv.iterrows():
        vals = row.to_numpy(float)
        for a, b in zip(vals[:-1], vals[1:]):
            if np.isfinite(a) and np.isfinite(b) and a >= HOLD_FRACTION and b < a - FAIL_FRACTION:
                breaks.append(r)
                break
        finite = vals[np.isfinite(vals)]
        if finite.size >= 2 and finite[-1] < finite.max() - FAIL_FRACTION:
            worse_with_gain.append(r)
    nums.update(uncovered=uncovered, breaks=breaks, worse_with_gain=worse_with_gain)
    hard = [r for r in uncovered if r in worse_with_gain]
    if hard:
        return Verdict(
            claim, FAILS,
            f"at radius {', '.join(f'{r:.3g}' for r in hard)} no gain reaches {HOLD_FRACTION:.0%} and larger gains do worse",
            SEMIGLOBAL_CRITERION, nums,
        )
    if not uncovered and not breaks:
        return Verdict(claim, HOLDS, "every radius has a working gain; more gain never breaks it", SEMIGLOBAL_CRITERION, nums)
    why = []
    if uncovered:
        why.append(f"no gain in the grid reaches {HOLD_FRACTION:.0%} at radius {', '.join(f'{r:.3g}' for r in uncovered)}")
    if breaks:
        why.append(f"raising the gain breaks a working run at radius {', '.join(f'{r:.3g}' for r in breaks)}")
    return Verdict(claim, INCONCLUSIVE, "; ".join(why), SEMIGLOBAL_CRITERION, nums)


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
