"""The report's words: what each claim of the paper states, how numbers and gain conditions are
written, Markdown tables, and the ``Writer`` that collects the report's lines and verdicts."""

from __future__ import annotations

import math
import pathlib

import numpy as np

from . import _verdicts as V
from ._analysis import ConditionCheck

CLAIMS = {
    "thm1": dict(
        title="Theorem 1: exponential convergence, full-state law (FSFB, gradient + CL)",
        paper=(
            "Provided `v_r` is designed as in (vr) with `k_n1 >> 1/(4 min(alpha lambda_min(K_p), lambda_min(K_r)))` "
            "(kn01) and `k_n2 >> 1/(4 k_theta lambda_)` (kn02), the law (controlInput)+(thetaCap) \"ensures global "
            "exponential tracking and exponential convergence of the estimation error\": "
            "`|y(t)| <= sqrt(lambda2/lambda1) |y(0)| exp(-gamma t / lambda2)` (th01), `y = (e, r, theta_tilde)`. "
            "The remark after the proof calls the result semi-global (the gains depend on the initial errors)."
        ),
        kind="exponential",
    ),
    "thm2": dict(
        title="Theorem 2: exponential convergence, output feedback, gradient + CL",
        paper=(
            "With `k`, `K_s` from (gradGains0)/(gradGains), `k_n2` satisfying (kn02) and `k_n3 >> 1/(4 min(alpha1, "
            "alpha2, alpha3))` (kn03), the velocity-free law ensures \"exponential convergence of the tracking error "
            "and on-line parameter estimation\": `|v(t)| <= sqrt(lambda4/lambda3) |v(0)| exp(-gamma1 t / lambda4)` "
            "(th02), `v = (e, e_f, eta, theta_tilde)`."
        ),
        kind="exponential",
    ),
    "thm3": dict(
        title="Theorem 3: uniform asymptotic convergence, output feedback, composite (least squares) + CL",
        paper=(
            "With `k`, `K_s` from (compGains0)/(compGains) and `k_n4 >> 1/2` (kn04), the composite law ensures "
            "\"global uniform asymptotic stability and convergence of the signals e(t) and theta_tilde(t) to origin\"."
        ),
        kind="asymptotic",
    ),
}
STACK_PAPER = (
    "Remark before Section 3.1: since the stack uses desired states, the entries `Y_i = Y_df(t_i)` (aha01) \"can be "
    "calculated and selected off-line to ensure lambda_min{sum Y_i^T Y_i} >= lambda_ > 0 ... removing the initial "
    "excitation requirement\". The proofs bound the frozen stack residuals by the current tracking error, "
    "`|sum Y_i^T Omega_i| <= lambda_d N rho1_bar |r(t)|` (boundYdfS). SPEC section 5 asks whether `theta_tilde` "
    "really reaches zero or settles at a floor, and how that floor depends on the instants, initial errors and gains."
)
SEMIGLOBAL_PAPER = (
    "Remark after the proof of Theorem 1: the bound of `Omega` has quadratic terms, so \"the corresponding controller "
    "gains would depend on the initial values ... (e(0) and r(0)). This type of stability results are referred as "
    "semi-global\". Claimed: for any initial-error radius, large enough damping / feedback gains give convergence."
)


GAIN_SYMBOLS = {"kn1": "k_n1", "kn2": "k_n2", "k": "k", "ks": "K_s"}


def fmt(x, spec=".3g") -> str:
    if x is None:
        return "-"
    if isinstance(x, (bool, np.bool_)):
        return "yes" if x else "no"
    try:
        xf = float(x)
    except (TypeError, ValueError):
        return str(x)
    if not math.isfinite(xf):
        return "-"
    return format(xf, spec)


def pct(x) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{100 * x:.1f} %"


def pct_ci(stats: dict, key: str) -> str:
    """``stats[key]`` as ``"95.0 % [90.1, 98.0]"`` with its 95 % interval (``stats["ci"][key]``)."""
    ci = (stats.get("ci") or {}).get(key)
    if not ci or not ci["n"]:
        return pct(stats.get(key))
    return pct_interval(ci["fraction"], ci["ci_lo"], ci["ci_hi"])


def pct_interval(fraction, lo, hi) -> str:
    return f"{100 * fraction:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]"


def quantile_cell(row) -> str:
    """A quantile with its order-statistic interval, ``"0.31 [0.28, 0.35]"`` (``-`` when too few runs)."""
    est = fmt(row["estimate"])
    return est if not np.isfinite(row["ci_lo"]) else f"{est} [{fmt(row['ci_lo'])}, {fmt(row['ci_hi'])}]"


def _cell(v) -> str:
    return str(v).replace("|", "\\|").replace("\n", " ")


def md_table(headers, rows) -> str:
    lines = ["| " + " | ".join(map(_cell, headers)) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(_cell(v) for v in r) + " |")
    return "\n".join(lines)


def _requirement(c: dict, verb: str = "needs ") -> str:
    symbol = GAIN_SYMBOLS.get(c["gain"], c["gain"])
    return f"({c['name']}) {verb}{symbol} {c['relation']} {fmt(c['bound'])} (config: {c['value']:g})"


def conditions_text(check: ConditionCheck) -> str:
    """The recorded gain conditions of a batch, as a sentence."""
    if check.satisfied is None:
        return "not one of the paper's laws (no gain conditions)"
    facts = check.shown
    conds = facts["conditions"]
    where = (f"grid point {facts['grid_index']} of {check.n_grid} ({check.n_satisfied} satisfy them): "
             if check.n_grid > 1 else "")
    if any(c["bound"] is None for c in conds):
        return (f"{where}k_theta = {facts['gains'].get('k_theta', math.nan):g}, lambda_min = {facts['lambda_min']:.3g}"
                + (f", |z(0)| bound {fmt(facts.get('z_bound'))}" if facts.get("theorem") != "thm1" else "")
                + ": (kn02) cannot hold" + ("" if facts.get("theorem") == "thm1" else " or no |z(0)| bound"))
    if facts.get("theorem") == "thm1":
        return where + "; ".join(_requirement(c) for c in conds) + "; the paper asks for `>>`"
    return (f"{where}with bounding functions rho3 = rho4 = 1 + |z| at |z(0)| <= {facts['z_bound']:.3g} and the damping "
            "gains at their bare lower bounds, "
            + " and ".join(_requirement(c, "needs " if i == 0 else "") for i, c in enumerate(conds)))


class Writer:
    """The report being written: its Markdown lines, figure folder and verdicts so far."""

    def __init__(self, folders, out: pathlib.Path):
        self.folders = folders
        self.out = out
        self.figdir = out.parent / "figures"
        self.figdir.mkdir(parents=True, exist_ok=True)
        self.lines: list[str] = []
        self.verdicts: list[tuple[str, V.Verdict]] = []
        self.summary_at = 0

    def w(self, *lines):
        self.lines.extend(lines)

    def fig(self, name: str | None, caption: str):
        if name:
            self.w(f"![{caption}](figures/{name})", "")

    def rel(self, p: pathlib.Path) -> str:
        try:
            return str(p.resolve().relative_to(self.out.parent.resolve()))
        except ValueError:
            return str(p)

    def by(self, experiment, claim=None):
        return [f for f in self.folders if f.experiment == experiment and (claim is None or f.claim == claim)]

    def verdict(self, title: str, v: V.Verdict):
        self.verdicts.append((title, v))
        self.w(v.line(), "")


# clx.SOLVERS' Rosenbrock names (the whole loop's Jacobian each step: no gain makes them stall);
# a test checks them against clx.SOLVERS, which this module may not import (the report reads the store only)
STALL_FREE_SOLVERS = ("rodas5", "rodas5p")


FEW_STEPS = 1000  # a max_steps below this stops runs that are not stiff at all (the default is 100000)
NEAR_SINGULAR = 1e6  # m2 / m1 of M(q): beyond this the plant itself, not the gains, makes the loop stiff


def stalled_inertia_ratio(table) -> float | None:
    """The largest ``m2 / m1`` (bounds of ``M(q)``'s eigenvalues) of the runs with status
    ``max_steps`` (None: no such runs, or the table has no m1/m2)."""
    if not {"status", "m1", "m2"} <= set(table.columns):
        return None
    stalled = table[table["status"] == "max_steps"]
    if not len(stalled):
        return None
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = stalled["m2"].to_numpy(float) / stalled["m1"].to_numpy(float)
    return float(np.nanmax(np.where(ratio > 0, ratio, np.inf))) if ratio.size else None


def max_steps_advice(method: str, max_steps: int | None = None, inertia_ratio: float | None = None) -> str:
    """What to try for runs that stopped at ``max_steps`` on the solver named ``method``: the one
    text that ``clx run``'s summary and the report print. It names what the evidence supports: a
    step limit too small for any run, a nearly singular inertia matrix (``inertia_ratio``: the
    stalled runs' largest m2/m1), and otherwise stiffness from the gains."""
    if max_steps is not None and max_steps < FEW_STEPS:
        return (f"`solver.max_steps` = {max_steps} is too few steps for most runs (the default is 100000): raise it "
                "before reading anything into these runs")
    if inertia_ratio is not None and inertia_ratio > NEAR_SINGULAR:
        return (f"the plant's inertia matrix is nearly singular in these runs (m2/m1 up to {inertia_ratio:.3g}), so "
                "the plant itself is stiff whatever the gains: check the plant and its sampled `theta` range; "
                "`solver: {method: rodas5}` integrates such a loop at a cost")
    if method in STALL_FREE_SOLVERS:
        return (f"`{method}` is already the solver for stiff loops: raise `solver.max_steps`, or look at those runs "
                "(a loop that grows without crossing `solver.divergence_bound`)")
    return (f"a loop made stiff by its gains (large damping gains such as k_n1, k_n2 inside (kn01)/(kn02)) stalls "
            f"`{method}`; `solver: {{method: rodas5}}` (`--set solver.method=rodas5`) takes the whole loop's Jacobian "
            "each step and does not stall there (docs/controllers.md, \"Opting into the stiffness-aware solver\"); "
            "if the loop is not stiff, raise `solver.max_steps`")
