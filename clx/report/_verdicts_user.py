"""Verdict criteria for a user's own claim (the config's ``claim:`` section), fixed in code before
any result is looked at, on the same footing as the paper's theorems (``clx.report._verdicts``):
the same thresholds, the same 95 % Clopper-Pearson bounds, the same three answers.

The claim is about the config's batch as run: its plants, gains, initial conditions and horizon
are the claim's hypotheses, so a diverged run always counts against it. Per run, each kind says
when the run *meets* the claim and when it *contradicts* it (a run may do neither: not decided
within the horizon):

- ``exponential`` (``rate`` c): meets when ok and the decay-phase rate of ``|e|``
  (``decay_rate_e``) is at least c; contradicts when it diverged, its fitted rate is below c, or
  ``|e|`` did not decrease over the horizon (``e_final >= |e(0)| > E_ABS_TOL``: no decay at any rate).
- ``asymptotic`` (``|e| -> 0``): meets when ok and ``|e(t1)| <= max(ASYMPTOTIC_REDUCTION |e(0)|,
  E_ABS_TOL)`` (Theorem 3's reduction); contradicts when it diverged or ``|e(t1)| > max(|e(0)|,
  E_ABS_TOL)`` (the error grew).
- ``ultimately_bounded`` (``bound`` b): meets when ok and ``|e(t1)| <= b``; contradicts when it
  diverged or ``|e(t1)| > b`` (judged at t1: the horizon must outlast the transient).
- ``parameter_convergence``: meets when the run *converged* (``|theta_tilde(t1)| <= ZERO_TOL
  |theta|``); contradicts when it diverged or ended on a *floor* (the paper's floor rule).

**holds** if the meeting fraction clears ``HOLD_FRACTION``; **fails** if the contradicting fraction
clears ``FAIL_FRACTION``; otherwise **inconclusive**.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from . import _verdicts as V
from ._roles import USER_CLAIM_KINDS

_RULES = {
    "exponential": ("`|e|` decays at least at the claimed rate c = {rate:g} 1/s",
                    "status ok and the decay-phase rate `decay_rate_e >= c`",
                    f"diverged, `decay_rate_e < c`, or `|e(t1)| >= |e(0)| > {V.E_ABS_TOL:g}` (no decay at any rate)"),
    "asymptotic": ("`|e| -> 0`",
                   f"status ok and `|e(t1)| <= max({V.ASYMPTOTIC_REDUCTION:g} |e(0)|, {V.E_ABS_TOL:g})`",
                   f"diverged, or `|e(t1)| > max(|e(0)|, {V.E_ABS_TOL:g})` (the error grew)"),
    "ultimately_bounded": ("`|e|` ends within the claimed bound b = {bound:g} rad",
                           "status ok and `|e(t1)| <= b`", "diverged, or `|e(t1)| > b`"),
    "parameter_convergence": ("`theta_hat -> theta`",
                              f"status ok and `|theta_tilde(t1)| <= {V.ZERO_TOL:g} |theta|` (converged)",
                              f"diverged, or on a floor (`|theta_tilde(t1)| > {V.FLOOR_TOL:g} |theta|` and stalled: "
                              f"`|theta_tilde(t1)| > {V.STALL_RATIO:g} |theta_tilde(t1/2)|`)"),
}
assert set(_RULES) == set(USER_CLAIM_KINDS)


def claim_text(claim: dict) -> str:
    """What the claim says, as clx reads it (``exponential: |e| decays at least at ...``)."""
    return f"{claim['kind']}: " + _RULES[claim["kind"]][0].format(rate=claim.get("rate"), bound=claim.get("bound"))


def criterion(claim: dict) -> str:
    """The rule that judges ``claim``, printed before the evidence."""
    _, meets, contradicts = _RULES[claim["kind"]]
    return (f"Decided before the runs (`clx/report/_verdicts_user.py`). The config's batch is the claim's hypotheses. "
            f"A run *meets* the claim when {meets}; it *contradicts* it when {contradicts}. **holds** if the "
            f"fraction of all runs that meet it clears {V.HOLD_FRACTION:g}; **fails** if the fraction that contradict "
            f"it clears {V.FAIL_FRACTION:g}; otherwise **inconclusive**. A fraction clears x when the lower bound of "
            f"its exact two-sided {V.CONFIDENCE_TEXT} Clopper-Pearson interval is >= x.")


def _col(df: pd.DataFrame, name: str) -> pd.Series:
    return pd.Series(V._column(df, name), index=df.index)


def masks(df: pd.DataFrame, claim: dict, stalled=None) -> tuple[pd.Series, pd.Series]:
    """Per run ``(meets, contradicts)`` of ``claim`` (module docstring). ``stalled``: as for
    ``clx.report._verdicts.floor_mask`` (``parameter_convergence`` only)."""
    status = df["status"].astype(str)
    ok, diverged = status == "ok", status == "diverged"
    e_final, e0 = _col(df, "e_final"), _col(df, "e0")
    kind = claim["kind"]
    if kind == "exponential":
        rate = _col(df, "decay_rate_e")
        meets = ok & (rate >= claim["rate"])
        contradicts = diverged | (ok & ((rate < claim["rate"]) | ((e_final >= e0) & (e0 > V.E_ABS_TOL))))
    elif kind == "asymptotic":
        meets = ok & (e_final <= np.maximum(V.ASYMPTOTIC_REDUCTION * e0, V.E_ABS_TOL))
        contradicts = diverged | (ok & (e_final > np.maximum(e0, V.E_ABS_TOL)))
    elif kind == "ultimately_bounded":
        meets = ok & (e_final <= claim["bound"])
        contradicts = diverged | (ok & (e_final > claim["bound"]))
    elif kind == "parameter_convergence":
        meets = V.converged_mask(df)
        contradicts = diverged | V.floor_mask(df, stalled)
    else:
        raise ValueError(f"unknown claim kind {kind!r}; allowed: {', '.join(USER_CLAIM_KINDS)}")
    return meets.astype(bool), contradicts.astype(bool)


def user_claim_verdict(df: pd.DataFrame, claim: dict, label: str, stalled=None) -> V.Verdict:
    """The verdict on a user's ``claim`` (the recorded ``claim:`` section) over the batch ``df``."""
    text = criterion(claim)
    meets, contradicts = masks(df, claim, stalled)
    ci_meets, ci_contra = V.interval(meets), V.interval(contradicts)
    nums = dict(n=len(df), meets=ci_meets["fraction"], contradicts=ci_contra["fraction"],
                ci=dict(meets=ci_meets, contradicts=ci_contra))
    if len(df) == 0:
        return V.Verdict(label, V.INCONCLUSIVE, "no runs", text, nums)
    if V.clears(ci_contra, V.FAIL_FRACTION):
        return V.Verdict(label, V.FAILS, V.evidence(ci_contra, "contradict the claim")
                         + f": lower bound >= {V.FAIL_FRACTION:g}", text, nums)
    if V.clears(ci_meets, V.HOLD_FRACTION):
        why = V.evidence(ci_meets, "meet the claim") + f": lower bound >= {V.HOLD_FRACTION:g}"
        return V.Verdict(label, V.HOLDS, why, text, nums)
    return V.Verdict(label, V.INCONCLUSIVE, V.evidence(ci_meets, "meet the claim") + f": lower bound < "
                     f"{V.HOLD_FRACTION:g}; " + V.evidence(ci_contra, "contradict it") + f": lower bound < "
                     f"{V.FAIL_FRACTION:g}", text, nums)
