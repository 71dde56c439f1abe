"""The report's inputs: a results folder as the store wrote it, and nothing recomputed.

A folder is read from ``summary.parquet``, ``timeseries.nc`` (and ``trajectories.nc`` if kept),
``manifest.json`` (its ``facts``: one entry per grid point, written by the run with
``clx.controllers._conditions.run_facts``) and ``config.yaml`` as recorded text (names, the swept keys).
No config is re-validated and no stack or gain condition is re-solved here.

A folder's role is the config's ``report:`` section as the run recorded it (``manifest.json``'s
``report``, the same as ``config.yaml``'s; values in ``clx.report._roles``). A folder without one is a
*user's* folder (``experiment == "user"``), judged in its own section on the claim its config
declares (``claim:``, recorded beside it) or its law's ``theorem``. A folder written before the
section existed keeps the role in its ``clx_experiment.json`` side-car (written by older
``experiments/run_all.py``): still read, for one release, with the same keys.

Folders written before the run recorded its facts are refused (``MissingFactsError``) with the
way to redo them: ``clx resume DIR`` re-merges the kept chunks (no simulation) and records the
facts; a folder without its chunks is rerun with ``clx run DIR/config.yaml --out NEWDIR``.
"""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np
import pandas as pd
import xarray as xr

from . import _verdicts as V
from ._falsification import is_replay
from .._errors import FolderError
from .._yaml import read_yaml_file
from ..results._files import read_record, reading
from ._roles import EXPERIMENTS

SIDE_CAR = "clx_experiment.json"  # read for one release: folders written before the report: section
USER = "user"  # the experiment of a folder without a report: section


class MissingFactsError(ValueError):
    """A results folder whose manifest has no run facts (written by an older clx)."""


def missing_facts_message(path: pathlib.Path) -> str:
    return (f"{path}: manifest.json has no 'facts' (the folder was written before clx recorded the run's facts: "
            "lambda_d, lambda_min, q_d(0), m1/m2, the gain conditions). The report reads them, it does not recompute "
            f"them. Redo the folder: `clx resume {path}` re-merges its kept chunks without simulating and records "
            f"the facts; if its chunks/ are gone, rerun it with `clx run {path / 'config.yaml'} --out NEWDIR`.")


@dataclasses.dataclass
class Folder:
    path: pathlib.Path
    config: dict  # config.yaml as recorded text (parsed YAML, not validated)
    manifest: dict
    facts: list[dict]  # one per grid point, ordered by grid_index
    df: pd.DataFrame
    meta: dict
    ts: object  # xarray.Dataset or None
    traj: object  # xarray.Dataset or None

    @property
    def name(self) -> str:
        return str(self.config.get("name", self.path.name))

    @property
    def controller(self) -> str:
        """The built-in law's name, or ``user law: Name from file.py`` for a user's law (which is
        judged against its own ``theorem`` class variable, recorded in the facts)."""
        return user_law_label(self.manifest) or str(self.config["controller"]["name"])

    @property
    def theorem(self) -> str | None:
        return self.facts[0].get("theorem")

    @property
    def experiment(self) -> str:
        return self.meta["experiment"]

    @property
    def claim(self) -> str | None:
        return self.meta.get("claim") or self.theorem

    @property
    def user_claim(self) -> dict | None:
        """The user's own claim (the config's ``claim:`` section as recorded), or None."""
        claim = self.manifest.get("claim", self.config.get("claim"))
        return claim if isinstance(claim, dict) else None

    @property
    def label(self) -> str:
        return self.meta.get("label") or self.name

    @property
    def t1(self) -> float:
        return float(self.config["t1"])

    @property
    def refreshed(self) -> bool:
        return self.facts[0].get("refresh_period") is not None

    @property
    def refresh_period(self) -> float | None:
        return self.facts[0].get("refresh_period")

    @property
    def stack_times(self) -> np.ndarray:
        """The recorded instants (``<= t1``) of the first grid point."""
        return np.asarray(self.facts[0]["stack_times"], float)

    def gain(self, name: str) -> float | None:
        """The smallest value of a gain over the grid points (``None`` if the law has no such gain)."""
        values = [np.min(np.asarray(f["gains"][name], float)) for f in self.facts if name in f.get("gains", {})]
        return float(min(values)) if values else None

    def grid_columns(self) -> list[str]:
        cols = []
        for key, value in (self.config.get("controller", {}).get("gains") or {}).items():
            if isinstance(value, dict) and "grid" in value:
                for c in (key, f"gain_{key}"):
                    if c in self.df.columns:
                        cols.append(c)
                        break
        return cols


def user_law_label(manifest: dict) -> str | None:
    """``user law: SigmaMod from sigma_mod.py`` (or ``... defined in Python``) for a folder whose
    manifest records a user's law; None for a built-in (or an older manifest)."""
    ctrl = manifest.get("controller") or {}
    if ctrl.get("builtin", True):
        return None
    name = str(ctrl.get("cls", ctrl.get("name", "?"))).rsplit(".", 1)[-1]
    module = ctrl.get("module")
    return f"user law: {name} from {pathlib.Path(module).name}" if module else f"user law: {name} defined in Python"


def folder_role(path: pathlib.Path, config: dict, manifest: dict) -> dict:
    """The folder's ``report:`` section as recorded (manifest, else config.yaml, else an older
    folder's side-car), its ``None`` entries dropped; ``{experiment: "user", label: name}`` without one."""
    role = manifest["report"] if "report" in manifest else config.get("report")
    if role is None and (path / SIDE_CAR).exists():
        role = read_record(path / SIDE_CAR)
    if role is None:
        return dict(experiment=USER, label=str(config.get("name", path.name)))
    if not isinstance(role, dict) or role.get("experiment") not in EXPERIMENTS:
        raise FolderError([("report", f"{path}: the recorded report section {role!r} names no experiment of "
                                      f"{', '.join(EXPERIMENTS)}; it is not what clx recorded")])
    return {k: v for k, v in role.items() if v is not None}


def find_folders(dirs) -> list[pathlib.Path]:
    out = []
    for d in dirs:
        d = pathlib.Path(d)
        if (d / "summary.parquet").exists():
            out.append(d)
        elif (d / "plan.json").exists():
            raise MissingFactsError(incomplete_message(d))
        else:
            out += sorted(p.parent for p in d.rglob("summary.parquet") if not is_replay(p.parent))
    seen, unique = set(), []
    for p in out:
        r = p.resolve()
        if r not in seen:
            seen.add(r)
            unique.append(p)
    return unique


def indexed_columns(df: pd.DataFrame, prefix: str) -> list[str]:
    """``prefix_0, prefix_1, ...`` in index order."""
    cols = [c for c in df.columns if c.startswith(prefix + "_") and c[len(prefix) + 1:].isdigit()]
    return sorted(cols, key=lambda c: int(c.rsplit("_", 1)[1]))


def _per_row(df: pd.DataFrame, facts: list[dict], key: str) -> np.ndarray:
    """A per-grid-point fact broadcast to the rows (by their ``grid_point``)."""
    values = np.asarray([f[key] for f in facts], float)
    gp = df["grid_point"].to_numpy(int) if "grid_point" in df.columns else np.zeros(len(df), int)
    return values[gp]


def prepare(df: pd.DataFrame, config: dict, facts: list[dict]) -> pd.DataFrame:
    """Add ``theta_norm``, ``theta_tilde0``, ``e0`` (``|q_d(0) - q(0)|``, ``q_d(0)`` from the facts),
    ``theta_rel`` and ``floor_pred_rel`` to a summary table."""
    df = df.copy()
    df["status"] = df["status"].astype(str)
    th = df[indexed_columns(df, "theta")].to_numpy(float)
    df["theta_norm"] = np.linalg.norm(th, axis=1)
    th0_cols = indexed_columns(df, "theta_hat0")
    if th0_cols:
        th0 = df[th0_cols].to_numpy(float)
    else:
        raw = (config.get("sampling") or {}).get("theta_hat0", 0.0)
        th0 = np.broadcast_to(np.asarray(raw if not isinstance(raw, (dict, str)) else 0.0, float), th.shape)
    df["theta_tilde0"] = np.linalg.norm(th - th0, axis=1)
    qd0 = _per_row(df, facts, "qd0")
    q_cols = indexed_columns(df, "q0")
    if q_cols:
        q0 = df[q_cols].to_numpy(float)
    else:
        raw = (config.get("sampling") or {}).get("q0", 0.0)
        q0 = np.zeros_like(qd0) + np.asarray(raw if not isinstance(raw, dict) else 0.0, float)
    df["e0"] = np.linalg.norm(qd0 - q0, axis=1)
    df["theta_rel"] = df["theta_tilde_final"] / df["theta_norm"]
    if "stack_floor" in df.columns:
        df["floor_pred_rel"] = df["stack_floor"] / df["theta_norm"]
    return df


def add_stall_columns(df: pd.DataFrame, traj, ts, stack_complete: float | None = None) -> None:
    """Per-run ``theta_half`` / ``stalled`` from saved trajectories, else the batch median band.
    The stall test compares ``t1/2`` with ``t1``: void (NaN, no floor can be confirmed) when the
    stack is completed (``stack_complete``) after ``t1/2``, since the CL term still changes then."""
    df["stalled"] = np.nan
    df["theta_half"] = np.nan
    t_end = ts["time"].values[-1] if ts is not None and "time" in ts else None
    if stack_complete is not None and t_end is not None and stack_complete > t_end / 2:
        return
    if traj is not None and "theta_tilde_norm" in traj:
        t = np.asarray(traj["time"], float)
        ih = int(np.argmin(np.abs(t - t[-1] / 2)))
        th = np.asarray(traj["theta_tilde_norm"], float)
        samples = np.asarray(traj["sample"], int)
        pos = pd.Series(np.arange(len(df)), index=df["sample"].to_numpy())
        keep = np.isin(samples, pos.index)
        rows = pos.loc[samples[keep]].to_numpy()
        half, end = th[keep, ih], th[keep, -1]
        df.loc[df.index[rows], "theta_half"] = half
        df.loc[df.index[rows], "stalled"] = V.stalled_per_run(half, end)
    unknown = df["stalled"].isna()
    if unknown.any() and ts is not None and "theta_tilde_norm" in ts:
        med = ts["theta_tilde_norm"].sel(quantile=0.5)
        times = np.asarray(ts["time"], float)
        if "grid_point" in med.dims and "grid_point" in df.columns:
            for g in np.unique(df.loc[unknown, "grid_point"]):
                flag = V.stalled_from_median(times, np.asarray(med.sel(grid_point=g), float))
                if flag is not None:
                    df.loc[unknown & (df["grid_point"] == g), "stalled"] = float(flag)
        else:
            flag = V.stalled_from_median(times, np.asarray(med, float))
            if flag is not None:
                df.loc[unknown, "stalled"] = float(flag)


def read_facts(path: pathlib.Path, manifest: dict) -> list[dict]:
    facts = manifest.get("facts")
    if not facts:
        raise MissingFactsError(missing_facts_message(path))
    return sorted(facts, key=lambda f: int(f.get("grid_index", 0)))


def incomplete_message(path: pathlib.Path) -> str:
    return (f"{path} is incomplete: it has no manifest.json (the run or its merge did not finish); "
            f"`clx resume {path}` finishes it (it computes only the missing chunks) and merges it")


def load_folder(path) -> Folder:
    """A results folder's recorded files, read as data (``FolderError`` naming the folder and file
    for one that is not what clx wrote)."""
    path = pathlib.Path(path)
    if not (path / "manifest.json").exists():
        raise MissingFactsError(incomplete_message(path))
    config = read_yaml_file(path / "config.yaml", "the folder's config.yaml")
    manifest = read_record(path / "manifest.json")
    if not isinstance(config, dict):
        raise FolderError([("", f"{path}: config.yaml holds a {type(config).__name__}, not a config")])
    with reading(path, "summary.parquet"):
        summary = pd.read_parquet(path / "summary.parquet")
    check_summary(path, summary, manifest)
    facts = read_facts(path, manifest)
    with reading(path, "manifest.json and config.yaml"):
        df = prepare(summary, config, facts)
        meta = folder_role(path, config, manifest)
    with reading(path, "timeseries.nc"):
        ts = xr.load_dataset(path / "timeseries.nc", engine="h5netcdf") if (path / "timeseries.nc").exists() else None
    with reading(path, "trajectories.nc"):
        traj = xr.load_dataset(path / "trajectories.nc", engine="h5netcdf") if (path / "trajectories.nc").exists() else None
        fixed = facts[0].get("refresh_period") is None and facts[0].get("stack_times")
        add_stall_columns(df, traj, ts, stack_complete=max(facts[0]["stack_times"]) if fixed else None)
    return Folder(path=path, config=config, manifest=manifest, facts=facts, df=df, meta=meta, ts=ts, traj=traj)


SUMMARY_COLUMNS = ("sample", "status", "success")


def check_summary(path: pathlib.Path, summary: pd.DataFrame, manifest: dict) -> None:
    """summary.parquet must be the merge of the folder's chunks: the columns the report reads, and
    as many rows as the manifest and the chunk indexes say (``FolderError`` otherwise)."""
    missing = [c for c in SUMMARY_COLUMNS if c not in summary.columns]
    if missing:
        raise FolderError([("", f"{path}: summary.parquet has no column {missing[0]!r}; it is not what clx merged "
                                "(`clx resume` merges the chunks again)")])
    indexed = [read_record(f).get("rows") for f in sorted((path / "chunks").glob("chunk-*.json"))]
    counts = {"manifest.json": manifest.get("n_samples_total")}
    if indexed:
        counts["the chunk indexes"] = sum(r for r in indexed if isinstance(r, int))
    for source, n in counts.items():
        if n != len(summary):
            raise FolderError([("", f"{path}: summary.parquet has {len(summary)} rows, {source} say {n!r}; it is not "
                                    "the merge of this folder's chunks (`clx resume` merges them again)")])


def load_folders(dirs) -> list[Folder]:
    paths = find_folders(dirs)
    if not paths:
        raise FileNotFoundError(f"no results folder (with summary.parquet) under {', '.join(map(str, dirs))}")
    return [load_folder(p) for p in paths]
