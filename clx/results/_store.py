"""The chunk store: the files of a results folder ``DIR`` and how each is written (atomically).

    config.yaml          the resolved config (defaults filled in)
    plan.json            fingerprint of the config and the chunking (a resume must match it)
    chunks/              chunk-NNNNN.parquet (rows) + chunk-NNNNN.npz (histograms, trajectories,
                         stats) + chunk-NNNNN.json, its index (row count, size and sha256 of
                         both files); each written to a temporary name then os.replace'd, the
                         index last, so a chunk is finished iff its index exists, and it is
                         complete iff both files match their index (``verify_chunk``)
    sessions/            one JSON per process and invocation (compile/run time, memory)
    summary.parquet      one row per sample (merged from the chunks)
    timeseries.nc        quantile bands of |e|, |theta_tilde|, |y| over time (from histograms)
    trajectories.nc      full trajectories of the first samples
    manifest.json        versions, seed, git commit, device, times, counts by status, run facts
    plots/               the figures of ``clx.report._plots.write_plots``
"""

from __future__ import annotations

import contextlib
import datetime
import hashlib
import json
import os
import pathlib
import re
import shutil
from collections.abc import Sequence

import numpy as np
import pandas as pd
import pyarrow.parquet as pq

from .._errors import ConfigError, FolderError
from .._yaml import read_yaml_file
from ._files import TMP_MARK, atomic_write, atomic_write_text, read_record

# Columns the plots and the printed summary read back (the rest stays on disk).
PLOT_COLUMNS = ("sample", "grid_point", "status", "success", "e_final", "theta_tilde_final", "rate_e", "rate_theta",
                "rate_y", "certified_rate", "kappa", "lambda_min_stack", "e0", "theta_tilde0", "decay_rate_e",
                "decay_rate_theta", "decay_rate_y", "rate_theorem")


def now() -> str:
    return datetime.datetime.now().astimezone().isoformat(timespec="seconds")


def chunk_path(out, c: int, ext: str) -> pathlib.Path:
    return pathlib.Path(out) / "chunks" / f"chunk-{c:05d}.{ext}"


def chunk_done(out, c: int) -> bool:
    """Whether chunk ``c`` is finished: its index (written last) exists (``verify_chunk`` checks
    its content)."""
    return chunk_path(out, c, "json").exists()


_INDEX_NAME = re.compile(r"chunk-(\d+)\.json")


def done_chunks(out) -> set[int]:
    """The finished chunks of folder ``out`` (one listing of ``chunks/``, not one stat per chunk)."""
    try:
        names = os.listdir(pathlib.Path(out) / "chunks")
    except FileNotFoundError:
        return set()
    return {int(m.group(1)) for m in map(_INDEX_NAME.fullmatch, names) if m}


class PendingChunks(Sequence):
    """The chunks ``c % count == index`` of ``range(n_chunks)`` not in ``done``, in order, lazily:
    building it and ``len`` cost O(len(done)), not O(n_chunks)."""

    def __init__(self, n_chunks: int, index: int, count: int, done):
        self._mine = range(index, n_chunks, count)
        self._done = sorted(c for c in done if c in self._mine)

    def __len__(self) -> int:
        return len(self._mine) - len(self._done)

    def __iter__(self):
        skip = set(self._done)
        return (c for c in self._mine if c not in skip)

    def __getitem__(self, k):
        if isinstance(k, slice):
            return list(self)[k]
        if k < 0:
            k += len(self)
        if not 0 <= k < len(self):
            raise IndexError(k)
        for i, c in enumerate(self):
            if i == k:
                return c
        raise IndexError(k)

    def __eq__(self, other):
        return list(self) == list(other)

    def __repr__(self):
        return f"PendingChunks({len(self)} of {len(self._mine)})"

    def n_samples(self, chunk_size: int, n_total: int) -> int:
        """Samples in these chunks (the last chunk of the run may be short)."""
        last = -(-n_total // chunk_size) - 1
        short = n_total - last * chunk_size
        mine_last = last in self._mine and last not in set(self._done)
        return len(self) * chunk_size - (chunk_size - short if mine_last else 0)


def merge_is_current(out, n_chunks: int, outputs=()) -> bool:
    """Whether folder ``out``'s merged results (summary.parquet, manifest.json and the ``outputs``
    this run asks for, e.g. its plots) exist and were written after every one of its ``n_chunks``
    chunks (a rerun of a complete folder has nothing to do)."""
    out = pathlib.Path(out)
    try:
        merged = min((out / name).stat().st_mtime_ns for name in ("summary.parquet", "manifest.json", *outputs))
        newest = max(chunk_path(out, c, "json").stat().st_mtime_ns for c in range(n_chunks))
    except (FileNotFoundError, ValueError):
        return False
    return merged >= newest


def pending_chunks(plan, process_index: int = 0, process_count: int = 1) -> PendingChunks:
    """The chunks ``c % process_count == process_index`` of ``plan`` not finished yet."""
    return PendingChunks(plan.n_chunks, process_index, process_count, done_chunks(plan.out))


def _digest(path: pathlib.Path) -> dict:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return dict(size=path.stat().st_size, sha256=h.hexdigest())


def verify_chunk(out, c: int) -> str | None:
    """What is wrong with finished chunk ``c`` (None: both files match their index)."""
    try:
        files = read_record(chunk_path(out, c, "json"))["files"]
    except (ValueError, KeyError) as err:
        return f"its index is unreadable ({type(err).__name__})"
    if not isinstance(files, dict) or not all(isinstance(files.get(ext), dict) for ext in ("npz", "parquet")):
        return "its index is unreadable (no size and sha256 per file)"
    for ext in ("npz", "parquet"):
        path = chunk_path(out, c, ext)
        if not path.exists():
            return f"{path.name} is missing"
        if path.is_symlink() or not path.is_file():  # a link or a device: never read through
            return f"{path.name} is not a regular file"
        want = files[ext]
        if path.stat().st_size != want.get("size"):
            return f"{path.name} has {path.stat().st_size} bytes, its index says {want.get('size')}"
        if _digest(path)["sha256"] != want.get("sha256"):
            return f"{path.name} does not match its checksum"
    return None


def discard_chunk(out, c: int) -> None:
    """Remove chunk ``c``'s files, its index first (so it reads as not finished at every step)."""
    for ext in ("json", "parquet", "npz"):
        chunk_path(out, c, ext).unlink(missing_ok=True)


def write_chunk(out, c: int, table: pd.DataFrame, arrays: dict, stats: dict) -> None:
    """Chunk ``c``'s files: the npz (arrays and the stats as JSON), then the parquet (rows)."""
    chunks = pathlib.Path(out) / "chunks"
    if chunks.is_symlink():
        raise FolderError([("--out", f"{chunks} is a symbolic link; clx writes chunks only inside the folder")])
    chunks.mkdir(parents=True, exist_ok=True)
    arrays = {**arrays, "stats": np.array(json.dumps(stats))}

    def write_npz(tmp):
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)

    npz, parquet = chunk_path(out, c, "npz"), chunk_path(out, c, "parquet")
    atomic_write(npz, write_npz)
    atomic_write(parquet, lambda tmp: table.to_parquet(tmp, index=False))
    index = dict(chunk=c, rows=len(table), files=dict(npz=_digest(npz), parquet=_digest(parquet)))
    atomic_write_text(chunk_path(out, c, "json"), json.dumps(index))  # last: the chunk is finished


def folder_plan_info(plan) -> dict:
    cfg = plan.config
    return dict(fingerprint=cfg.fingerprint(), n_total=plan.n_total, chunk_size=plan.chunk_size,
                n_chunks=plan.n_chunks, n_grid=cfg.n_grid)


LOCK_PREFIX = ".clx-lock"  # lock files of ``guard.folder_lock`` (not results)
FOLDERS = ("chunks", "sessions", "plots")  # written into: never a link
ROW_BYTES_PER_VALUE = 8


def estimated_bytes(plan) -> int:
    """A lower estimate of the disk a finished run takes: every sample's row twice (its chunk's
    table and summary.parquet), 8 bytes per value, 16 measured columns plus q0 (n), theta and
    theta_hat0 (p each)."""
    return 2 * plan.n_total * ROW_BYTES_PER_VALUE * (16 + plan.n + 2 * plan.p)


def _differing_keys(old, new, prefix="") -> list[str]:
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for key in list(old) + [k for k in new if k not in old]:
            out += _differing_keys(old.get(key), new.get(key), f"{prefix}{key}.")
        return out
    return [] if old == new else [prefix[:-1]]


def _mismatch_problems(out: pathlib.Path, plan, old: dict, info: dict) -> list[tuple[str, str]]:
    if old.get("fingerprint") == info["fingerprint"]:  # the same config, another chunking (e.g. an edited plan.json)
        return [(key, f"differs: {info[key]!r} here, {old.get(key)!r} in {out}/plan.json")
                for key in info if old.get(key) != info[key]]
    head = (f"{out} holds results of another experiment (fingerprint {old.get('fingerprint')}, this config: "
            f"{info['fingerprint']}); use another --out, or the config that made it")
    try:
        old_cfg = read_yaml_file(out / "config.yaml")
    except ConfigError:
        return [("", head)]
    if not isinstance(old_cfg, dict):
        return [("", head)]
    new_cfg = plan.config.to_dict()
    for d in (old_cfg, new_cfg):
        d.pop("description", None)
        if isinstance(d.get("output"), dict):
            d["output"].pop("plots", None)
    keys = _differing_keys(old_cfg, new_cfg)
    problems = [(k, f"differs: {_get(new_cfg, k)!r} here, {_get(old_cfg, k)!r} in the folder") for k in keys[:12]]
    return [("", head)] + problems


def _get(tree, dotted: str):
    for part in dotted.split("."):
        tree = tree.get(part) if isinstance(tree, dict) else None
    return tree


def changed_files(old: dict, new: dict) -> list[tuple[str, str]]:
    problems = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key), new.get(key)
        if a != b:
            path = (b or a or {}).get("path")
            problems.append((key, f"the file {path} changed since this folder's chunks were computed (its sha256 "
                                  f"was {(a or {}).get('sha256')}, now {(b or {}).get('sha256')}); resuming would mix "
                                  "results of two plants/laws: restore the file, or use another --out"))
    return problems


def prepare_folder(plan) -> None:
    """Create the folder, or check that an existing one holds this very experiment (the same
    resolved config and the same content of every user file). Raises ``FolderError``."""
    out = pathlib.Path(plan.out)
    info = folder_plan_info(plan)
    files = plan.config.user_files()
    plan_file = out / "plan.json"
    try:
        if plan_file.exists():
            old = read_record(plan_file)
            old_files = old.pop("user_files", None)
            old.pop("config_dir", None)
            if old != info:
                raise FolderError(_mismatch_problems(out, plan, old, info))
            if old_files is not None and old_files != files:
                raise FolderError(changed_files(old_files, files))
        elif out.is_dir() and any(not p.name.startswith(LOCK_PREFIX) for p in out.iterdir()):
            raise FolderError([("", f"{out} exists, is not empty and is not a clx results folder; use another --out")])
        linked = [name for name in FOLDERS if (out / name).is_symlink()]
        if linked:
            raise FolderError([("--out", f"{out / linked[0]} is a symbolic link; clx writes a results folder's files "
                                         "only inside it: remove the link")])
        (out / "chunks").mkdir(parents=True, exist_ok=True)
        (out / "sessions").mkdir(exist_ok=True)
        free = shutil.disk_usage(out).free
        need = estimated_bytes(plan)
        if not plan_file.exists() and need > free:  # a new folder (a resume's chunks are on disk already)
            raise FolderError([("n_samples", f"{plan.n_total} samples need about {need / 1e9:.3g} GB on disk "
                                             f"({2 * ROW_BYTES_PER_VALUE * (16 + plan.n + 2 * plan.p)} bytes per "
                                             f"sample), the disk of {out} has {free / 1e9:.3g} GB free")])
        if not plan_file.exists():
            atomic_write_text(plan_file, json.dumps({**info, "user_files": files, "config_dir": plan.config._config_dir},
                                                    indent=2))
        atomic_write_text(out / "config.yaml", plan.config.to_yaml())
    except OSError as err:
        raise FolderError([("--out", f"cannot create or write the results folder {out}: "
                                     f"{err.strerror or err} ({err.filename or out})")]) from None


def write_session(out, session: dict, process_index: int) -> None:
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S-%f")
    atomic_write_text(pathlib.Path(out) / "sessions" / f"{stamp}-p{process_index}.json", json.dumps(session, indent=2))


def read_sessions(out) -> list[dict]:
    sessions = []
    for f in sorted((pathlib.Path(out) / "sessions").glob("*.json")):
        try:
            sessions.append(read_record(f))
        except ValueError:  # not a session clx wrote
            pass
    return sessions


def write_summary(out: pathlib.Path, n_chunks: int, n_total: int) -> None:
    """Stream the chunk tables, in chunk order (= sample order), into summary.parquet; check that
    they hold samples 0..n_total-1 exactly once. Memory: one chunk at a time."""

    def write(tmp):
        schema, expect = None, 0
        writer = None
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
                    raise FolderError([("", f"chunk {c} of {out} holds samples {samples[:3].tolist()}..., expected "
                                            f"{expect}..: chunk files do not hold samples 0..{n_total - 1} exactly once")])
                expect += len(samples)
                writer.write_table(t)
        finally:
            if writer is not None:
                writer.close()
        if expect != n_total:
            raise FolderError([("", f"chunk files of {out} hold {expect} samples, expected {n_total}")])

    atomic_write(out / "summary.parquet", write)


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
    """Remove the temporary files (``.NAME.tmp-PID``) a killed or failed run left in the folder, its
    ``chunks/`` and ``plots/``: call it only while no other process writes the folder."""
    out = pathlib.Path(out)
    for where in (out, out / "chunks", out / "plots"):
        if where.is_symlink():
            continue
        for stale in where.glob(f".*{TMP_MARK}*"):
            with contextlib.suppress(OSError):
                stale.unlink()
