"""The semi-global claim and the region of attraction, on the vocabulary of ``clx.report._verdicts``.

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

import numpy as np
import pandas as pd

from ..stats._confidence import binomial_ci, certified_radius, roa_grid
from ._verdicts import (ASYMPTOTIC_REDUCTION, CI_TEXT, CONFIDENCE, CONFIDENCE_TEXT, E_ABS_TOL, FAIL_FRACTION, FAILS,
                        HOLD_FRACTION, HOLDS, INCONCLUSIVE, Verdict, _BOUNDS, _status, below, clears)

RADIUS_RULE = "bins"  # clx.stats.certified_radius: every |e(0)| shell must clear on its own


def semiglobal_success_mask(df: pd.DataFrame) -> pd.Series:
    """The semi-global claim's per-run success (``SEMIGLOBAL_CRITERION``): ok, tracking error
    reduced to ``max(1e-2 |e(0)|, 1e-4)`` with a decreasing trend (``rate_e > 0``). Not the
    ``success`` column of ``summary.parquet``, which is the config's absolute thresholds."""
    ok = _status(df) == "ok"
    e_tol = np.maximum(ASYMPTOTIC_REDUCTION * df["e0"], E_ABS_TOL)
    return ok & (df["e_final"] <= e_tol) & (df["rate_e"] > 0)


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


def constant_axis(values) -> bool:
    """Whether a map axis does not vary: its finite values span at most ``1e-9`` of their size
    (e.g. ``|theta_tilde(0)|`` with ``theta_hat0 = 0`` and a fixed plant)."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    return v.size == 0 or float(np.ptp(v)) <= 1e-9 * max(1.0, float(np.max(np.abs(v))))


def roa_cells(x, y, success, bins=6) -> pd.DataFrame:
    """Region-of-attraction cells of two per-run inputs (``clx.stats.roa_grid``): a cell is
    certified when its success fraction clears ``HOLD_FRACTION`` at ``CONFIDENCE``. A constant
    axis is refused (``ValueError``): a 2-D map over it is a line drawn as an area."""
    for name, values in (("x", x), ("y", y)):
        if constant_axis(values):
            raise ValueError(f"the map's {name} axis is constant: a 2-D map needs two axes that vary "
                             "(sample theta_hat0 on shells, sampling.shell.theta_tilde0, to vary |theta_tilde(0)|)")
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
