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
- *envelope violated / tested*: the theorem's envelope ``kappa |y(0)| exp(-c t)`` with its own
  ``kappa`` and rate ``c`` (``clx.simulation._decay``): violated at some saved time, and tested
  when violated or the horizon reaches the time a violation could first show. (The largest ``c``
  for which the bound holds, ``certified_rate``, is positive on any finite horizon and decides
  nothing.)

Every rule is stated on the exact two-sided ``CONFIDENCE`` (95 %) Clopper-Pearson interval
``[lo, hi]`` of the fraction it reads (``clx.stats.binomial_ci`` of ``k`` runs out of ``n``), in the
direction that makes a verdict only as strong as its evidence (with few runs the answer is
*inconclusive*):

- a fraction *clears* a threshold when ``lo >= threshold`` (shown to be at least it);
- a fraction is *below* a threshold when ``hi < threshold`` (shown to be under it).

The rules (``*_CRITERION`` below are the texts the report prints):

- Theorems 1/2 (exponential) and 3 (asymptotic): **holds** if the batch is inside the verified
  hypotheses and the meeting fraction clears ``HOLD_FRACTION`` (0.95); **fails** if the floor
  fraction clears ``FAIL_FRACTION`` (0.05), or the diverged fraction does (gains inside the
  theorem's conditions), or (Theorems 1/2) the fraction violating the theorem's envelope does;
  otherwise **inconclusive**. A failure says what it rests on (``REFUTED``, ``FAILS_OUTSIDE``,
  ``FAILS_ANALYTICALLY``).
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

_RULE_OF_RATES = (
    "The rate is the theorem's own: `rate_theorem` = gamma / (2 lambda2) from the batch's gains (none when its "
    "damping conditions fail, gamma <= 0), never one fitted to the run. A run *violates* the envelope when "
    "`|y(t)| > kappa |y(0)| exp(-rate_theorem t)` at some saved t (`envelope_violated_at`); it has *tested* the "
    "envelope when it violates it, its horizon reaches `envelope_reveal_time` (when the envelope falls to the "
    "level |y| settles at: before then a floor cannot show as a violation), or its decay-phase rate "
    "`decay_rate_y` is at least the theorem's (a slower law would cross the envelope)."
)
_KINDS_TEXT = (
    "A failure is worded by what it rests on: **refuted inside the verified hypotheses** (the gain conditions "
    "hold and the bounding functions were measured to hold along the runs), **fails outside the verified "
    "hypotheses** (they were not verified, or do not hold), or **fails analytically, illustrated by simulation** "
    "(the estimate settles at the CL fixed point theta* != theta, which the analysis predicts; the measured floor "
    "matches the predicted one)."
)

EXPONENTIAL_CRITERION = (
    f"Decided before the runs. {_BOUNDS} {_RULE_OF_RATES} Let *meets* = status ok, "
    f"`|theta_tilde(t1)| <= {ZERO_TOL:g} |theta|`, the envelope tested and not violated. **holds** if the batch is "
    f"inside the verified hypotheses and the fraction of all runs that meet it clears {HOLD_FRACTION:g}. **fails** "
    f"if the fraction that violate the envelope clears {FAIL_FRACTION:g}, or the fraction on a floor "
    f"({_FLOOR_TEXT}) clears {FAIL_FRACTION:g}, or (inside the gain conditions) the diverged fraction clears "
    f"{FAIL_FRACTION:g}. Otherwise **inconclusive** (too few runs to clear a bound, no rate for these gains, a "
    f"horizon that ends before the reveal time: the report names the t1 that would decide). {_KINDS_TEXT}"
)

ASYMPTOTIC_CRITERION = (
    f"Decided before the runs. {_BOUNDS} Theorem 3 claims asymptotic (not exponential) convergence (its P(t) -> 0 "
    f"makes a rate test inappropriate), so it is judged by the reduction of the errors over the horizon: *meets* "
    f"= status ok, `|e(t1)| <= max({ASYMPTOTIC_REDUCTION:g} |e(0)|, {E_ABS_TOL:g})` and `|theta_tilde(t1)| <= "
    f"{ASYMPTOTIC_REDUCTION:g} |theta_tilde(0)|`. **holds** if the batch is inside the verified hypotheses and the "
    f"meeting fraction clears {HOLD_FRACTION:g}. **fails** if the fraction on a floor ({_FLOOR_TEXT}) clears "
    f"{FAIL_FRACTION:g}, or (inside the gain conditions) the diverged fraction does. Otherwise **inconclusive**. "
    f"{_KINDS_TEXT}"
)

REFUTED = "refuted inside the verified hypotheses"
FAILS_OUTSIDE = "fails outside the verified hypotheses"
FAILS_ANALYTICALLY = "fails analytically, illustrated by simulation"
PREDICTED_FLOOR_MATCH = (0.5, 2.0)  # measured / predicted floor (median): "matches the analysis"


def _base_numbers(df: pd.DataFrame) -> dict:
    """The batch's fractions (``numbers[key]``) and their intervals (``numbers["ci"][key]``:
    ``{k, n, fraction, ci_lo, ci_hi}``)."""
    st = _status(df)
    n = len(df)
    ok = st == "ok"
    rel = df["theta_tilde_final"] / df["theta_norm"]
    rate = _column(df, "rate_theorem")
    violated = np.isfinite(_column(df, "envelope_violated_at"))
    reveal = _column(df, "envelope_reveal_time")
    horizon = _column(df, "t_end")
    tested = envelope_tested(df)
    masks = dict(
        ok=ok,
        diverged=st == "diverged",
        max_steps=st == "max_steps",
        converged=converged_mask(df),
        has_rate=pd.Series(np.isfinite(rate), index=df.index),
        violated=pd.Series(violated, index=df.index),
        tested=pd.Series(tested, index=df.index),
    )
    nums = dict(n=n, ci={})
    for key, mask in masks.items():
        _put(nums, key, mask)
    floor_ratio = rel * df["theta_norm"] / df["stack_floor"] if "stack_floor" in df else pd.Series(np.nan, df.index)
    nums.update(
        theta_rel_median=float(np.nanmedian(rel[ok])) if ok.any() else math.nan,
        theta_rel_p95=float(np.nanpercentile(rel[ok], 95)) if ok.any() else math.nan,
        floor_ratio_median=float(np.nanmedian(floor_ratio[ok])) if ok.any() and np.isfinite(floor_ratio[ok]).any()
        else math.nan,
        rate_theorem=float(np.nanmedian(rate)) if np.isfinite(rate).any() else math.nan,
        reveal_p95=float(np.nanpercentile(reveal, 95)) if np.isfinite(reveal).any() else math.nan,
        horizon=float(np.nanmax(horizon)) if np.isfinite(horizon).any() else math.nan,
    )
    return nums


def envelope_tested(df: pd.DataFrame) -> np.ndarray:
    """Per run: the theorem's envelope was put to the test over the horizon. With a rate from the
    theorem, either it was violated, or the run reached its reveal time (the envelope fell to the
    level the error settles at), or its decay phase ran at least at the theorem's rate (a slower
    law would have crossed the envelope). Otherwise a violation may still lie beyond t1."""
    rate = _column(df, "rate_theorem")
    violated = np.isfinite(_column(df, "envelope_violated_at"))
    with np.errstate(invalid="ignore"):
        revealed = _column(df, "envelope_reveal_time") <= _column(df, "t_end")
        fast = _column(df, "decay_rate_y") >= rate
    return np.isfinite(rate) & (violated | revealed | fast)


def _column(df: pd.DataFrame, name: str) -> np.ndarray:
    """A float column, all NaN when the folder predates it."""
    return df[name].to_numpy(float) if name in df else np.full(len(df), np.nan)


def _put(nums: dict, key: str, mask) -> dict:
    ci = interval(mask)
    nums[key] = ci["fraction"]
    nums["ci"][key] = ci
    return ci


def _failure_kind(in_hypotheses, nums) -> str:
    return REFUTED if in_hypotheses is True else FAILS_OUTSIDE


def _floor_kind(in_hypotheses, nums) -> str:
    lo, hi = PREDICTED_FLOOR_MATCH
    if math.isfinite(nums["floor_ratio_median"]) and lo <= nums["floor_ratio_median"] <= hi:
        return FAILS_ANALYTICALLY
    return _failure_kind(in_hypotheses, nums)


def _convergence_verdict(df, stalled, claim, in_hypotheses, meets, criterion, envelope_rule: bool) -> Verdict:
    """The shared rule of Theorems 1-3 (``EXPONENTIAL_CRITERION`` / ``ASYMPTOTIC_CRITERION``).
    ``in_hypotheses``: True (gain conditions hold and the bounding functions were verified along
    the runs), None (gain conditions hold, bounding functions not verified), False (outside)."""
    nums = _base_numbers(df)
    ci_meets = _put(nums, "meets", meets)
    ci_floor = _put(nums, "floor", floor_mask(df, stalled))
    nums["stalled"] = _stall_summary(stalled)
    nums["in_hypotheses"] = in_hypotheses
    if nums["n"] == 0:
        return Verdict(claim, INCONCLUSIVE, "no runs", criterion, nums)
    ci = nums["ci"]
    fails = []
    if in_hypotheses is not False and clears(ci["diverged"], FAIL_FRACTION):
        fails.append((_failure_kind(in_hypotheses, nums), evidence(ci["diverged"], "diverged")))
    if envelope_rule and clears(ci["violated"], FAIL_FRACTION):
        fails.append((_failure_kind(in_hypotheses, nums), evidence(ci["violated"], "violate the theorem's envelope")
                      + f" (its rate {nums['rate_theorem']:.3g} 1/s)"))
    if clears(ci_floor, FAIL_FRACTION):
        fails.append((_floor_kind(in_hypotheses, nums), evidence(ci_floor, "on a parameter-error floor")
                      + f" (median |theta_tilde|/|theta| {nums['theta_rel_median']:.3g}, stalled over the second "
                        f"half; measured / predicted floor {nums['floor_ratio_median']:.3g})"))
    if fails:
        kinds = sorted({kind for kind, _ in fails}, key=[REFUTED, FAILS_ANALYTICALLY, FAILS_OUTSIDE].index)
        text = "; ".join(why for _, why in fails)
        verdict = Verdict(claim, FAILS, f"{kinds[0]}: {text}: lower bound >= {FAIL_FRACTION:g}", criterion, nums)
        verdict.numbers["kind"] = kinds[0]
        return verdict
    if in_hypotheses is True and clears(ci_meets, HOLD_FRACTION):
        return Verdict(claim, HOLDS, evidence(ci_meets, "meet every condition") + f": lower bound >= {HOLD_FRACTION:g}",
                       criterion, nums)
    why = evidence(ci_meets, "meet every condition") + f": lower bound < {HOLD_FRACTION:g}"
    if in_hypotheses is not True:
        why += ("; the batch is not inside the verified hypotheses, so it cannot hold" if in_hypotheses is False else
                "; the bounding functions were not verified along the runs, so it cannot hold")
    if ci_floor["k"]:
        why += f"; {evidence(ci_floor, 'on a floor')}: lower bound < {FAIL_FRACTION:g}"
    if clears(ci["diverged"], FAIL_FRACTION) and in_hypotheses is False:
        why += f"; {evidence(ci['diverged'], 'diverged')}, but these gains do not satisfy the theorem's conditions"
    if envelope_rule:
        if ci["has_rate"]["k"] == 0:
            why += ("; the theorem gives no rate for these gains (rate_theorem NaN: gamma <= 0, its damping conditions "
                    "fail, or the law's gains do not determine gamma)")
        elif not clears(ci["tested"], HOLD_FRACTION):
            why += (f"; {evidence(ci['tested'], 'tested the envelope')}: the horizon "
                    f"({nums['horizon']:.3g} s) ends before the envelope can reveal a violation; t1 = "
                    f"{nums['reveal_p95']:.3g} s would decide (95th percentile of the reveal times)")
        if nums["max_steps"] > 0:
            why += f"; {evidence(ci['max_steps'], 'hit the step limit')}"
    st = _stall_summary(stalled)
    if st is False or (isinstance(st, float) and st < FAIL_FRACTION):
        why += "; parameter errors still decreasing at t1 (no floor), horizon too short to tell"
    elif st is None and envelope_rule:
        why += "; stall of the parameter error could not be assessed"
    return Verdict(claim, INCONCLUSIVE, why, criterion, nums)


def exponential_verdict(df: pd.DataFrame, stalled, claim: str = "exponential", in_hypotheses: bool | None = True
                        ) -> Verdict:
    """Theorems 1 and 2: exponential convergence of ``y`` (or ``v``) inside the envelope (th01)/(th02)
    with the theorem's own ``kappa`` and rate (``EXPONENTIAL_CRITERION``). ``in_hypotheses``: True
    (gain conditions hold, bounding functions verified along the runs), None (conditions hold,
    bounding functions unverified) or False; only True can hold, and divergence counts against the
    claim only when the gain conditions hold."""
    violated = np.isfinite(_column(df, "envelope_violated_at"))
    meets = converged_mask(df) & envelope_tested(df) & ~violated
    return _convergence_verdict(df, stalled, claim, in_hypotheses, meets, EXPONENTIAL_CRITERION, envelope_rule=True)


def asymptotic_verdict(df: pd.DataFrame, stalled, claim: str = "asymptotic", in_hypotheses: bool | None = True
                       ) -> Verdict:
    """Theorem 3: uniform asymptotic convergence of ``e`` and ``theta_tilde`` to zero, judged by
    their reduction over the horizon (``ASYMPTOTIC_CRITERION``; ``in_hypotheses`` as for
    ``exponential_verdict``)."""
    ok = _status(df) == "ok"
    e_tol = np.maximum(ASYMPTOTIC_REDUCTION * df["e0"], E_ABS_TOL)
    meets = (
        ok
        & (df["e_final"] <= e_tol)
        & (df["theta_tilde_final"] <= ASYMPTOTIC_REDUCTION * df["theta_tilde0"])
    )
    return _convergence_verdict(df, stalled, claim, in_hypotheses, meets, ASYMPTOTIC_CRITERION, envelope_rule=False)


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
