"""The proof's Lyapunov step in the report: for each folder that recorded it (``output.lyapunov``),
how many runs break ``dV/dt <= bound`` once the stack is complete, when, and which term of
``dV/dt`` is the largest there; a figure of ``V``'s derivative and its terms along a kept run.

Everything is read from the store: the columns ``vdot_bound_violated_at`` / ``vdot_breaking_term``
of the summary, the ``lyapunov`` series of ``trajectories.nc`` (its ``term`` coordinate names the
series) and the rule text recorded in the manifest."""

from __future__ import annotations

import numpy as np

from ..stats import fraction_ci
from ._text import Writer, fmt, md_table, pct_interval

VIOLATED_AT, BREAKING_TERM = "vdot_bound_violated_at", "vdot_breaking_term"
SERIES_HEAD = ("V", "vdot", "vdot_bound")  # then the law's terms, in the recorded order


def lyapunov_folders(folders) -> list:
    return [f for f in folders if VIOLATED_AT in f.df.columns]


def term_names(folder) -> list[str] | None:
    """The law's terms of ``dV/dt`` in the recorded order (``None``: no kept series)."""
    traj = folder.traj
    if traj is None or "lyapunov" not in traj:
        return None
    return [str(t) for t in traj["term"].values][len(SERIES_HEAD):]


def lyapunov_rows(folder) -> dict:
    """Runs with a bound, violations with their confidence interval, the first violation's median
    time and the count of each breaking term."""
    df = folder.df[folder.df["status"].astype(str) == "ok"]
    has_bound = np.isfinite(df["rate_theorem"].to_numpy(float)) if "rate_theorem" in df else np.ones(len(df), bool)
    df = df[has_bound]
    at = df[VIOLATED_AT].to_numpy(float)
    violated = np.isfinite(at)
    names = term_names(folder)
    breaking = df[BREAKING_TERM].to_numpy(int)[violated]
    counts = {}
    for k in breaking:
        name = names[k] if names is not None and 0 <= k < len(names) else f"term {k}"
        counts[name] = counts.get(name, 0) + 1
    return dict(n=len(df), violated=fraction_ci(violated) if len(df) else None, k=int(violated.sum()),
                median_at=float(np.median(at[violated])) if violated.any() else float("nan"), counts=counts)


def plot_terms(folder, path) -> bool:
    """``dV/dt``, the proof's bound and each term along the first kept run (symlog axis)."""
    names = term_names(folder)
    if names is None:
        return False
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    series = folder.traj["lyapunov"].isel(sample=0).values
    t = folder.traj["time"].values
    fig, ax = plt.subplots(figsize=(7.5, 4.0))
    ax.plot(t, series[:, 1], "k", lw=2, label="dV/dt")
    ax.plot(t, series[:, 2], "k--", lw=1.5, label="proof's bound -gamma |y|^2")
    for j, name in enumerate(names):
        ax.plot(t, series[:, len(SERIES_HEAD) + j], lw=1, label=name)
    ax.set_yscale("symlog", linthresh=1e-6)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("terms of dV/dt")
    ax.legend(fontsize=7, ncol=2)
    ax.set_title(f"{folder.label}: sample {int(folder.traj['sample'].values[0])}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def lyapunov_section(rep: Writer) -> None:
    folders = lyapunov_folders(rep.folders)
    if not folders:
        return
    rule = folders[0].manifest.get("rules", {}).get("lyapunov", "")
    rep.w("## Lyapunov evidence", "", rule, "")
    rows = []
    for f in folders:
        r = lyapunov_rows(f)
        if not r["n"]:
            rows.append([f.label, 0, "no run with a bound (the theorem's gamma <= 0 at these gains)", "", ""])
            continue
        v = r["violated"]
        terms = ", ".join(f"{name} {count}" for name, count in sorted(r["counts"].items(), key=lambda x: -x[1]))
        rows.append([f.label, r["n"], f"{r['k']} ({pct_interval(v['fraction'], v['ci_lo'], v['ci_hi'])})",
                     fmt(r["median_at"]), terms or "-"])
    rep.w(md_table(["batch", "runs with a bound", "dV/dt > bound after the stack completes", "median first t (s)",
                    "largest term there (runs)"], rows), "")
    for f in folders:
        name = f"lyapunov_{f.path.name}.png"
        if plot_terms(f, rep.figdir / name):
            rep.fig(name, f"{f.label}: dV/dt, the proof's bound and the terms of dV/dt along a kept run")
