"""Merging: every chunk file of a folder into summary.parquet, timeseries.nc, trajectories.nc, the
plots and manifest.json (each written atomically), and ``load`` to read a merged folder back."""

from __future__ import annotations

import dataclasses
import json
import pathlib

import numpy as np
import pandas as pd
import dask
import xarray as xr

from ..report._plots import write_plots
from ..results._histograms import QUANTILES, SIGNALS, histogram_quantiles
from ._manifest import build_manifest
from ._measure import lyapunov_series_names
from ._recorded import recorded_config
from ._schema import ExperimentConfig
from ..results._files import atomic_write_bytes, atomic_write_text, read_record, reading
from ..results._store import chunk_path, done_chunks, read_summary, remove_stale_temporaries, write_summary


def _summed_histograms(plan):
    cfg, out = plan.config, pathlib.Path(plan.out)
    G, T, nb = cfg.n_grid, len(plan.ts), cfg.output.hist_bins
    counts = np.zeros((G, len(SIGNALS), T, nb), np.int64)
    nmiss = np.zeros((G, len(SIGNALS), T), np.int64)
    trajs: dict[str, list] = {}
    chunk_stats = []
    for c in range(plan.n_chunks):
        with np.load(chunk_path(out, c, "npz")) as z:
            counts[z["grid_points"]] += z["counts"]
            nmiss[z["grid_points"]] += z["missing"]
            chunk_stats.append(json.loads(str(z["stats"])))
            if "traj_sample" in z:
                for k in z.files:
                    if k.startswith("traj_"):
                        trajs.setdefault(k[5:], []).append(z[k])
    return counts, nmiss, trajs, chunk_stats


def _timeseries(plan, counts, nmiss) -> xr.Dataset:
    cfg = plan.config
    G, nb = cfg.n_grid, cfg.output.hist_bins
    lo, hi = cfg.output.hist_range
    qs = histogram_quantiles(counts, lo, hi)  # (Q, G, 3, T)
    edges = np.linspace(lo, hi, nb + 1)
    coords = dict(time=plan.ts, quantile=list(QUANTILES), bin=0.5 * (edges[:-1] + edges[1:]))
    data = {}
    gdims = ("grid_point",) if G > 1 else ()
    sl = (slice(None),) if G > 1 else (0,)
    for s, name in enumerate(SIGNALS):
        data[name] = (("quantile",) + gdims + ("time",), qs[(slice(None),) + sl + (s,)],
                      {"long_name": f"quantiles of |{name[:-5]}| over samples", "units": "norm"})
        data[f"{name}_hist"] = (gdims + ("time", "bin"), counts[sl + (s,)],
                                {"long_name": f"counts of log10 |{name[:-5]}| per bin (values outside the range "
                                              "are counted in the edge bins)"})
        data[f"{name}_missing"] = (gdims + ("time",), nmiss[sl + (s,)],
                                   {"long_name": "samples without a value (failed before this time)"})
    if G > 1:
        multi = np.unravel_index(np.arange(G), cfg.grid_shape)
        coords["grid_point"] = np.arange(G)
        for a, (path, s) in enumerate(cfg.grid_axes()):
            vals = np.stack(s.params)[multi[a]]
            if vals.ndim == 1:
                coords[path.split(".")[-1]] = ("grid_point", vals)
            else:
                coords[f"{path.split('.')[-1]}_index"] = ("grid_point", multi[a])
    return xr.Dataset(data, coords=coords, attrs=dict(
        name=cfg.name, fingerprint=cfg.fingerprint(), hist_range_log10=[lo, hi],
        note="quantiles computed from merged histograms of log10 norms, linear within a bin"))


def _trajectories(plan, trajs: dict, table) -> xr.Dataset:
    sample = np.concatenate(trajs.pop("sample"))
    order = np.argsort(sample)
    arr = {k: np.concatenate(v)[order] for k, v in trajs.items()}
    sample = sample[order]
    status = table["status"].to_numpy()[sample].astype(str)
    joint, param = ("sample", "time", "joint"), ("sample", "time", "param")
    return xr.Dataset(
        {
            "q": (joint, arr["q"]), "dq": (joint, arr["dq"]), "e": (joint, arr["e"]), "tau": (joint, arr["tau"]),
            "theta_hat": (param, arr["theta_hat"]), "theta_tilde": (param, arr["theta_tilde"]),
            "y_norm": (("sample", "time"), arr["y_norm"]),
            "e_norm": (("sample", "time"), np.linalg.norm(arr["e"], axis=-1)),
            "theta_tilde_norm": (("sample", "time"), np.linalg.norm(arr["theta_tilde"], axis=-1)),
            "status": (("sample",), status),
            **({"lyapunov": (("sample", "time", "term"), arr["lyapunov"])} if "lyapunov" in arr else {}),
        },
        coords=dict(sample=sample, time=plan.ts, joint=np.arange(plan.n), param=np.arange(plan.p),
                    **({"term": list(lyapunov_series_names(plan))} if "lyapunov" in arr else {})),
        attrs=dict(name=plan.config.name, fingerprint=plan.config.fingerprint()),
    )


def _netcdf_bytes(ds: xr.Dataset) -> bytes:
    # xarray takes its write lock from the active dask scheduler; under a distributed client that is
    # a cluster lock keyed by the target, which fails for an in-memory target ("Semaphore or Lock
    # <BytesIO> not known"). The dataset is in memory, so the synchronous scheduler's thread lock is right.
    with dask.config.set(scheduler="synchronous"):
        return bytes(ds.to_netcdf(engine="h5netcdf"))


def merge_results(plan, session: dict | None = None) -> pathlib.Path:
    """Merge all chunk files of ``plan.out`` (see ``clx.results._store``). Raises if a chunk is
    missing or inconsistent. Streams the chunks: memory is one chunk plus the histograms and a few
    summary columns."""
    cfg, out = plan.config, pathlib.Path(plan.out)
    done = done_chunks(out)
    missing = [c for c in range(plan.n_chunks) if c not in done]
    if missing:
        raise RuntimeError(f"cannot merge {out}: chunks {missing[:10]}{'...' if len(missing) > 10 else ''} are missing")
    with reading(out, "the chunk files"):
        write_summary(out, plan.n_chunks, plan.n_total)
        table = read_summary(out)
        counts, nmiss, trajs, chunk_stats = _summed_histograms(plan)
    ds = _timeseries(plan, counts, nmiss)
    # built in memory, then written as bytes: HDF5 writing onto a full disk leaves handles that crash
    # the interpreter at exit
    atomic_write_bytes(out / "timeseries.nc", _netcdf_bytes(ds))
    if trajs:
        tds = _trajectories(plan, trajs, table)
        atomic_write_bytes(out / "trajectories.nc", _netcdf_bytes(tds))
    if cfg.output.plots:
        write_plots(out, table, ds, cfg)
    manifest = build_manifest(plan, table, chunk_stats, session)
    atomic_write_text(out / "manifest.json", json.dumps(manifest, indent=2, default=str))
    remove_stale_temporaries(out)
    return out


@dataclasses.dataclass(frozen=True)
class Results:
    """A merged results folder: ``table`` (summary.parquet, every column), ``timeseries``
    (timeseries.nc, loaded), ``manifest`` (manifest.json), ``config`` (the resolved config)."""

    path: pathlib.Path
    table: pd.DataFrame
    timeseries: xr.Dataset
    manifest: dict
    config: ExperimentConfig

    @property
    def facts(self) -> list[dict]:
        """The run facts per grid point (``manifest["facts"]``)."""
        if "facts" not in self.manifest:
            raise ValueError(f"{self.path} was merged by a clx that did not record run facts; `clx resume {self.path}` "
                             "re-merges it (computes nothing) and records them")
        return self.manifest["facts"]


def load(folder) -> Results:
    """Read a merged results folder (written by ``run`` / ``clx run``) as data: nothing in it is
    imported or run (``config`` is the recorded config, validated against the schema only)."""
    folder = pathlib.Path(folder)
    for name in ("summary.parquet", "manifest.json", "timeseries.nc", "config.yaml"):
        if not (folder / name).exists():
            raise FileNotFoundError(f"{folder} has no {name}: not a finished clx results folder (`clx resume {folder}` "
                                    "finishes and merges a partial one)")
    with reading(folder, "timeseries.nc"), xr.open_dataset(folder / "timeseries.nc", engine="h5netcdf") as ds:
        timeseries = ds.load()
    with reading(folder, "summary.parquet"):
        table = read_summary(folder, columns=None)
    return Results(path=folder, table=table, timeseries=timeseries, manifest=read_record(folder / "manifest.json"),
                   config=recorded_config(folder))
