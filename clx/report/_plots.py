"""Every figure clx draws (matplotlib ``Figure`` objects, no pyplot state: the caller's backend is
left alone).

- A results folder's own plots, ``write_plots(out, table, timeseries, config)``, written into
  ``DIR/plots/`` when the run's chunks are merged.
- The report's figures (``batch_rates``, ``batch_envelopes``, ``stack_floor``, ``semiglobal_map``,
  ``roa_map``), drawn from numbers ``clx.report._analysis`` prepared.
- ``roa_map``: the region of attraction, success per cell of ``(|e(0)|, |theta_tilde(0)|)`` with
  the cells whose 95 % lower bound clears the threshold shaded (``DIR/plots/roa.png`` at merge,
  per gain in the report's semi-global section).

Nothing here imports the runner: the pooled sweep envelopes read the store's histograms with
``clx.results._histograms.histogram_quantiles`` (a numpy leaf).
"""

from __future__ import annotations

import math
import pathlib

import numpy as np
from matplotlib.figure import Figure

from . import _verdicts as V
from . import _verdicts_region as VR
from ..results._histograms import histogram_quantiles
from ..results._files import atomic_write

PLOT_FILES = ("rates.png", "envelope_e.png", "envelope_theta_tilde.png", "envelope_y.png", "final_error.png")
SWEEP_PLOT = "success_map.png"
ROA_PLOT = "roa.png"
ROA_AXES = ("e0", "theta_tilde0")
ROA_MAX_PANELS = 6


def _subplots(*args, **kwargs):
    fig = Figure(figsize=kwargs.pop("figsize", None))
    return fig, fig.subplots(*args, **kwargs)


def _save(fig, path: pathlib.Path) -> None:
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight"))


def _finite(x) -> np.ndarray:
    x = np.asarray(x, float)
    return x[np.isfinite(x)]


def _hist(ax, values, label, color="C0"):
    v = _finite(values)
    if len(v) == 0:
        ax.text(0.5, 0.5, "no finite values", ha="center", va="center", transform=ax.transAxes)
    else:
        ax.hist(v, bins=min(60, max(10, int(np.sqrt(len(v))))), color=color, alpha=0.8)
        med, p95 = np.percentile(v, [50, 95])
        ax.axvline(med, color="k", lw=1, label=f"median {med:.3g}")
        ax.axvline(p95, color="k", lw=1, ls="--", label=f"95% {p95:.3g}")
        ax.legend(fontsize=7)
    ax.set_xlabel(label)
    ax.set_ylabel("samples")


def _col(table, name) -> np.ndarray:
    return table[name].to_numpy(float) if name in table else np.full(len(table), np.nan)


def rate_histograms(table, path, title=""):
    fig, axes = _subplots(2, 2, figsize=(9, 6.5))
    for ax, (values, label) in zip(axes.flat, [
            (_col(table, "decay_rate_e"), "decay-phase rate of |e| (1/s)"),
            (_col(table, "decay_rate_theta"), "decay-phase rate of |theta_tilde| (1/s)"),
            (_col(table, "decay_rate_y"), "decay-phase rate of |y| (1/s)"),
            (_col(table, "decay_rate_y") / _col(table, "rate_theorem"),
             "measured / theorem's rate of |y| (none: the theorem gives no rate)")]):
        _hist(ax, values, label)
    fig.suptitle(f"{title}: decay rates over {len(table)} samples")
    _save(fig, path)


def envelope(ds, var, path, label, title=""):
    fig, ax = _subplots(figsize=(7.5, 4.5))
    q = ds[var]
    t = ds["time"].values
    if "grid_point" in q.dims:
        # pooled over the sweep: quantiles of the summed histograms
        lo, hi = ds.attrs["hist_range_log10"]
        pooled = histogram_quantiles(ds[f"{var}_hist"].sum("grid_point").values, lo, hi)
        bands = {float(qq): pooled[i] for i, qq in enumerate(ds["quantile"].values)}
        if ds.sizes["grid_point"] <= 8:
            for g in range(ds.sizes["grid_point"]):
                ax.plot(t, q.sel(quantile=0.5).isel(grid_point=g).values, lw=0.8, alpha=0.7, label=f"grid point {g}")
    else:
        bands = {float(qq): q.sel(quantile=qq).values for qq in ds["quantile"].values}
    ax.fill_between(t, bands[0.05], bands[0.95], color="C0", alpha=0.18, label="5-95 %")
    ax.fill_between(t, bands[0.25], bands[0.75], color="C0", alpha=0.35, label="25-75 %")
    ax.plot(t, bands[0.5], color="C0", lw=2, label="median")
    ax.set_yscale("log")
    ax.set_xlabel("t (s)")
    ax.set_ylabel(label)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    ax.set_title(f"{title}: {label} over samples")
    _save(fig, path)


def final_errors(table, path, title=""):
    fig, axes = _subplots(1, 2, figsize=(10, 4))
    for ax, (col, label) in zip(axes, [("e_final", "log10 |e(t1)|"), ("theta_tilde_final", "log10 |theta_tilde(t1)|")]):
        v = _finite(table[col])
        _hist(ax, np.log10(v[v > 0]), label, color="C1")
    fig.suptitle(f"{title}: final errors (runs with status ok)")
    _save(fig, path)


def threshold_success_map(table, config, path, title=""):
    """Fraction of runs meeting the config's ``success`` thresholds (the ``success`` column) over
    the swept axes: a line for one axis, a heat map for two (further axes are averaged over)."""
    axes = config.grid_axes()
    shape = config.grid_shape
    frac = np.zeros(int(np.prod(shape)))
    by_point = table.groupby("grid_point")["success"].mean()
    frac[by_point.index.to_numpy()] = by_point.to_numpy()
    frac = frac.reshape(shape)

    def ticks(s):
        vals = [np.asarray(v) for v in s.params]
        if all(v.ndim == 0 for v in vals):
            return [float(v) for v in vals], True
        return [str(np.round(v, 4).tolist()) for v in vals], False

    fig, ax = _subplots(figsize=(7, 4.8))
    if len(axes) == 1:
        (path0, s0), = axes
        x, numeric = ticks(s0)
        xs = x if numeric else np.arange(len(x))
        ax.plot(xs, frac, "o-")
        if not numeric:
            ax.set_xticks(xs, x, rotation=30, fontsize=7)
        elif min(xs) > 0 and max(xs) / min(xs) > 20:
            ax.set_xscale("log")
        ax.set_xlabel(path0)
        ax.set_ylabel("success fraction")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(True, alpha=0.3)
    else:
        two = frac.reshape(shape[0], shape[1], -1).mean(-1)
        (p0, s0), (p1, s1) = axes[0], axes[1]
        x0, _ = ticks(s0)
        x1, _ = ticks(s1)
        im = ax.imshow(two, origin="lower", aspect="auto", vmin=0, vmax=1, cmap="viridis")
        ax.set_yticks(range(len(x0)), [f"{v:.3g}" if isinstance(v, float) else v for v in x0], fontsize=7)
        ax.set_xticks(range(len(x1)), [f"{v:.3g}" if isinstance(v, float) else v for v in x1], fontsize=7, rotation=30)
        ax.set_ylabel(p0)
        ax.set_xlabel(p1)
        for i in range(two.shape[0]):
            for j in range(two.shape[1]):
                ax.text(j, i, f"{two[i, j]:.2f}", ha="center", va="center", fontsize=7,
                        color="w" if two[i, j] < 0.6 else "k")
        fig.colorbar(im, ax=ax, label="success fraction")
        if len(axes) > 2:
            ax.set_title("averaged over " + ", ".join(p for p, _ in axes[2:]), fontsize=8)
    fig.suptitle(f"{title}: fraction meeting the config's success thresholds ({config.n_samples} samples per point)")
    _save(fig, path)


def roa_map(panels, path: pathlib.Path, title: str, x_label: str = "|e(0)|",
            y_label: str = "|theta_tilde(0)|") -> str:
    """Region of attraction, one panel per ``(label, cells)`` (``cells``: ``clx.report._verdicts_region.roa_cells``):
    every non-empty cell shows ``k/n``; cells whose lower confidence bound clears the threshold
    are shaded green, the others grey in proportion to their success fraction."""
    from matplotlib.patches import Patch, Rectangle

    fig, axes = _subplots(1, len(panels), figsize=(4.4 * len(panels), 3.9), squeeze=False)
    for ax, (label, cells) in zip(axes[0], panels):
        for c in cells[cells["n"] > 0].itertuples():
            face = ("tab:green", 0.75) if c.certified else ("0.45", 0.6 * c.fraction + 0.05)
            ax.add_patch(Rectangle((c.x_lo, c.y_lo), c.x_hi - c.x_lo, c.y_hi - c.y_lo, facecolor=face[0],
                                   alpha=face[1], edgecolor="k", lw=0.4))
            ax.text(0.5 * (c.x_lo + c.x_hi), 0.5 * (c.y_lo + c.y_hi), f"{c.k}/{c.n}", ha="center", va="center",
                    fontsize=6)
        ax.set_xlim(cells["x_lo"].min(), cells["x_hi"].max())
        ax.set_ylim(cells["y_lo"].min(), cells["y_hi"].max())
        ax.set_xlabel(x_label)
        ax.set_ylabel(y_label)
        ax.set_title(str(label), fontsize=8)
    fig.legend(handles=[Patch(color="tab:green", alpha=0.75, label=f"{V.CONFIDENCE_TEXT} lower bound >= "
                                                                         f"{V.HOLD_FRACTION:g}"),
                               Patch(color="0.45", alpha=0.4, label="not certified (shade: success fraction)")],
               fontsize=7, loc="lower center", ncol=2, bbox_to_anchor=(0.5, -0.04))
    fig.suptitle(title, fontsize=9)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    _save(fig, path)
    return path.name


def roa_panels(table, success_column: str = "success", x: str = ROA_AXES[0], y: str = ROA_AXES[1]) -> list:
    """``roa_map`` panels of a results table: one per grid point (at most ``ROA_MAX_PANELS``, the
    first ones), or one for a single batch; ``[]`` when the table lacks the two input columns."""
    if not {x, y, success_column} <= set(table.columns):
        return []
    groups = list(table.groupby("grid_point")) if "grid_point" in table.columns else [("all runs", table)]
    if any(VR.constant_axis(t[axis]) for _, t in groups for axis in (x, y)):
        return []  # no map over an axis that does not vary
    return [(f"grid point {g}" if "grid_point" in table.columns else g,
             VR.roa_cells(t[x].to_numpy(float), t[y].to_numpy(float), t[success_column].to_numpy(bool)))
            for g, t in groups[:ROA_MAX_PANELS]]


def write_plots(out, table, timeseries, config) -> list[pathlib.Path]:
    """Write every plot of a results folder; returns their paths."""
    plots = pathlib.Path(out) / "plots"
    plots.mkdir(parents=True, exist_ok=True)
    title = config.name
    rate_histograms(table, plots / "rates.png", title)
    envelope(timeseries, "e_norm", plots / "envelope_e.png", "|e|", title)
    envelope(timeseries, "theta_tilde_norm", plots / "envelope_theta_tilde.png", "|theta_tilde|", title)
    envelope(timeseries, "y_norm", plots / "envelope_y.png", "|y| (theorem's error vector)", title)
    final_errors(table, plots / "final_error.png", title)
    written = [plots / f for f in PLOT_FILES]
    if config.n_grid > 1:
        threshold_success_map(table, config, plots / SWEEP_PLOT, title)
        written.append(plots / SWEEP_PLOT)
    panels = roa_panels(table)
    if panels:
        roa_map(panels, plots / ROA_PLOT, f"{title}: config success rule per cell")
        written.append(plots / ROA_PLOT)
    return written


# ---- the report's figures ----------------------------------------------------------------------


def batch_rates(batches, path: pathlib.Path, title: str) -> str:
    """Histograms of the rates and of the final parameter error; ``batches``: ``(label, ok_rows)``."""
    fig, axes = _subplots(1, 4, figsize=(15, 3.4))
    for label, ok in batches:
        columns = (_col(ok, "decay_rate_e"), _col(ok, "decay_rate_theta"),
                   _col(ok, "decay_rate_y") / _col(ok, "rate_theorem"))
        for ax, values in zip(axes[:3], columns):
            v = _finite(values)
            if v.size:
                ax.hist(v, bins=40, histtype="step", label=label)
        v = np.log10(ok["theta_rel"].to_numpy(float).clip(1e-16))
        axes[3].hist(v[np.isfinite(v)], bins=40, histtype="step", label=label)
    for ax, t in zip(axes, ("decay-phase rate of |e| (1/s)", "decay-phase rate of |theta_tilde| (1/s)",
                            "measured / theorem's rate of |y| (1: as predicted)", "log10 |theta_tilde(t1)| / |theta|")):
        ax.set_title(t, fontsize=9)
        ax.set_ylabel("runs")
    for ax in axes[:2]:
        ax.axvline(0, color="k", lw=0.7)
    axes[2].axvline(1, color="k", lw=0.7)
    axes[3].axvline(math.log10(V.ZERO_TOL), color="g", lw=0.7, ls="--")
    axes[3].axvline(math.log10(V.FLOOR_TOL), color="r", lw=0.7, ls="--")
    if axes[0].get_legend_handles_labels()[0]:  # none when no batch has an ok run
        axes[0].legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path.name


def batch_envelopes(batches, path: pathlib.Path, title: str) -> str | None:
    """Median and 5-95 % bands of ``|e|``, ``|theta_tilde|``, ``|y|``; ``batches``: ``(label,
    timeseries)`` (the first grid point of a sweep); ``None`` when no batch has a time series."""
    with_ts = [(label, ds) for label, ds in batches if ds is not None]
    if not with_ts:
        return None
    fig, axes = _subplots(1, 3, figsize=(14, 3.4))
    for label, ds in with_ts:
        if "grid_point" in ds.dims:
            ds = ds.isel(grid_point=0)
        t = np.asarray(ds["time"], float)
        for ax, var in zip(axes, ("e_norm", "theta_tilde_norm", "y_norm")):
            med = np.asarray(ds[var].sel(quantile=0.5), float)
            lo = np.asarray(ds[var].sel(quantile=0.05), float)
            hi = np.asarray(ds[var].sel(quantile=0.95), float)
            (line,) = ax.semilogy(t, med, label=label)
            ax.fill_between(t, lo, hi, color=line.get_color(), alpha=0.15)
    for ax, var in zip(axes, ("|e|", "|theta_tilde|", "|y| (or |v|)")):
        ax.set_title(f"{var}: median, 5-95 % band", fontsize=9)
        ax.set_xlabel("t (s)")
    axes[0].legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path.name


def stack_floor(path: pathlib.Path, placement, k_theta_curves, by_radius, medians) -> str:
    """The floor against placement, ``k_theta`` and ``|e(0)|``, and fixed against refreshed stack.
    ``placement``: ``(label, theta_rel of ok runs)``; ``k_theta_curves``: ``(k_theta values, median,
    5 %, 95 %)``; ``by_radius``: ``(label, e0, theta_rel)``; ``medians``: ``(label, time, median
    |theta_tilde|)``."""
    fig, axes = _subplots(1, 4, figsize=(16, 3.6))
    ax = axes[0]
    for i, (_, v) in enumerate(placement):
        v = _finite(v)
        v = v[v > 0]
        if v.size:
            ax.boxplot(np.log10(v), positions=[i], widths=0.6)
    ax.set_xticks(range(len(placement)), [label for label, _ in placement], fontsize=7, rotation=20)
    ax.set_title("log10 |theta_tilde(t1)|/|theta| by placement", fontsize=9)
    ax = axes[1]
    for x, med, lo, hi in k_theta_curves:
        ax.loglog(x, med, "o-", label="median")
        ax.fill_between(x, lo, hi, alpha=0.2)
    ax.set_xlabel("k_theta")
    ax.set_title("|theta_tilde(t1)|/|theta| against k_theta", fontsize=9)
    ax = axes[2]
    for label, e0, rel in by_radius:
        ax.semilogy(e0, rel, ".", ms=3, alpha=0.5, label=label)
    ax.set_xlabel("|e(0)| (rad)")
    ax.set_title("|theta_tilde(t1)|/|theta| against |e(0)|", fontsize=9)
    ax = axes[3]
    for label, t, med in medians:
        ax.semilogy(t, med, label=label)
    ax.set_xlabel("t (s)")
    ax.set_title("median |theta_tilde|: fixed vs refreshed", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path.name


def semiglobal_map(success, gain_labels, radius_labels, gain_name, path: pathlib.Path, title: str) -> str:
    """Heat map of the semi-global success fraction, rows ``|e(0)|`` bins, columns gains."""
    success = np.asarray(success, float)
    fig, ax = _subplots(figsize=(5, 3.6))
    im = ax.imshow(success, origin="lower", aspect="auto", vmin=0, vmax=1, cmap="RdYlGn")
    ax.set_xticks(range(len(gain_labels)), gain_labels)
    ax.set_yticks(range(len(radius_labels)), radius_labels)
    ax.set_xlabel(str(gain_name))
    ax.set_ylabel("|e(0)| bin (rad)")
    for i in range(success.shape[0]):
        for j in range(success.shape[1]):
            if np.isfinite(success[i, j]):
                ax.text(j, i, f"{100 * success[i, j]:.0f}", ha="center", va="center", fontsize=7)
    fig.colorbar(im, ax=ax, label="success fraction")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path.name


def robustness_curves(table, level: str, path: pathlib.Path, title: str) -> str:
    """Medians of ``|e(t1)|``, ``|theta_tilde(t1)|/|theta|`` and ``|theta_hat(t1) - theta*|``
    against one input's level, a line per batch (``table``: ``clx.report._robustness.robustness_rows``).
    The level axis is symlog so that level 0 (the exact loop) is shown."""
    fig, axes = _subplots(1, 3, figsize=(13, 3.4))
    levels = table["level"].to_numpy(float)
    positive = levels[levels > 0]
    for label, g in table.groupby("label", sort=False):
        for ax, col in zip(axes, ("e_final", "theta_rel", "theta_star_error")):
            ax.plot(g["level"], g[col].clip(lower=1e-16), marker="o", label=label)
    for ax, t in zip(axes, ("median |e(t1)|", "median |theta_tilde(t1)| / |theta|", "median |theta_hat(t1) - theta*|")):
        ax.set_title(t, fontsize=9)
        ax.set_yscale("log")
        if positive.size:
            ax.set_xscale("symlog", linthresh=float(positive.min()))
            ax.set_xlim(-0.2 * float(positive.min()), 1.5 * float(positive.max()))
        ax.set_xlabel(level)
    axes[0].legend(fontsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    _save(fig, path)
    return path.name
