"""The chunk store: the files of a results folder ``DIR`` and how each is written (atomically).

    config.yaml          the resolved config (defaults filled in)
    plan.json            fingerprint of the config and the chunking (a resume must match it)
    chunks/              chunk-NNNNN.parquet (rows) + chunk-NNNNN.npz (histograms, trajectories,
                         stats); each written to a temporary name then os.replace'd, npz first,
                         so a chunk is finished iff its parquet exists
    sessions/            one JSON per process and invocation (compile/run time, memory)
    summary.parquet      one row per sample (merged from the chunks)
    timeseries.nc        quantile bands of |e|, |theta_tilde|, |y| over time (from histograms)
    trajectories.nc      full trajectories of the first samples
    manifest.json        versions, seed, git commit, device, times, counts by status, run facts
    plots/               the figures of ``clx._plots.write_plots``
"""

from __future__ import annotations

import datetime
import json
import os
import pathlib

import numpy as np
import pandas as pd
import pyarrow.parquet as pq

from .errors import ConfigError

# Columns the plots and the printed summary read back (the rest stays on disk).
PLOT_COLUMNS = ("sample", "grid_point", "status", "success", "e_final", "theta_tilde_final", "rate_e", "rate_theta",
                "rate_y", "certified_rate", "kappa", "lambda_min_stack", "e0", "theta_tilde0")


def now() -> str:
    return datetime.datetime.now().astimezone().isoformat(timespec="seconds")


def _tmp(path: pathlib.Path) -> pathlib.Path:
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


def atomic_write(path: pathlib.Path, writer) -> None:
    """``writer(tmp_path)`` writes the file, which then replaces ``path`` in one step."""
    tmp = _tmp(path)
    writer(tmp)
    os.replace(tmp, path)


def atomic_write_text(path: pathlib.Path, text: str) -> None:
    def write(tmp):
        with open(tmp, "wb") as f:
            f.write(text.encode())
            f.flush()
            os.fsync(f.fileno())

    atomic_write(path, write)


def chunk_path(out, c: int, ext: str) -> pathlib.Path:
    return pathlib.Path(out) / "chunks" / f"chunk-{c:05d}.{ext}"


def chunk_done(out, c: int) -> bool:
    return chunk_path(out, c, "parquet").exists() and chunk_path(out, c, "npz").exists()


def pending_chunks(plan, process_index: int = 0, process_count: int = 1) -> list[int]:
    """The chunks ``c % process_count == process_index`` of ``plan`` without files yet."""
    return [c for c in range(plan.n_chunks) if c % process_count == process_index and not chunk_done(plan.out, c)]


def write_chunk(out, c: int, table: pd.DataFrame, arrays: dict, stats: dict) -> None:
    """Chunk ``c``'s files: the npz (arrays and the stats as JSON), then the parquet (rows)."""
    (pathlib.Path(out) / "chunks").mkdir(parents=True, exist_ok=True)
    arrays = {**arrays, "stats": np.array(json.dumps(stats))}

    def write_npz(tmp):
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)

    atomic_write(chunk_path(out, c, "npz"), write_npz)
    atomic_write(chunk_path(out, c, "parquet"), lambda tmp: table.to_parquet(tmp, index=False))


def folder_plan_info(plan) -> dict:
    cfg = plan.config
    return dict(fingerprint=cfg.fingerprint(), n_total=plan.n_total, chunk_size=plan.chunk_size,
                n_chunks=plan.n_chunks, n_grid=cfg.n_grid)


def prepare_folder(plan) -> None:
    """Create the folder, or check that an existing one holds this very experiment."""
    out = pathlib.Path(plan.out)
    info = folder_plan_info(plan)
    plan_file = out / "plan.json"
    if plan_file.exists():
        old = json.loads(plan_file.read_text())
        if old != info:
            raise ConfigError([("", f"{out} holds results of another experiment (fingerprint "
                                    f"{old.get('fingerprint')}, chunk_size {old.get('chunk_size')}; this config: "
                                    f"{info['fingerprint']}, chunk_size {info['chunk_size']}); "
                                    "use another --out, or the config that made it")])
    elif out.is_dir() and any(out.iterdir()):
        raise ConfigError([("", f"{out} exists, is not empty and is not a clx results folder; use another --out")])
    (out / "chunks").mkdir(parents=True, exist_ok=True)
    (out / "sessions").mkdir(exist_ok=True)
    if not plan_file.exists():
        atomic_write_text(plan_file, json.dumps(info, indent=2))
    atomic_write_text(out / "config.yaml", plan.config.to_yaml())


def write_session(out, session: dict, process_index: int) -> None:
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S-%f")
    atomic_write_text(pathlib.Path(out) / "sessions" / f"{stamp}-p{process_index}.json", json.dumps(session, indent=2))


def read_sessions(out) -> list[dict]:
    sessions = []
    for f in sorted((pathlib.Path(out) / "sessions").glob("*.json")):
        try:
            sessions.append(json.loads(f.read_text()))
        except (OSError, json.JSONDecodeError):
            pass
    return sessions


def write_summary(out: pathlib.Path, n_chunks: int, n_total: int) -> None:
    """Stream the chunk tables, in chunk order (= sample order), into summary.parquet; check that
    they hold samples 0..n_total-1 exactly once. Memory: one chunk at a time."""
    tmp = _tmp(out / "summary.parquet")
    writer, schema, expect = None, None, 0
    try:
        for c in range(n_chunks):
            t = pq.read_table(chunk_path(out, c, "parquet"))
            if schema is None:
                schema = t.schema.remove_metadata()
                writer = pq.ParquetWriter(tmp, schema)
            t = t.replace_schema_metadata(None)
            if t.schema != schema:
                t = t.cast(schema)
            samples = t.column("sample").to_numpy()
            if not np.array_equal(samples, np.arange(expect, expect + len(samples))):
                raise RuntimeError(f"chunk {c} of {out} holds samples {samples[:3].tolist()}..., expected "
                                   f"{expect}..: chunk files do not hold samples 0..{n_total - 1} exactly once")
            expect += len(samples)
            writer.write_table(t)
    except BaseException:
        if writer is not None:
            writer.close()
        tmp.unlink(missing_ok=True)
        raise
    writer.close()
    if expect != n_total:
        tmp.unlink(missing_ok=True)
        raise RuntimeError(f"chunk files of {out} hold {expect} samples, expected {n_total}")
    os.replace(tmp, out / "summary.parquet")


def read_summary(out, columns=PLOT_COLUMNS) -> pd.DataFrame:
    """The summary table (only ``columns`` that exist; all columns with ``columns=None``)."""
    path = pathlib.Path(out) / "summary.parquet"
    if columns is not None:
        names = set(pq.read_schema(path).names)
        columns = [c for c in columns if c in names]
    return pd.read_parquet(path, columns=columns)


def summary_columns(out) -> list[str]:
    return list(pq.read_schema(pathlib.Path(out) / "summary.parquet").names)


def remove_stale_temporaries(out) -> None:
    for stale in (pathlib.Path(out) / "chunks").glob(".*.tmp-*"):
        try:
            stale.unlink()
        except OSError:
            pass
