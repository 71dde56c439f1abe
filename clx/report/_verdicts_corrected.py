"""SPEC section 7: the corrected claims (new rules, on 95 % confidence bounds).

Written before any run of the corrected-claim columns. Each rule counts the runs that *meet* a
per-run condition (k of n, every run of the batch in n) and decides on the exact two-sided 95 %
Clopper-Pearson interval of the meeting fraction (``clx.stats.binomial_ci``):
**holds** if its lower bound >= HOLD_FRACTION (we are 95 % sure that at least 95 % of such runs
meet it), **fails** if its upper bound < HOLD_FRACTION (95 % sure that more than 5 % do not),
otherwise **inconclusive** (too few runs to tell: 8 of 8 runs gives a lower bound of 0.63;
``smallest_clearing_batch(HOLD_FRACTION)`` of as many is the smallest batch that can hold).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from ..stats._confidence import smallest_clearing_batch
from ._verdicts import (CI_TEXT, CONFIDENCE, CONFIDENCE_TEXT, FAILS, HOLD_FRACTION, HOLDS, INCONCLUSIVE, Verdict, _status,
                        below, clears, converged_mask, counts_interval, interval)

_SMALLEST = smallest_clearing_batch(HOLD_FRACTION, CONFIDENCE)
BOUNDS_RULE = (
    f"Decision on the exact two-sided {CONFIDENCE_TEXT} Clopper-Pearson interval [lo, hi] of the fraction of runs "
    f"that meet the condition (k of n, all runs of the batch): **holds** if lo >= {HOLD_FRACTION:.0%}, **fails** if "
    f"hi < {HOLD_FRACTION:.0%}, otherwise **inconclusive** ({_SMALLEST} of {_SMALLEST} is the smallest batch that "
    f"can hold)."
)

THETA_STAR_CRITERION = (
    "Decided before the runs (SPEC section 7, claim 1, posed as ultimate boundedness about the CL fixed point "
    "`theta* = A^-1 b` of the active stack window: with finite gains `Y_d (theta - theta*)` is a persistent "
    "disturbance, so `theta*` is not an exact equilibrium and exponential convergence to it is mis-posed). A run "
    "*meets* it when status ok, `|theta_hat - theta*|` enters the ball of radius `theta_star_tol = 100 (rtol "
    "|theta| + atol)` (the solver's resolution of theta_hat) at some saved `t >= t_c`, the stack complete "
    "(`t_reach_star` finite), and is still inside at `t1` (`theta_star_error_final <= theta_star_tol`). The mean rate "
    "until it enters (`rate_reach_star`) is reported beside the CL dynamics' local rate `k_theta Gamma "
    "lambda_min(A)`, not thresholded. " + BOUNDS_RULE
)

ULTIMATE_BOUND_CRITERION = (
    "Decided before the runs (SPEC section 7, claim 2: an a-priori floor bound that can fail). A run *meets* it when "
    "status ok and `|theta - theta*| <= (1 / lambda_min(A)) sum_i |Y_i| rho1(|x(t_i)|) |r(t_i)|` "
    "(`apriori_bound_appendix`; output feedback: `rho3(|z(t_i)|) |z(t_i)|`), with the bounding function derived "
    "from the plant's constants by the appendix's route and the tracking errors at the recording instants, never "
    "from the recorded `U_i`. (The form with `|Omega_i|` in place of `rho |r|` is the triangle inequality applied "
    "to the definition of `theta*` and cannot fail; it is not judged.) " + BOUNDS_RULE
)

RECOVERY_CRITERION = (
    "Decided before the runs (SPEC section 7, claim 3): with a refreshed stack or an actual-state stack (ICL), "
    "`theta_tilde -> 0` exponentially. These laws have no theorem of their own, hence no rate to hold them to: a run "
    "*meets* it when status ok, `|theta_tilde(t1)| <= 1e-3 |theta|` and its decay phase shows an exponential rate "
    "(`decay_rate_theta` positive: at least a decade of decay fitted). Each batch: " + BOUNDS_RULE + " The claim "
    "**holds** if every recovery batch holds, **fails** if any fails, otherwise (or with no recovery batch) "
    "**inconclusive**."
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
    return ok & reached & stays


def theta_star_convergence_verdict(k: int, n: int, claim: str = "theta_star", numbers: dict | None = None) -> Verdict:
    """Claim 1 from ``k`` of ``n`` runs meeting ``theta_star_convergence_mask``."""
    return fraction_verdict(claim, k, n, THETA_STAR_CRITERION, "enter and stay in the ball about theta*", numbers)


def ultimate_bound_mask(df: pd.DataFrame) -> pd.Series:
    """Per run: claim 2's condition (``ULTIMATE_BOUND_CRITERION``)."""
    ok = _status(df) == "ok"
    bound = df["apriori_bound_appendix"].to_numpy(float) if "apriori_bound_appendix" in df else np.full(len(df), np.nan)
    floor = df["theta_star_floor"].to_numpy(float)
    with np.errstate(invalid="ignore"):
        holds = np.isfinite(bound) & np.isfinite(floor) & (floor <= bound * (1.0 + 1e-9))
    return ok & holds


def ultimate_bound_verdict(k: int, n: int, claim: str = "ultimate_bound", numbers: dict | None = None) -> Verdict:
    """Claim 2 from ``k`` of ``n`` runs meeting ``ultimate_bound_mask``."""
    return fraction_verdict(claim, k, n, ULTIMATE_BOUND_CRITERION, "obey |theta - theta*| <= the a-priori bound",
                            numbers)


def recovery_mask(df: pd.DataFrame) -> pd.Series:
    """Per run: claim 3's condition (``RECOVERY_CRITERION``)."""
    rate = df["decay_rate_theta"].to_numpy(float) if "decay_rate_theta" in df else np.full(len(df), np.nan)
    return converged_mask(df) & (np.nan_to_num(rate, nan=-1.0) > 0)


def recovery_batch_verdict(k: int, n: int, claim: str = "recovery", numbers: dict | None = None) -> Verdict:
    """One recovery batch from ``k`` of ``n`` runs meeting ``recovery_mask``."""
    return fraction_verdict(claim, k, n, RECOVERY_CRITERION, "converge with an exponential decay phase", numbers)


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
