"""The radius search of a config with a ``search`` section (issue 27): per grid point (gain), the
largest ``|e(0)|`` shell from which the runs succeed at the stated confidence
(``clx.stats.search_radius``: doubling, then bisection), every probe recorded, with the theorem's
predicted radius (``clx.controllers._predicted_radius``) beside it.

One compiled batch program serves every probe of every grid point: the shell radius and the gains
are per-sample inputs, so a probe only changes the host arrays it is given. Probe ``m`` at grid
point ``g`` runs repetitions ``0 .. n_samples - 1`` of ``g`` (the same plants and directions at every
radius: common random numbers along the search).

The folder it writes (``clx.report.radius_report`` reads it, nothing else)::

    config.yaml      the resolved config
    search.json      per grid point: gains, R*, its bracket [lo, hi], censored, predicted radius,
                     every probe (radius, phase, n, k, Clopper-Pearson interval, passed); wall times
    probes.csv       the probes, one row each
    runs.parquet     every run of every probe: grid_point, probe, radius, sample, status, the
                     criterion's column, attracted / success, e_tail_max, e_final, theta_tilde_final
"""

from __future__ import annotations

import json
import math
import pathlib
import time

import jax
import numpy as np
import pandas as pd

from ..controllers._conditions import StackConstants
from ..controllers._predicted_radius import predicted_radius
from ..results._files import atomic_write_text
from ..simulation._simulate import STATUS_NAMES
from ..stats._radius_search import search_radius
from ._loading import load_config
from ._measure import compile_batch
from ._sampling import make_plan
from ._shells import place_on_shells

SEARCH_FILE = "search.json"
RUN_COLUMNS = ("attracted", "e_tail_max", "success", "e_final", "theta_tilde_final", "e0", "theta_tilde0")


def _load(config_or_path, overrides):
    cfg = load_config(config_or_path, overrides)
    if cfg.search is None:
        raise ValueError("the config has no search section (see docs/region.md)")
    if cfg.resolved_chunk_size != cfg.n_samples:  # one probe = one call of the compiled program
        base = config_or_path if not isinstance(config_or_path, (str, pathlib.Path)) else str(config_or_path)
        cfg = load_config(base, list(overrides) + [f"chunk_size={cfg.n_samples}"])
    return cfg


def swept_gain(plan) -> tuple[str | None, list]:
    """The first gain grid axis (name, values), or ``(None, [])``."""
    for path, s in plan.config.grid_axes():
        if path.startswith("controller.gains."):
            return path[len("controller.gains."):], [np.asarray(v).tolist() for v in s.params]
    return None, []


def radius_search(config_or_path, out, *, overrides=(), progress: bool = True) -> pathlib.Path:
    """Run the search of ``config_or_path`` (its ``search`` section) into folder ``out``; returns it."""
    say = print if progress else (lambda *a, **k: None)
    cfg = _load(config_or_path, overrides)
    out = pathlib.Path(out)
    out.mkdir(parents=True, exist_ok=True)
    plan = make_plan(cfg, out)
    sc, n = cfg.search, cfg.n_samples
    t0 = time.perf_counter()
    compiled = compile_batch(plan)
    say(f"clx search: {cfg.name}: compiled in {compiled.compile_time_s:.1f} s; {cfg.n_grid} grid point(s), "
        f"{n} runs per probe")
    consts = StackConstants.of(plan.system, plan.trajectory, plan.stack, plan.make_controller(
        plan.grid_point_gains(0)).filter_gain())
    gain_name, gain_values = swept_gain(plan)
    points, probe_rows, run_tables = [], [], []
    atomic_write_text(out / "config.yaml", cfg.to_yaml())

    def write(complete: bool):
        """The folder's files with the grid points searched so far (after each one: a run cut short
        keeps them; ``complete`` in search.json says whether every grid point is in)."""
        rows = [dict(row) for row in probe_rows[: sum(len(pt["probes"]) for pt in points)]]
        for row, rec in zip(rows, [p for pt in points for p in pt["probes"]]):
            row.update(ci_lo=rec["ci_lo"], ci_hi=rec["ci_hi"], passed=rec["passed"])
        pd.DataFrame(rows).to_csv(out / "probes.csv", index=False)
        pd.concat(run_tables[: len(rows)] or [pd.DataFrame()], ignore_index=True).to_parquet(out / "runs.parquet")
        doc = dict(name=cfg.name, controller=cfg.controller.name, theorem=getattr(plan.controller_cls, "theorem", None),
                   gain_name=gain_name, criterion=sc.criterion, threshold=sc.threshold, confidence=sc.confidence,
                   runs_per_probe=n, start=sc.start, r_max=sc.r_max, bisections=sc.bisections,
                   ball=None if cfg.success.attraction is None else cfg.success.attraction.ball,
                   settle_time=cfg.settle_time, torque_limit=None if cfg.actuator is None else cfg.actuator.torque_limit,
                   t1=cfg.t1, compile_s=compiled.compile_time_s, wall_s=time.perf_counter() - t0, complete=complete,
                   stack=dict(lambda_min=consts.lambda_min, lambda_d=consts.lambda_d, size=consts.size), points=points)
        atomic_write_text(out / SEARCH_FILE, json.dumps(doc, indent=1))
        return doc

    for g in range(cfg.n_grid):
        idx = g * n + np.arange(n, dtype=np.int64)
        base = plan.sample_inputs(idx)
        directions = plan.shell_directions(idx % n)
        qd0 = plan.desired_q0(base)
        t_point = time.perf_counter()

        def probe(radius, phase, g=g, base=base, directions=directions, qd0=qd0):
            inputs = place_on_shells({**base, "shell.e0": np.full(n, radius)}, directions, qd0)
            res = jax.device_get(compiled.fn(inputs))
            ok = np.asarray(res[sc.criterion], bool)
            table = {"grid_point": np.full(n, g), "probe": np.full(n, len(probe_rows)), "radius": np.full(n, radius),
                     "sample": idx, "status": np.asarray(STATUS_NAMES, dtype=object)[np.asarray(res["status"])]}
            for col in RUN_COLUMNS:
                if col in res:
                    table[col] = np.asarray(res[col])
            run_tables.append(pd.DataFrame(table))
            probe_rows.append(dict(grid_point=g, radius=radius, phase=phase, n=n, k=int(ok.sum())))
            say(f"  grid point {g}: |e(0)| = {radius:.4g}: {int(ok.sum())}/{n} {sc.criterion} ({phase})")
            return int(ok.sum())

        result = search_radius(probe, start=sc.start, r_max=sc.r_max, n=n, bisections=sc.bisections,
                               threshold=sc.threshold, confidence=sc.confidence)
        gains = plan.grid_point_gains(g)
        ctrl = plan.make_controller(gains)
        m1 = float(np.nanmin(base["m1"]))
        pred = predicted_radius(ctrl, lambda_min=consts.lambda_min, lambda_d=consts.lambda_d,
                                stack_size=consts.size, m1=m1)
        points.append(dict(grid_point=g, gains={k: np.asarray(v).tolist() for k, v in gains.items()},
                           gain=None if gain_name is None else gain_values[g], **result.as_dict(),
                           predicted_radius=None if math.isinf(pred) else pred, predicted_unbounded=math.isinf(pred),
                           wall_s=time.perf_counter() - t_point))
        say(f"clx search: grid point {g} ({gain_name}={points[-1]['gain']}): R* in [{result.lo:.4g}, {result.hi:.4g}]"
            f"{' (censored at r_max)' if result.censored else ''}; predicted {pred:.4g}")
        doc = write(complete=g == cfg.n_grid - 1)
    say(f"clx search: wrote {out} in {doc['wall_s']:.1f} s")
    return out
