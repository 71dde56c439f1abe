"""Batched simulate + per-sample measurement: ``measure_sample`` is the one function that turns a
sample's inputs into its measurements (simulation, final errors, rates, certified rate, kappa,
stack floor, the config's success rule, histogram bins); ``batch_function`` vmaps it, and
``measure_chunk`` runs a chunk through it and lays the results out as table rows and arrays.

Success (the summary's ``success`` column) is the config's rule: status ok and the final errors
at most ``success.e_final`` / ``success.theta_tilde_final`` (a verdict's own rules are in
``clx.report._verdicts``).
"""

from __future__ import annotations

import dataclasses
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from ._cache import enable_compilation_cache
from .._caches import BoundedCache
from ..simulation._metrics import (
    corrected_claim_metrics,
    run_metrics,
    shifted_error_norm,
    stack_completion_time,
    stack_fixed_point,
    stack_floor,
    theta_star_reach,
    theta_star_tolerance,
)
from ..simulation._attraction import attraction_metrics
from ..simulation._decay import theorem_rate_metrics
from ..simulation._perturbation import Perturbation, PerturbationLevels
from ..simulation._sharding import shard_batch
from ..simulation._lyapunov import lyapunov_metrics, lyapunov_names
from ..simulation._lemma import lemma_metrics
from ..simulation._simulate import STATUS_NAMES, Solution, simulate
from ..stacks._stack import schedule
from ..systems._constants import joint_samples
from ..results._histograms import SIGNALS, count_bins
from ._columns import FLOAT_COLUMNS, INITIAL_COLUMNS, LEMMA_COLUMNS, LYAPUNOV_COLUMNS, THEOREM_COLUMNS
from ._sampling import Plan

_COMPILED = BoundedCache("compiled batch functions by Plan.cache_key()", 4)


def log10_bins(series, lo: float, hi: float, bins: int):
    """Bin index of ``log10 series`` in ``bins`` equal bins over ``[lo, hi]`` (traceable); values
    outside go to the edge bins, NaN (no value: the run failed before) to ``-1``."""
    b = jnp.floor((jnp.log10(series) - lo) / ((hi - lo) / bins))
    index = jnp.clip(jnp.nan_to_num(b, nan=0.0, posinf=bins - 1, neginf=0), 0, bins - 1)
    return jnp.where(jnp.isnan(series), -1, index).astype(jnp.int32)


@dataclasses.dataclass(frozen=True)
class SaveGrid:
    """A run's save times: the output grid merged with the recording instants (candidates, for an
    online policy), on the host; ``output_rows``: where the output grid lands."""

    ts: np.ndarray
    output_rows: np.ndarray


def save_grid(plan: Plan) -> SaveGrid:
    sched = schedule(plan.stack, plan.config.t1)
    recordings = plan.stack.host_window_times(sched.num_windows).reshape(-1)[np.asarray(sched.index, np.int64)]
    ts = np.concatenate([np.asarray(plan.ts, np.float64), recordings])
    order = np.argsort(ts, kind="stable")
    return SaveGrid(ts=ts[order], output_rows=np.argsort(order)[: len(plan.ts)])


def entry_times(plan: Plan, sol: Solution):
    """The instant of each stack entry (W, N): chosen by the run (online policy) or fixed."""
    if sol.stack_times is not None:
        return sol.stack_times
    return jnp.asarray(plan.stack.host_window_times(sol.stack_recorded.shape[0]))


def saved_at(sol: Solution, rows: np.ndarray) -> Solution:
    """``sol`` restricted to the saved rows ``rows``."""
    def pick(x):
        return None if x is None else jax.tree_util.tree_map(lambda a: a[rows], x)

    fields = ("ts", "q", "dq", "e", "theta_hat", "theta_tilde", "tau", "tau_f", "y_norm", "state")
    return eqx.tree_at(lambda s: [getattr(s, f) for f in fields], sol, [pick(getattr(sol, f)) for f in fields],
                       is_leaf=lambda x: x is None)


@dataclasses.dataclass(frozen=True)
class SampleRun:
    """One sample's run as the measurement sees it: the plant, law and trajectory it was built
    with, its solution at the output grid (``sol``) and at the grid plus the recording instants
    (``sol_all``), and the theorem's constants ``kappa`` and envelope rate (NaN: none)."""

    system: object
    controller: object
    trajectory: object
    sol_all: Solution
    sol: Solution
    kappa: object
    rate: object


def simulate_sample(plan: Plan, inputs: dict) -> SampleRun:
    """Build and simulate one sample (traceable; ``inputs`` as from ``Plan.sample_inputs``, one
    row): the one simulate call of a batch, read by ``measure_sample`` and by the falsification
    search (``clx.experiments.falsify``)."""
    cfg = plan.config
    system = eqx.tree_at(lambda s: s.theta, plan.system, inputs["theta"])
    gains = {**cfg.fixed_gains(), **{k: inputs[f"gain.{k}"] for k in plan.gain_names}}
    ctrl = plan.make_controller(gains)
    trajectory = plan.sample_trajectory(inputs)
    grid = save_grid(plan)
    # Saved at the output grid and at every recording instant (each already ends a segment of the
    # solve, so the extra saves take no step and change no value): the lemma and the a-priori floor
    # bound read the state there.
    sol_all = simulate(
        system, ctrl, trajectory, plan.stack, q0=inputs["q0"], theta_hat0=inputs["theta_hat0"],
        dq0=inputs["dq0"], t1=cfg.t1, ts=grid.ts, rtol=cfg.solver.rtol, atol=cfg.solver.atol,
        max_steps=cfg.solver.max_steps, divergence_bound=cfg.solver.divergence_bound,
        solver=cfg.solver.method, lockstep=cfg.solver.lockstep, dt0=cfg.solver.dt0, save_state=True,
        perturbation=sample_perturbation(plan, inputs),
        torque_limit=None if cfg.actuator is None else jnp.asarray(cfg.actuator.torque_limit, jnp.float64),
    )
    sol = saved_at(sol_all, grid.output_rows)
    try:
        kappa = jnp.asarray(ctrl.kappa(inputs["m1"], inputs["m2"], plan.n, plan.p), jnp.float64)
    except NotImplementedError:
        kappa = jnp.asarray(jnp.nan)
    rate = jnp.asarray(ctrl.envelope_rate(inputs["m1"], inputs["m2"], plan.n, plan.p, sol.lambda_min_stack),
                       jnp.float64)
    return SampleRun(system, ctrl, trajectory, sol_all, sol, kappa, rate)


def measure_sample(plan: Plan, inputs: dict) -> dict:
    """Simulate and measure one sample (traceable; ``inputs`` as from ``Plan.sample_inputs``,
    one row)."""
    cfg = plan.config
    run = simulate_sample(plan, inputs)
    system, ctrl, trajectory, sol_all, sol, kappa = (run.system, run.controller, run.trajectory, run.sol_all,
                                                     run.sol, run.kappa)
    lemma = lemma_metrics(ctrl, system, trajectory, sol_all, entry_times(plan, sol_all), joint_samples(plan.system))
    e_norm = jnp.linalg.norm(sol.e, axis=-1)
    th_norm = jnp.linalg.norm(sol.theta_tilde, axis=-1)
    metrics = run_metrics(sol.ts, e_norm, th_norm, sol.y_norm, kappa, sol.status)
    metrics.update(theorem_rate_metrics(sol.ts, e_norm, th_norm, sol.y_norm, kappa, run.rate, sol.status))
    success = sol.status == 0
    if cfg.success.e_final is not None:
        success &= metrics["e_final"] <= cfg.success.e_final
    if cfg.success.theta_tilde_final is not None:
        success &= metrics["theta_tilde_final"] <= cfg.success.theta_tilde_final
    if cfg.success.attraction is not None:  # the region's criterion, apart from the floor
        chosen_attraction = attraction_metrics(sol.ts, e_norm, sol.status, ball=cfg.success.attraction.ball,
                                               settle_time=cfg.settle_time)
    else:
        chosen_attraction = {}
    corrected = corrected_metrics(plan, sol, system.theta, kappa)
    lo, hi = cfg.output.hist_range
    series = jnp.stack([e_norm, th_norm, sol.y_norm])  # (signal, time), in SIGNALS order
    chosen = {}
    traj = dict(q=sol.q, dq=sol.dq, e=sol.e, tau=sol.tau, theta_hat=sol.theta_hat, theta_tilde=sol.theta_tilde,
                y_norm=sol.y_norm)
    if cfg.output.lyapunov:
        columns, lyapunov = lyapunov_metrics(ctrl, system, trajectory, sol, entry_times(plan, sol_all))
        chosen.update(columns)
        if lyapunov is not None:
            traj["lyapunov"] = lyapunov
    if plan.stack.online:  # the instants the policy kept, per slot (NaN: empty), and how many
        chosen.update(stack_count=jnp.sum(sol.stack_recorded[0]), stack_times=sol.stack_times[0])
    return dict(
        **chosen,
        **chosen_attraction,
        status=sol.status,
        success=success,
        t_end=sol.t_end,
        num_steps=sol.num_steps,
        assumption1=sol.assumption1,
        lambda_min_stack=sol.lambda_min_stack,
        stack_floor=stack_floor(sol.stack_Y, sol.stack_U, sol.stack_recorded, system.theta),
        kappa=kappa,
        y0_norm=sol.y_norm[0],
        e0=e_norm[0],
        theta_tilde0=th_norm[0],
        e_max=jnp.nanmax(e_norm),
        **metrics,
        **corrected,
        **lemma,
        bins=log10_bins(series, lo, hi, cfg.output.hist_bins),
        traj=traj,
    )


def sample_perturbation(plan: Plan, inputs: dict) -> Perturbation | None:
    """The sample's robustness inputs (``None`` without a ``perturbation`` section: the exact
    loop): its levels from ``inputs["perturbation.<level>"]``, its waveforms from its key."""
    if not plan.perturbed:
        return None
    names = PerturbationLevels.__dataclass_fields__
    levels = PerturbationLevels(**{k: inputs[f"perturbation.{k}"] for k in names})
    return Perturbation.from_key(inputs["perturbation_key"], levels, plan.n, plan.p,
                                 num_tones=plan.config.perturbation.num_tones)


def corrected_metrics(plan: Plan, sol, theta, kappa) -> dict:
    """SPEC section 7's per-sample columns (``CORRECTED_COLUMNS`` and ``ultimate_bound_holds``),
    about ``theta*`` of the active window at t1. The error vector about ``theta*`` comes from the
    saved norms (``shifted_error_norm``: no saved state, so the per-sample cost stays a few
    vector operations per saved time)."""
    cfg = plan.config
    theta_star = stack_fixed_point(sol.stack_Y, sol.stack_U, sol.stack_recorded)
    y_star = shifted_error_norm(sol.y_norm, sol.theta_tilde, sol.theta_hat, theta_star)
    period = None if plan.stack.refresh is None else float(plan.stack.refresh.period)
    if plan.stack.online:  # the stack's content is final at its last recording
        t_complete = jnp.max(jnp.where(sol.stack_recorded[0], sol.stack_times[0], 0.0))
    else:
        t_complete = stack_completion_time(jnp.asarray(plan.stack.times), sol.stack_recorded, period)
    out = corrected_claim_metrics(sol.ts, sol.theta_hat, y_star, sol.stack_Y, sol.stack_U, sol.stack_recorded,
                                  theta, kappa, t_complete, sol.status)
    out.pop("floor_final")  # = theta_tilde_final
    tol = theta_star_tolerance(theta, cfg.solver.rtol, cfg.solver.atol)
    dist = jnp.linalg.norm(sol.theta_hat - theta_star, axis=-1)
    return dict(**out, **theta_star_reach(sol.ts, dist, t_complete, tol), theta_star_tol=tol)


def lyapunov_series_names(plan: Plan) -> tuple[str, ...]:
    """The names along the last axis of the kept trajectories' ``lyapunov`` series (the law of the
    first sample; the names do not depend on gain values)."""
    inputs = {k: np.asarray(v)[0] for k, v in plan.sample_inputs(plan.chunk_indices(0)[0]).items()}
    gains = {**plan.config.fixed_gains(), **{k: inputs[f"gain.{k}"] for k in plan.gain_names}}
    return lyapunov_names(plan.make_controller(gains), plan.system, plan.sample_trajectory(inputs))


def batch_function(plan: Plan):
    """``inputs -> outputs``: ``measure_sample`` vmapped over the leading axis of every input.
    Wrap it with ``jax.jit`` (or ``clx.experiments.shard_batch``) and hand it to
    ``run_chunk(plan, c, executor=...)``."""
    return jax.vmap(lambda inputs: measure_sample(plan, inputs))


@dataclasses.dataclass(frozen=True)
class CompiledBatch:
    fn: object
    compile_time_s: float
    reused: bool
    devices: int = 1  # how many devices a chunk is split over


def compile_batch(plan: Plan) -> CompiledBatch:
    """``jax.jit(batch_function(plan))`` compiled ahead of time for the chunk shape (timed), split
    over this host's devices when it has several. Kept in a small in-process cache keyed by the
    config's fingerprint, so a rerun in the same process (a resume, a test) does not compile again
    (then ``reused`` and ``compile_time_s == 0``)."""
    key = plan.cache_key()
    if key in _COMPILED:
        return dataclasses.replace(_COMPILED.get(key), compile_time_s=0.0, reused=True)
    enable_compilation_cache()  # CLX_CACHE_DIR (default ~/.cache/clx/jax; "off" disables)
    example = plan.sample_inputs(plan.chunk_indices(0)[0])
    t0 = time.perf_counter()
    devices = jax.local_devices()[: max(1, plan.chunk_size)]  # never more devices than a chunk has runs
    if len(devices) > 1:  # the chunk's batch axis split over this host's devices
        fn = shard_batch(batch_function(plan), devices).compile(example)
    else:
        fn = jax.jit(batch_function(plan)).lower(example).compile()
    compiled = CompiledBatch(fn=fn, compile_time_s=time.perf_counter() - t0, reused=False, devices=len(devices))
    return _COMPILED.put(key, compiled)


@dataclasses.dataclass(frozen=True)
class ChunkResult:
    """One chunk's rows (``table``), its arrays for the ``.npz`` (histograms, trajectories), the
    wall time of its batch call and its counts by status."""

    table: pd.DataFrame
    arrays: dict
    n_valid: int
    wall_s: float
    counts: dict


def measure_chunk(plan: Plan, c: int, fn) -> ChunkResult:
    """Run chunk ``c`` of ``plan`` through the batch function ``fn`` and lay out its results;
    padding rows are dropped."""
    cfg = plan.config
    indices, n_valid = plan.chunk_indices(c)
    inputs = plan.sample_inputs(indices)
    t0 = time.perf_counter()
    out = jax.device_get(fn(inputs))
    wall = time.perf_counter() - t0
    v = slice(0, n_valid)
    idx = indices[v]
    grid_index = idx // cfg.n_samples

    status = np.asarray(out["status"])[v]
    cols = {"sample": idx.astype(np.int64)}
    if cfg.n_grid > 1:
        cols["grid_point"] = grid_index.astype(np.int64)
    cols["status"] = np.asarray(STATUS_NAMES, dtype=object)[status]
    cols["success"] = np.asarray(out["success"])[v].astype(bool)
    cols["assumption1"] = np.asarray(out["assumption1"])[v].astype(bool)
    cols["ultimate_bound_holds"] = np.asarray(out["ultimate_bound_holds"])[v].astype(bool)
    for name in FLOAT_COLUMNS + INITIAL_COLUMNS:
        cols[name] = np.asarray(out[name], np.float64)[v]
    cols["num_steps"] = np.asarray(out["num_steps"], np.int64)[v]
    if all(name in out for name in LYAPUNOV_COLUMNS):
        at, term = LYAPUNOV_COLUMNS
        cols[at] = np.asarray(out[at], np.float64)[v]
        cols[term] = np.asarray(out[term], np.int64)[v]
    if "attracted" in out:
        cols["attracted"] = np.asarray(out["attracted"])[v].astype(bool)
        cols["e_tail_max"] = np.asarray(out["e_tail_max"], np.float64)[v]
    if "stack_count" in out:
        cols["stack_count"] = np.asarray(out["stack_count"], np.int64)[v]
        for k, column in enumerate(np.asarray(out["stack_times"], np.float64)[v].T):
            cols[f"stack_t_{k}"] = column
    cols.update({k: val[v] for k, val in plan.input_columns(inputs).items()})
    cols["m1"], cols["m2"] = inputs["m1"][v], inputs["m2"][v]

    bins = np.asarray(out["bins"])[v]  # (S, signal, time)
    assert bins.shape[1] == len(SIGNALS)
    points, counts, missing = count_bins(bins, grid_index, cfg.output.hist_bins)
    arrays = dict(grid_points=points, counts=counts, missing=missing, n_samples=np.int64(len(idx)))
    keep = idx < cfg.output.n_trajectories
    if np.any(keep):
        arrays["traj_sample"] = idx[keep]
        for name, val in out["traj"].items():
            arrays[f"traj_{name}"] = np.asarray(val)[v][keep]
    counts = {name: int(np.sum(status == k)) for k, name in enumerate(STATUS_NAMES)}
    return ChunkResult(table=pd.DataFrame(cols), arrays=arrays, n_valid=int(n_valid), wall_s=wall, counts=counts)
