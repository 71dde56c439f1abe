"""Streamed time-series histograms: each sample's ``log10 |signal|`` binned on device, counted per
chunk and grid point on the host, summed over chunks at merge, and read back as quantile bands."""

from __future__ import annotations

import numpy as np

SIGNALS = ("e_norm", "theta_tilde_norm", "y_norm")
QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)


def count_bins(bins: np.ndarray, grid_index: np.ndarray, bin_count: int):
    """Counts per (grid point, signal, time, bin) of per-sample bin indices ``bins`` (S, signal,
    time) whose grid points are ``grid_index`` (S,). Returns ``points`` (the grid points present),
    ``counts`` and ``missing`` (samples without a value, per grid point, signal and time)."""
    points = np.unique(grid_index)
    _, signals, times = bins.shape
    counts = np.zeros((len(points), signals, times, bin_count), np.int32)
    missing = np.zeros((len(points), signals, times), np.int32)
    local = np.searchsorted(points, grid_index)
    gi = np.broadcast_to(local[:, None, None], bins.shape)
    si = np.broadcast_to(np.arange(signals)[None, :, None], bins.shape)
    ti = np.broadcast_to(np.arange(times)[None, None, :], bins.shape)
    ok = bins >= 0
    np.add.at(counts, (gi[ok], si[ok], ti[ok], bins[ok]), 1)
    np.add.at(missing, (gi[~ok], si[~ok], ti[~ok]), 1)
    return points, counts, missing


def histogram_quantiles(counts: np.ndarray, lo: float, hi: float, quantiles=QUANTILES) -> np.ndarray:
    """Quantiles of ``10**x`` from counts of ``x`` in equal bins over ``[lo, hi]`` (last axis);
    linear within a bin. Returns shape ``(len(quantiles),) + counts.shape[:-1]``; NaN where empty."""
    counts = np.asarray(counts, float)
    nb = counts.shape[-1]
    width = (hi - lo) / nb
    total = counts.sum(-1)
    cum = np.cumsum(counts, -1)
    out = np.full((len(quantiles),) + counts.shape[:-1], np.nan)
    for qi, q in enumerate(quantiles):
        target = q * total
        k = np.argmax(cum >= target[..., None] - 1e-9 * np.maximum(total[..., None], 1), axis=-1)
        inbin = np.take_along_axis(counts, k[..., None], -1)[..., 0]
        before = np.take_along_axis(cum, k[..., None], -1)[..., 0] - inbin
        frac = np.where(inbin > 0, (target - before) / np.where(inbin > 0, inbin, 1), 0.5)
        x = lo + (k + np.clip(frac, 0, 1)) * width
        out[qi] = np.where(total > 0, 10.0**x, np.nan)
    return out
