"""SPEC section 7: the corrected claims (new rules, on 95 % confidence bounds).

Written before any run of the corrected-claim columns. Each rule counts the runs that *meet* a
per-run condition (k of n, every run of the batch in n) and decides on the exact two-sided 95 %
Clopper-Pearson interval of the meeting fraction (``clx.stats.binomial_ci``):
**holds** if its lower bound >= HOLD_FRACTION (we are 95 % sure that at least 95 % of such runs
meet it), **fails** if its upper bound < HOLD_FRACTION (95 % sure that more than 5 % do not),
otherwise **inconclusive** (too few runs to tell: 8 of 8 runs gives a lower bound of 0.63; 59 of
59 is the smallest batch that can hold).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ._verdicts import (CI_TEXT, CONFIDENCE_TEXT, FAILS, HOLD_FRACTION, HOLDS, INCONCLUSIVE, Verdict, _status, below,
                        clears, counts_interval, interval)

BOUNDS_RULE = (
    f"Decision on the exact two-sided {CONFIDENCE_TEXT} Clopper-Pearson interval [lo, hi] of the fraction of runs "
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
    """``(k, n)``: the runs where ``mask`` is True (NaN: False) and all runs (``interval``'s counts)."""
    ci = interval(mask)
    return ci["k"], ci["n"]


def fraction_verdict(claim: str, k: int, n: int, criterion: str, what: str, numbers: dict | None = None) -> Verdict:
    """``BOUNDS_RULE`` on ``k`` of ``n`` runs meeting the claim's condition ``what``: ``clears`` /
    ``below`` ``HOLD_FRACTION`` on ``counts_interval``."""
    nums = dict(numbers or {}, k=int(k), n=int(n))
    if n == 0:
        return Verdict(claim, INCONCLUSIVE, "no runs", criterion, nums)
    ci = counts_interval(k, n)
    lo, hi = ci["ci_lo"], ci["ci_hi"]
    nums.update(fraction=ci["fraction"], ci_lo=lo, ci_hi=hi)
    text = f"{k} of {n} runs {what} ({k / n:.1%}, {CI_TEXT} [{lo:.1%}, {hi:.1%}])"
    if clears(ci, HOLD_FRACTION):
        return Verdict(claim, HOLDS, text, criterion, nums)
    if below(ci, HOLD_FRACTION):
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
