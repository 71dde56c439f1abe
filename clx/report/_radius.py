"""The semi-global verdict on the measured radius ``R*(gain)`` (issue 27): one home of the rule,
its figure and its section, read from a radius-search folder's ``search.json`` (never simulated).

Each gain's ``R*`` comes with its bracket ``[lo, hi]`` (``clx.stats.search_radius``: certified at
``lo``, not certified at ``hi``; ``hi = inf`` when the search passed at its largest radius).

**grows** (the claim holds in the tested range): with the gains in increasing order, every step
up raises the radius with non-overlapping brackets, ``lo(g_{i+1}) > hi(g_i)`` (a censored bracket
``[r_max, inf)`` counts as above any finite one, and two censored brackets as a tie, so a range in
which every gain passes at ``r_max`` is not growth: the search saw no edge).
**saturates** (it fails): the two largest gains' brackets overlap or the radius falls,
``lo(g_last) <= hi(g_prev)``, with a finite edge seen at the largest gain (not censored): more gain
no longer buys radius. Otherwise **inconclusive** (fewer than two gains, no edge seen, or growth
at the top but not below). A different ``R*`` series gives the other verdict: the rule is tested
both ways on synthetic series (``tests/test_radius_verdict.py``).
"""

from __future__ import annotations

import json
import math
import pathlib

import numpy as np

from ._plots import _save, _subplots
from ._verdicts import CONFIDENCE_TEXT, FAILS, HOLDS, INCONCLUSIVE, Verdict

SEARCH_FILE = "search.json"
RADIUS_PLOT = "radius.png"
RADIUS_CRITERION = (
    "Decided before the runs. Per gain, the radius search (doubling, then bisection; each probe "
    "`n` shell runs at one `|e(0)|`, passing when the Clopper-Pearson lower bound of the attraction "
    "fraction clears the threshold) gives `R*` in a bracket `[lo, hi]`. **holds** (R* grows): every "
    "step up in gain gives `lo(next) > hi(previous)` (non-overlapping brackets). **fails** (R* "
    "saturates): the two largest gains' brackets overlap or fall, with an edge seen at the largest "
    "gain. Otherwise **inconclusive**, and always when at some gain's edge probe no run that missed diverged or "
    "stalled outside the ball (runs still converging at t1, or stopped by the solver's step limit, set an edge of "
    "the experiment, not of the region), or when the search did not finish.")


def _hi(p) -> float:
    return math.inf if p.get("hi") is None else float(p["hi"])


def _above(upper, lower) -> bool:
    """``upper``'s bracket lies strictly above ``lower``'s (two censored brackets tie)."""
    if upper["censored"] and lower["censored"]:
        return False
    return float(upper["lo"]) > _hi(lower)


def attraction_lost(kinds: dict[str, int] | None) -> bool:
    """Whether the misses behind the edges include a loss of attraction: a run that diverged or
    stalled outside the ball. Runs stopped by the solver's step limit or still converging at ``t1``
    (``late``) set an edge of the experiment (its solver, its horizon), not of the region.
    ``None`` (the kinds were not recorded): assumed lost."""
    return kinds is None or kinds.get("diverged", 0) + kinds.get("stalled", 0) > 0


def radius_verdict(points: list[dict], claim: str = "semiglobal_radius") -> Verdict:
    """The verdict on ``points`` (``{gain, lo, hi, censored}`` per gain; ``hi`` None when censored;
    optionally ``edge_kinds``: ``failure_kinds`` of the runs at the gain's edge probe ``hi``). An edge
    made only of late or out-of-steps runs decides nothing (``attraction_lost``): the verdict is then
    inconclusive, whatever the brackets."""
    pts = sorted((p for p in points if p.get("gain") is not None), key=lambda p: float(np.max(p["gain"])))
    nums = dict(radius={str(p["gain"]): [float(p["lo"]), None if p.get("hi") is None else float(p["hi"])]
                        for p in pts})
    if len(pts) < 2:
        return Verdict(claim, INCONCLUSIVE, "fewer than two gains searched", RADIUS_CRITERION, nums)

    def text(p):
        return f"{p['gain']}: [{float(p['lo']):.3g}, {'inf' if p.get('hi') is None else format(float(p['hi']), '.3g')}]"

    series = "; ".join(text(p) for p in pts)
    if any(not p.get("complete", True) for p in pts):
        return Verdict(claim, INCONCLUSIVE, f"the search did not finish every gain ({series})", RADIUS_CRITERION, nums)
    unlost = [p for p in pts if not p["censored"] and not attraction_lost(p.get("edge_kinds"))]
    if unlost:
        late = sum(p["edge_kinds"].get("late", 0) for p in unlost)
        steps = sum(p["edge_kinds"].get("max_steps", 0) for p in unlost)
        return Verdict(claim, INCONCLUSIVE, f"the edges at {', '.join(str(p['gain']) for p in unlost)} are not losses "
                       f"of attraction: of the runs that missed there, {late} were still converging at t1 and {steps} "
                       f"hit the solver's step limit, none diverged or stalled (a longer t1 or another solver moves "
                       f"these edges; {series})", RADIUS_CRITERION, nums)
    steps = [_above(b, a) for a, b in zip(pts[:-1], pts[1:])]
    if all(steps):
        return Verdict(claim, HOLDS, f"R* grows with non-overlapping brackets at every step ({series})",
                       RADIUS_CRITERION, nums)
    prev, last = pts[-2], pts[-1]
    if not last["censored"] and float(last["lo"]) <= _hi(prev):
        return Verdict(claim, FAILS, f"R* saturates: the two largest gains' brackets overlap or fall ({series})",
                       RADIUS_CRITERION, nums)
    why = "no edge seen at the largest gain" if last["censored"] else "R* grows at the top but not at every step"
    return Verdict(claim, INCONCLUSIVE, f"{why} ({series})", RADIUS_CRITERION, nums)


def edge_kinds(runs, point: dict, ball: float, criterion: str = "attracted") -> dict[str, int] | None:
    """``failure_kinds`` of the runs of ``point``'s grid point at its edge probe (``radius == hi``);
    ``None`` for a censored point (no edge)."""
    if point.get("hi") is None:
        return None
    at = runs[(runs["grid_point"] == point["grid_point"]) & (runs["radius"] == float(point["hi"]))]
    return failure_kinds(at.assign(ball=ball), criterion)


def failure_kinds(runs, criterion: str = "attracted") -> dict[str, int]:
    """The runs that were not attracted, by kind: ``failed`` (status not ok: diverged, out of steps),
    ``late`` (ok and ``|e(t1)| <= ball``: converging, but not inside the ball from ``settle_time`` on)
    and ``stalled`` (ok, still outside the ball at ``t1``). ``late`` marks an edge set by the time
    budget ``t1``, not a loss of attraction."""
    bad = runs[~runs[criterion].astype(bool)]
    status = bad["status"].astype(str)
    ok = status == "ok"
    return dict(failed=int((~ok).sum()), diverged=int((status == "diverged").sum()),
                max_steps=int((status == "max_steps").sum()), late=int((ok & (bad["e_final"] <= bad["ball"])).sum()),
                stalled=int((ok & ~(bad["e_final"] <= bad["ball"])).sum()))


def read_search(folder) -> dict:
    """A radius-search folder's ``search.json``."""
    return {**json.loads((pathlib.Path(folder) / SEARCH_FILE).read_text()), "folder": str(folder)}


def radius_figure(docs: list[dict], path: pathlib.Path) -> str:
    """``R*`` against the gain per law (one panel each): the bracket as an error bar (an arrow for a
    censored search), the theorem's predicted radius beside it."""
    fig, axes = _subplots(1, len(docs), figsize=(4.6 * len(docs), 3.6), squeeze=False)
    for ax, doc in zip(axes[0], docs):
        pts = sorted(doc["points"], key=lambda p: float(np.max(p["gain"])))
        g = np.array([float(np.max(p["gain"])) for p in pts])
        lo = np.array([float(p["lo"]) for p in pts])
        hi = np.array([doc["r_max"] * 1.3 if p.get("hi") is None else float(p["hi"]) for p in pts])
        ax.errorbar(g, lo, yerr=[np.zeros_like(lo), hi - lo], fmt="o", capsize=3, label="measured R* [lo, hi]")
        cens = np.array([p["censored"] for p in pts])
        if cens.any():
            ax.plot(g[cens], hi[cens], "^", color="tab:blue", label="censored at r_max")
        pred = np.array([np.nan if p.get("predicted_radius") is None else p["predicted_radius"] for p in pts])
        unb = np.array([p.get("predicted_unbounded", False) for p in pts])
        ax.plot(g, np.where(unb, np.nan, pred), "s", mfc="none", color="tab:red", label="theorem's radius")
        if unb.any():
            ax.plot(g[unb], np.full(unb.sum(), doc["r_max"] * 1.3), "s", color="tab:red", label="theorem: unbounded")
        ax.axhline(doc["r_max"], ls=":", color="0.5", lw=0.8, label="r_max (largest probe)")
        ax.set_xscale("log")
        ax.set_xticks(g, [f"{v:g}" for v in g])
        ax.minorticks_off()
        ax.set_ylim(bottom=0)
        ax.set_xlabel(f"gain {doc['gain_name']}")
        ax.set_ylabel("|e(0)| radius (rad)")
        ax.set_title(f"{doc['name']} ({doc['theorem']})", fontsize=8)
        ax.legend(fontsize=6)
    fig.suptitle(f"R* per gain: {doc['runs_per_probe']} runs per probe, pass = {CONFIDENCE_TEXT} lower bound >= "
                 f"{doc['threshold']:g}", fontsize=8)
    _save(fig, path)
    return path.name


def radius_section(folders, figure_path: pathlib.Path | None = None) -> str:
    """Markdown: per search folder, the table of ``R*`` with its bracket and the predicted radius,
    the probes' counts, the verdict; the figure when ``figure_path`` is given."""
    docs = [read_search(f) for f in folders]
    lines = ["## The semi-global region measured to its edge", "", RADIUS_CRITERION, ""]
    for doc in docs:
        kinds = None
        points = [dict(p, complete=doc.get("complete", True)) for p in doc["points"]]
        runs_file = pathlib.Path(doc["folder"]) / "runs.parquet"
        if runs_file.exists() and doc.get("ball") is not None:
            import pandas as pd

            runs = pd.read_parquet(runs_file)
            criterion = doc.get("criterion", "attracted")
            kinds = failure_kinds(runs.assign(ball=doc["ball"]), criterion)
            points = [dict(p, edge_kinds=edge_kinds(runs, p, doc["ball"], criterion)) for p in points]
        v = radius_verdict(points)
        limit = doc.get("torque_limit")
        lines += [f"### {doc['name']} ({doc['theorem']}, gain {doc['gain_name']})", "",
                  f"Criterion `{doc['criterion']}` (ball {doc.get('ball')} rad from t = {doc.get('settle_time')} s of "
                  f"t1 = {doc['t1']} s), {doc['runs_per_probe']} runs per probe, torque limit "
                  f"{'none' if limit is None else limit}; wall {doc['wall_s']:.0f} s (compile {doc['compile_s']:.0f} s).",
                  "", "| gain | R* (lo) | hi | probes (radius: k/n) | theorem's radius |", "|---|---|---|---|---|"]
        for p in sorted(doc["points"], key=lambda p: float(np.max(p["gain"]))):
            probes = ", ".join(f"{q['radius']:.3g}: {q['k']}/{q['n']}" for q in p["probes"])
            pred = ("unbounded" if p.get("predicted_unbounded") else "n/a (not a paper law)"
                    if p.get("predicted_radius") is None or math.isnan(p["predicted_radius"])
                    else f"{p['predicted_radius']:.3g}")
            hi = "inf (censored)" if p.get("hi") is None else f"{p['hi']:.3g}"
            lines.append(f"| {p['gain']} | {p['lo']:.3g} | {hi} | {probes} | {pred} |")
        if kinds is not None:
            lines += ["", f"Runs not attracted, over all probes: {kinds['diverged']} diverged, {kinds['max_steps']} "
                          f"out of steps, "
                          f"{kinds['late']} late (ok and |e(t1)| <= ball: converging, outside the ball after "
                          f"t = {doc.get('settle_time')} s), {kinds['stalled']} stalled (outside the ball at t1)."]
        lines += ["", v.line(), ""]
    if figure_path is not None and docs:
        lines += [f"![R* against gain]({radius_figure(docs, pathlib.Path(figure_path))})", ""]
    return "\n".join(lines)
