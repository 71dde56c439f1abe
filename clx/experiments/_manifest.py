"""The manifest of a merged results folder: provenance (versions, commit, device, sessions, times),
counts by status, the controller, and the run facts of every grid point (``clx.controllers._conditions.run_facts``:
stack size and times, lambda_d, lambda_min, q_d(0), m1/m2, each gain condition with its bound), so
a report reads them instead of recomputing them."""

from __future__ import annotations

import os
import pathlib
import platform
import resource
import subprocess
import sys
from importlib import metadata

import jax
import numpy as np

from ..controllers._conditions import run_facts
from ._registry import CONTROLLERS
from ..simulation._decay import MEASUREMENT_RULES
from ..simulation._lemma import LEMMA_RULE
from ..simulation._lyapunov import LYAPUNOV_RULE
from ..simulation._simulate import STATUS_NAMES
from ..stats._confidence import DEFAULT_CONFIDENCE, binomial_ci
from ..results._store import now, read_sessions, read_summary, summary_columns
from ._user_sections import is_user_controller, is_user_trajectory, source_of, user_code_record


def git_commit() -> str | None:
    here = pathlib.Path(__file__).resolve().parent
    try:
        r = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10)
        return r.stdout.strip() or None if r.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def versions() -> dict:
    out = {"python": platform.python_version()}
    for pkg in ("clx", "jax", "jaxlib", "diffrax", "equinox", "numpy", "pandas", "xarray", "pydantic"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = None
    return out


def peak_rss_mb() -> float:
    kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return kb / 1024.0 if sys.platform != "darwin" else kb / 2**20


def device_info() -> dict:
    return dict(jax_devices=[str(d) for d in jax.devices()], jax_backend=jax.default_backend(),
                processor=platform.processor() or platform.machine(), cpu_count=os.cpu_count(),
                platform=platform.platform())


def grid_point_facts(plan) -> list[dict]:
    """``run_facts`` of every grid point: the nominal plant, the grid point's controller, and its
    samples' initial positions and inertia bounds (read back from summary.parquet)."""
    cfg = plan.config
    names = summary_columns(plan.out)
    q0_cols = [f"q0_{j}" for j in range(plan.n)]
    wanted = ["grid_point", "m1", "m2"] + q0_cols
    rows = read_summary(plan.out, columns=[c for c in wanted if c in names])
    grid = rows["grid_point"].to_numpy() if "grid_point" in rows else np.zeros(len(rows), np.int64)
    facts = []
    for g in range(cfg.n_grid):
        mine = rows[grid == g]
        q0 = mine[q0_cols].to_numpy(float) if set(q0_cols) <= set(mine.columns) else None
        ctrl = plan.make_controller(plan.grid_point_gains(g))
        facts.append(dict(grid_index=g, **run_facts(plan.system, ctrl, plan.trajectory, plan.stack, cfg.t1, q0=q0,
                                                     m1=mine["m1"].to_numpy(float), m2=mine["m2"].to_numpy(float))))
    return facts


def ci95(k: int, n: int) -> list[float]:
    """The exact two-sided 95 % Clopper-Pearson interval of ``k / n`` (``clx.stats.binomial_ci``)."""
    lo, hi = binomial_ci(k, n, DEFAULT_CONFIDENCE)
    return [float(lo), float(hi)]


def fraction_fields(table) -> dict:
    """The manifest's fractions with their 95 % intervals: ``success_fraction``/``success_ci95``
    (the config's success rule) and ``counts_ci95`` (per status: the interval of its fraction)."""
    n = len(table)
    counts = {name: int((table["status"] == name).sum()) for name in STATUS_NAMES}
    k = int(table["success"].sum())
    return dict(counts_by_status=counts, counts_ci95={name: ci95(c, n) for name, c in counts.items()},
                success_count=k, success_fraction=k / n if n else float("nan"), success_ci95=ci95(k, n))


def build_manifest(plan, table, chunk_stats: list, session: dict | None) -> dict:
    cfg = plan.config
    sessions = read_sessions(plan.out)
    total_wall = float(sum(s["wall_s"] for s in chunk_stats))
    session = session or {}
    cls = plan.controller_cls
    return dict(
        name=cfg.name,
        fingerprint=cfg.fingerprint(),
        seed=cfg.seed,
        n_samples_total=plan.n_total,
        n_grid=cfg.n_grid,
        chunk_size=plan.chunk_size,
        n_chunks=plan.n_chunks,
        **fraction_fields(table),
        controller=dict(name=cfg.controller.name, cls=f"{cls.__module__}.{cls.__qualname__}",
                        builtin=CONTROLLERS.get(cfg.controller.name) is cls and cls.__module__.startswith("clx."),
                        **(dict(module=cfg.controller.module, source=source_of(cfg, "controller"))
                           if is_user_controller(cfg) else {})),
        trajectory=dict(name=cfg.trajectory_spec()[0], builtin=not is_user_trajectory(cfg),
                        module=cfg.trajectory.module, sampled=list(plan.trajectory_params),
                        source=source_of(cfg, "trajectory") if is_user_trajectory(cfg) else None),
        # the user's files that ran (path and sha256) or the Python objects given to clx.experiments.run
        user_code=user_code_record(cfg),
        facts=grid_point_facts(plan),
        # the folder's role in the report (report:) or the user's own claim (claim:), as configured
        **cfg.report_records(),
        # the rules that define the measured columns (clx/simulation/_decay.py, _lemma.py, _lyapunov.py), printed by the report
        rules=dict(MEASUREMENT_RULES, lemma=LEMMA_RULE, lyapunov=LYAPUNOV_RULE),
        git_commit=git_commit(),
        versions=versions(),
        device=device_info(),
        # this invocation (the process that merged)
        compile_time_s=session.get("compile_time_s"),
        run_time_s=session.get("run_time_s"),
        samples_computed=session.get("samples_computed"),
        samples_per_s=session.get("samples_per_s"),
        chunks_computed=session.get("chunks_computed"),
        chunks_resumed=session.get("chunks_resumed"),
        isolated=session.get("isolated"),
        worker_restarts=session.get("restarts"),
        peak_rss_mb=max(session.get("peak_rss_mb") or 0.0, peak_rss_mb()) if session.get("pid", os.getpid()) == os.getpid()
        else session.get("peak_rss_mb"),
        # all chunks, over every session and process
        all_chunks=dict(wall_s=total_wall, samples_per_s=plan.n_total / total_wall if total_wall > 0 else None,
                        # devices each chunk was split over (several values: a resume on another machine;
                        # the results agree to ~1e-11 across counts, bit for bit at one count)
                        devices=sorted({s["devices"] for s in chunk_stats if s.get("devices")})),
        sessions=sessions,
        merged=now(),
    )
