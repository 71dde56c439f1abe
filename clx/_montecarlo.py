"""Monte Carlo experiments: sample, simulate in chunks as one vmapped batch, measure, write.

Layout of a results folder ``DIR``::

    config.yaml          the resolved config (defaults filled in)
    plan.json            fingerprint of the config and the chunking (a resume must match it)
    chunks/              chunk-NNNNN.parquet (rows) + chunk-NNNNN.npz (histograms, trajectories,
                         stats); each written to a temporary name then os.replace'd, npz first,
                         so a chunk is finished iff its parquet exists
    sessions/            one JSON per process and invocation (compile/run time, memory)
    summary.parquet      one row per sample (merged from the chunks)
    timeseries.nc        quantile bands of |e|, |theta_tilde|, |y| over time (from histograms)
    trajectories.nc      full trajectories of the first samples
    manifest.json        versions, seed, git commit, device, times, counts by status
    plots/               rates.png, envelope_e.png, envelope_theta_tilde.png, envelope_y.png,
                         final_error.png, success_map.png (sweeps only)

Reproducibility: sample ``i`` is repetition ``j = i % n_samples`` at grid point
``g = i // n_samples``; its random inputs come from ``fold_in(PRNGKey(seed), j)``, folded again
with a fixed number per input name, so they depend on ``(seed, j)`` only: never on the chunk,
and the same at every grid point (common random numbers across a sweep).

XLA:CPU: ``run_experiment`` and the CLI set ``XLA_FLAGS=--xla_cpu_multi_thread_eigen=false``
before jax starts (see ``configure_xla_cpu``): without it a large vmapped chunk can deadlock.

Processes: ``run_experiment(..., process_index=k, process_count=m)`` runs the chunks
``c % m == k`` into the shared folder. After its own chunks, a process merges the results if
every chunk file exists; so the last process to finish merges (merging is idempotent, and a
later ``clx run`` on a finished folder re-merges without computing anything).
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import os
import pathlib
import platform
import resource
import subprocess
import sys
import time
import zlib

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._config import ConfigError, ExperimentConfig, Sampled, gain_fields, load_config

SIGNALS = ("e_norm", "theta_tilde_norm", "y_norm")
QUANTILES = (0.05, 0.25, 0.5, 0.75, 0.95)
METRIC_COLUMNS = ("e_final", "theta_tilde_final", "rate_e", "rate_theta", "rate_y", "certified_rate")
# Per-sample random inputs use at most this many (deduplicated) configurations for m1, m2.
KAPPA_MAX_POINTS = 4096
_COMPILED: dict = {}  # cache_key -> compiled batch function (see Plan.compiled)


def enable_x64() -> None:
    jax.config.update("jax_enable_x64", True)


EIGEN_FLAG = "--xla_cpu_multi_thread_eigen=false"
_EIGEN_WARNED = False


def configure_xla_cpu() -> bool:
    """Turn off XLA:CPU's multithreaded Eigen pool, unless ``XLA_FLAGS`` already decides it.

    With it on, executing a large vmapped chunk can wedge: every worker thread parks on a futex
    and the call never returns (seen with 1024-sample chunks of the theorem configs on jaxlib
    0.10.2; also PyAutoFit issues 1528/1530). Single-threaded Eigen costs nothing measurable
    here (the work is small matrices, batched). XLA reads the flag when the backend starts, so
    this must run before the first computation; returns False (and warns) when it is too late."""
    current = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_multi_thread_eigen" in current:
        return True
    try:
        from jax._src import xla_bridge

        started = bool(getattr(xla_bridge, "_backends", {}))
    except Exception:  # noqa: BLE001 (private API: assume not started)
        started = False
    if started:
        global _EIGEN_WARNED
        if jax.default_backend() == "cpu" and not _EIGEN_WARNED:
            _EIGEN_WARNED = True
            import warnings

            warnings.warn(f"jax's CPU backend started before clx could set XLA_FLAGS={EIGEN_FLAG}; large vmapped "
                          "chunks may hang (XLA:CPU Eigen thread pool). Set it in the environment before the first "
                          "jax computation.", RuntimeWarning, stacklevel=3)
        return False
    os.environ["XLA_FLAGS"] = (current + " " + EIGEN_FLAG).strip()
    return True


# ----------------------------------------------------------------------------------------------
# Property 1 bounds for many parameter vectors
# ----------------------------------------------------------------------------------------------


class InertiaBounds:
    """``m1, m2`` (extreme eigenvalues of ``M(q)`` over the joint range) for many ``theta``.

    Uses the configurations of ``clx.systems.inertia_bounds`` and that ``M`` is linear in theta
    (``Y theta`` is): ``M(q; theta) = sum_k theta_k B_k(q)`` with ``B = dM/dtheta``, evaluated
    once. Configurations giving the same ``B`` are merged (the two-link arm's ``M`` depends on
    ``q2`` alone). For many distinct ``theta`` at most ``max_points`` configurations are used."""

    def __init__(self, system, num: int = 66049, max_points: int = KAPPA_MAX_POINTS, seed: int = 0):
        self.system = system
        lo, hi = np.asarray(system.joint_range()).T
        n = system.n
        if n <= 2:  # the grid of inertia_bounds
            side = 2 * (int(round(num ** (1 / n))) // 2) + 1
            axes = [np.linspace(lo[j], hi[j], side) for j in range(n)]
            qs = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, n)
        else:
            rng = np.random.default_rng(seed)
            qs = lo + (hi - lo) * rng.random((num, n))
        theta0 = jnp.asarray(system.theta)

        def M_of(theta, q):
            return eqx.tree_at(lambda s: s.theta, system, theta).M(q)

        B = np.asarray(jax.jit(jax.vmap(jax.jacfwd(M_of), in_axes=(None, 0)))(theta0, jnp.asarray(qs)))
        M0 = np.asarray(jax.jit(jax.vmap(M_of, in_axes=(None, 0)))(theta0, jnp.asarray(qs)))
        self.linear = bool(np.allclose(np.einsum("gijk,k->gij", B, np.asarray(theta0)), M0, rtol=1e-10, atol=1e-12))
        self.qs = qs
        flat = np.round(B.reshape(B.shape[0], -1), 12)
        _, keep = np.unique(flat, axis=0, return_index=True)
        keep = np.sort(keep)
        self.B = B[keep]
        self.B_few = self.B
        if len(keep) > max_points:
            pick = np.random.default_rng(seed).choice(len(keep), max_points, replace=False)
            self.B_few = self.B[np.sort(pick)]
        self._cache: dict[bytes, tuple[float, float]] = {}

    def _direct(self, theta) -> tuple[float, float]:
        from ._system import inertia_bounds

        return inertia_bounds(eqx.tree_at(lambda s: s.theta, self.system, jnp.asarray(theta)))

    def __call__(self, thetas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        thetas = np.asarray(thetas, float)
        uniq, inverse = np.unique(thetas, axis=0, return_inverse=True)
        inverse = inverse.reshape(-1)
        m1 = np.empty(len(uniq))
        m2 = np.empty(len(uniq))
        todo = []
        for u, th in enumerate(uniq):
            hit = self._cache.get(th.tobytes())
            if hit is None:
                todo.append(u)
            else:
                m1[u], m2[u] = hit
        if todo:
            if not self.linear:
                for u in todo:
                    m1[u], m2[u] = self._direct(uniq[u])
            else:
                B = self.B if len(todo) <= 4 else self.B_few
                n = B.shape[1]
                block = max(1, int(4e6 // max(1, B.shape[0] * n * n)))
                idx = np.asarray(todo)
                for s in range(0, len(idx), block):
                    sel = idx[s : s + block]
                    eig = np.linalg.eigvalsh(np.einsum("gijk,sk->sgij", B, uniq[sel]))
                    m1[sel] = eig[..., 0].min(axis=1)
                    m2[sel] = eig[..., -1].max(axis=1)
            for u in todo:
                if len(self._cache) < 100_000:
                    self._cache[uniq[u].tobytes()] = (float(m1[u]), float(m2[u]))
        return m1[inverse], m2[inverse]


# ----------------------------------------------------------------------------------------------
# The plan: everything fixed before the first chunk
# ----------------------------------------------------------------------------------------------


def _name_key(name: str) -> int:
    return zlib.crc32(name.encode()) & 0x7FFFFFFF


def _draw(s: Sampled, key, shape, nominal):
    """One random draw of ``s`` with the entry shape ``shape`` (jax, traceable)."""
    dtype = jnp.float64
    if s.kind in ("uniform", "log_uniform", "normal"):
        a = jnp.broadcast_to(jnp.asarray(s.params[0], dtype), shape)
        b = jnp.broadcast_to(jnp.asarray(s.params[1], dtype), shape)
        if s.kind == "uniform":
            return a + (b - a) * jax.random.uniform(key, shape, dtype)
        if s.kind == "log_uniform":
            return jnp.exp(jnp.log(a) + (jnp.log(b) - jnp.log(a)) * jax.random.uniform(key, shape, dtype))
        return a + b * jax.random.normal(key, shape, dtype)
    if s.kind == "relative_uniform":
        r = jnp.broadcast_to(jnp.asarray(s.params[0], dtype), shape)
        return nominal * (1.0 + r * jax.random.uniform(key, shape, dtype, minval=-1.0, maxval=1.0))
    if s.kind == "relative_normal":
        r = jnp.broadcast_to(jnp.asarray(s.params[0], dtype), shape)
        return nominal * (1.0 + r * jax.random.normal(key, shape, dtype))
    if s.kind == "choice":
        values = jnp.asarray(np.stack(s.params), dtype)
        if values.shape[1:] == tuple(shape):
            return values[jax.random.randint(key, (), 0, values.shape[0])]
        idx = jax.random.randint(key, shape, 0, values.shape[0])  # scalar candidates, each entry
        return values[idx]
    raise ValueError(f"not a random kind: {s.kind}")


@dataclasses.dataclass
class Plan:
    """A validated experiment ready to run chunk by chunk (see ``run_chunk``).

    ``batch_fn(inputs) -> outputs`` is a plain ``jax.vmap`` of ``one_sample`` over the leading
    axis of every input: wrap it with ``jax.jit`` and shardings to spread a chunk over devices,
    and hand the result to ``run_chunk(plan, c, executor=...)``."""

    config: ExperimentConfig
    out: pathlib.Path
    system: object
    trajectory: object
    stack: object
    controller_cls: type
    controller_extra: dict
    ts: np.ndarray
    inputs_spec: dict  # input name -> (Sampled, entry shape, grid axis index or None)
    gain_names: list  # gains that vary per sample (random or grid)
    bounds: InertiaBounds
    _compiled: object = None
    compile_time_s: float = 0.0
    compile_cached: bool = False

    # -- sizes
    @property
    def n(self) -> int:
        return self.system.n

    @property
    def p(self) -> int:
        return self.system.p

    @property
    def chunk_size(self) -> int:
        return self.config.resolved_chunk_size

    @property
    def n_total(self) -> int:
        return self.config.n_total

    @property
    def n_chunks(self) -> int:
        return self.config.n_chunks

    def chunk_indices(self, c: int) -> tuple[np.ndarray, int]:
        """Sample indices of chunk ``c``, padded to ``chunk_size`` by repeating the last one."""
        if not 0 <= c < self.n_chunks:
            raise IndexError(f"chunk {c} out of range 0..{self.n_chunks - 1}")
        start = c * self.chunk_size
        stop = min(start + self.chunk_size, self.n_total)
        idx = np.arange(start, stop, dtype=np.int64)
        pad = self.chunk_size - len(idx)
        if pad:
            idx = np.concatenate([idx, np.full(pad, stop - 1, np.int64)])
        return idx, stop - start

    # -- inputs
    def _random_fn(self):
        if getattr(self, "_random_jit", None) is None:
            random_specs = {k: v for k, v in self.inputs_spec.items() if v[0].is_random}
            seed = self.config.seed
            nominal = jnp.asarray(self.system.theta, jnp.float64)

            def draw_one(j):
                key = jax.random.fold_in(jax.random.PRNGKey(seed), j)
                out = {}
                for name, (s, shape, _) in random_specs.items():
                    sub = jax.random.fold_in(key, _name_key(name))
                    out[name] = _draw(s, sub, shape, nominal)
                return out

            self._random_jit = jax.jit(jax.vmap(draw_one))
        return self._random_jit

    def sample_inputs(self, indices: np.ndarray) -> dict[str, np.ndarray]:
        """Per-sample inputs of the batch function (numpy, leading axis = samples)."""
        indices = np.asarray(indices, np.int64)
        cfg = self.config
        j = indices % cfg.n_samples
        g = indices // cfg.n_samples
        multi = np.unravel_index(g, cfg.grid_shape) if cfg.grid_shape else ()
        random = {k: np.asarray(v) for k, v in self._random_fn()(jnp.asarray(j)).items()}
        nominal = np.asarray(self.system.theta, float)
        out = {}
        for name, (s, shape, axis) in self.inputs_spec.items():
            B = len(indices)
            if s.is_random:
                value = random[name]
            elif s.kind == "nominal":
                value = np.broadcast_to(nominal, (B,) + shape)
            elif s.kind == "fixed":
                value = np.broadcast_to(s.params[0], (B,) + shape)
            else:  # grid
                values = np.stack([np.broadcast_to(v, shape) for v in s.params])
                value = values[multi[axis]]
            out[name] = np.ascontiguousarray(value, dtype=np.float64)
        out["m1"], out["m2"] = self.bounds(out["theta"])
        return out

    # -- the per-sample function
    def make_controller(self, gains: dict):
        return self.controller_cls(**self.controller_extra, **gains)

    def one_sample(self, inputs: dict) -> dict:
        """Simulate and measure one sample (traceable; vmapped by ``batch_fn``)."""
        from ._metrics import run_metrics, stack_floor
        from ._simulate import simulate

        cfg = self.config
        system = eqx.tree_at(lambda s: s.theta, self.system, inputs["theta"])
        gains = {**cfg.fixed_gains(), **{k: inputs[f"gain.{k}"] for k in self.gain_names}}
        ctrl = self.make_controller(gains)
        sol = simulate(
            system, ctrl, self.trajectory, self.stack, q0=inputs["q0"], theta_hat0=inputs["theta_hat0"],
            dq0=inputs["dq0"], t1=cfg.t1, ts=self.ts, rtol=cfg.solver.rtol, atol=cfg.solver.atol,
            max_steps=cfg.solver.max_steps, divergence_bound=cfg.solver.divergence_bound,
            solver=cfg.solver.method,
        )
        e_norm = jnp.linalg.norm(sol.e, axis=-1)
        th_norm = jnp.linalg.norm(sol.theta_tilde, axis=-1)
        try:
            kappa = jnp.asarray(ctrl.kappa(inputs["m1"], inputs["m2"], self.n, self.p), jnp.float64)
        except NotImplementedError:
            kappa = jnp.asarray(jnp.nan)
        metrics = run_metrics(sol.ts, e_norm, th_norm, sol.y_norm, kappa, sol.status)
        lo, hi = cfg.output.hist_range
        nb = cfg.output.hist_bins
        series = jnp.stack([e_norm, th_norm, sol.y_norm])  # (3, T)
        b = jnp.floor((jnp.log10(series) - lo) / ((hi - lo) / nb))
        bins = jnp.where(jnp.isnan(series), -1, jnp.clip(jnp.nan_to_num(b, nan=0.0, posinf=nb - 1, neginf=0), 0, nb - 1))
        return dict(
            status=sol.status,
            t_end=sol.t_end,
            num_steps=sol.num_steps,
            assumption1=sol.assumption1,
            lambda_min_stack=sol.lambda_min_stack,
            stack_floor=stack_floor(sol.stack_Y, sol.stack_U, sol.stack_recorded, system.theta),
            kappa=kappa,
            y0_norm=sol.y_norm[0],
            e_max=jnp.nanmax(e_norm),
            **metrics,
            bins=bins.astype(jnp.int32),
            traj=dict(q=sol.q, dq=sol.dq, e=sol.e, tau=sol.tau, theta_hat=sol.theta_hat, theta_tilde=sol.theta_tilde,
                      y_norm=sol.y_norm),
        )

    @property
    def batch_fn(self):
        return jax.vmap(self.one_sample)

    def cache_key(self) -> tuple:
        module = self.config.system.module
        stamp = os.stat(module).st_mtime_ns if module and os.path.exists(module) else None
        return (self.config.fingerprint(), stamp, bool(jax.config.jax_enable_x64))

    def compiled(self):
        """``jax.jit(batch_fn)`` compiled ahead of time for the chunk shape (timed). Kept in a
        small in-process cache keyed by the config's fingerprint, so a rerun in the same process
        (a resume, a test) does not compile again (``compile_time_s`` is then 0)."""
        if self._compiled is None:
            key = self.cache_key()
            if key in _COMPILED:
                self._compiled, self.compile_time_s, self.compile_cached = _COMPILED[key], 0.0, True
                return self._compiled
            from ._cache import enable_compilation_cache
            from ._sharding import shard_batch

            enable_compilation_cache()  # CLX_CACHE_DIR (default ~/.cache/clx/jax; "off" disables)
            example = self.sample_inputs(self.chunk_indices(0)[0])
            t0 = time.perf_counter()
            if jax.local_device_count() > 1:  # the chunk's batch axis split over this host's devices
                self._compiled = shard_batch(self.batch_fn).compile(example)
            else:
                self._compiled = jax.jit(self.batch_fn).lower(example).compile()
            self.compile_time_s = time.perf_counter() - t0
            while len(_COMPILED) >= 4:
                _COMPILED.pop(next(iter(_COMPILED)))
            _COMPILED[key] = self._compiled
        return self._compiled

    # -- tables
    def input_columns(self, inputs: dict) -> dict[str, np.ndarray]:
        cols = {}
        reserved = set(METRIC_COLUMNS) | {"sample", "status", "kappa", "success", "assumption1", "grid_point"}
        for name, (s, shape, _) in self.inputs_spec.items():
            if name == "dq0" and not self.config.sampling.violate_assumption1:
                continue
            base = name[len("gain."):] if name.startswith("gain.") else name
            if name.startswith("gain.") and base in reserved:
                base = f"gain_{base}"
            v = inputs[name]
            if not shape:
                cols[base] = v
            else:
                for ij in np.ndindex(*shape):
                    cols[base + "_" + "_".join(map(str, ij))] = v[(slice(None),) + ij]
        return cols


def make_plan(config: ExperimentConfig, out) -> Plan:
    """Build the plan of ``config`` writing to folder ``out`` (nothing is computed yet)."""
    enable_x64()
    system = config.build_system()
    trajectory = config.build_trajectory()
    stack = config.build_stack()
    cls = config.controller_class()
    extra = {"model": system} if getattr(cls, "needs_model", False) else {}
    n, p = system.n, system.p
    grid_axes = [path for path, _ in config.grid_axes()]
    spec = {}
    dims = {"q0": (n,), "theta": (p,), "theta_hat0": (p,), "dq0": (n,)}
    for name, s in config.sampling.entries().items():
        axis = grid_axes.index(f"sampling.{name}") if s.is_grid else None
        spec[name] = (s, dims[name], axis)
    gain_names = []
    for name, s in config.controller.gains.items():
        if s.kind == "fixed":
            continue
        axis = grid_axes.index(f"controller.gains.{name}") if s.is_grid else None
        spec[f"gain.{name}"] = (s, tuple(s.shape()), axis)
        gain_names.append(name)
    ts = np.linspace(0.0, config.t1, config.output.n_save)
    return Plan(
        config=config, out=pathlib.Path(out), system=system, trajectory=trajectory, stack=stack,
        controller_cls=cls, controller_extra=extra, ts=ts, inputs_spec=spec, gain_names=gain_names,
        bounds=InertiaBounds(system),
    )


# ----------------------------------------------------------------------------------------------
# Chunks: compute, write atomically, read back
# ----------------------------------------------------------------------------------------------


def _tmp(path: pathlib.Path) -> pathlib.Path:
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


def atomic_write_bytes(path: pathlib.Path, data: bytes) -> None:
    tmp = _tmp(path)
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def atomic_write_text(path: pathlib.Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def _atomic(path: pathlib.Path, writer) -> None:
    tmp = _tmp(path)
    writer(tmp)
    os.replace(tmp, path)


def chunk_path(out: pathlib.Path, c: int, ext: str) -> pathlib.Path:
    return pathlib.Path(out) / "chunks" / f"chunk-{c:05d}.{ext}"


def chunk_done(out, c: int) -> bool:
    return chunk_path(out, c, "parquet").exists() and chunk_path(out, c, "npz").exists()


def run_chunk(plan: Plan, c: int, *, executor=None) -> dict:
    """Simulate chunk ``c`` and write its files atomically; return its stats.

    ``executor``: a callable ``inputs -> outputs`` replacing ``plan.compiled()`` (e.g. a sharded
    ``jax.jit(plan.batch_fn)``). Padding rows are dropped; nothing else of the plan changes."""
    import pandas as pd

    from ._simulate import STATUS_NAMES

    indices, n_valid = plan.chunk_indices(c)
    inputs = plan.sample_inputs(indices)
    fn = executor if executor is not None else plan.compiled()
    t0 = time.perf_counter()
    out = jax.device_get(fn(inputs))
    wall = time.perf_counter() - t0
    cfg = plan.config
    v = slice(0, n_valid)
    idx = indices[v]

    status = np.asarray(out["status"])[v]
    cols = {"sample": idx.astype(np.int64)}
    if cfg.n_grid > 1:
        cols["grid_point"] = (idx // cfg.n_samples).astype(np.int64)
    cols["status"] = np.asarray(STATUS_NAMES, dtype=object)[status]
    success = status == 0
    e_final = np.asarray(out["e_final"])[v]
    th_final = np.asarray(out["theta_tilde_final"])[v]
    if cfg.success.e_final is not None:
        success &= e_final <= cfg.success.e_final
    if cfg.success.theta_tilde_final is not None:
        success &= th_final <= cfg.success.theta_tilde_final
    cols["success"] = success
    cols["assumption1"] = np.asarray(out["assumption1"])[v].astype(bool)
    for name in METRIC_COLUMNS + ("kappa", "lambda_min_stack", "stack_floor", "y0_norm", "e_max", "t_end"):
        cols[name] = np.asarray(out[name], np.float64)[v]
    cols["num_steps"] = np.asarray(out["num_steps"], np.int64)[v]
    cols.update({k: val[v] for k, val in plan.input_columns(inputs).items()})
    cols["m1"], cols["m2"] = inputs["m1"][v], inputs["m2"][v]
    table = pd.DataFrame(cols)

    # histograms of log10 |signal| per grid point present in the chunk
    bins = np.asarray(out["bins"])[v]  # (S, 3, T)
    g = idx // cfg.n_samples
    points = np.unique(g)
    nb, T = cfg.output.hist_bins, len(plan.ts)
    counts = np.zeros((len(points), len(SIGNALS), T, nb), np.int32)
    missing = np.zeros((len(points), len(SIGNALS), T), np.int32)
    local = np.searchsorted(points, g)
    S = len(idx)
    gi = np.broadcast_to(local[:, None, None], bins.shape)
    si = np.broadcast_to(np.arange(len(SIGNALS))[None, :, None], bins.shape)
    ti = np.broadcast_to(np.arange(T)[None, None, :], bins.shape)
    ok = bins >= 0
    np.add.at(counts, (gi[ok], si[ok], ti[ok], bins[ok]), 1)
    np.add.at(missing, (gi[~ok], si[~ok], ti[~ok]), 1)

    arrays = dict(grid_points=points, counts=counts, missing=missing, n_samples=np.int64(S))
    keep = idx < cfg.output.n_trajectories
    if np.any(keep):
        arrays["traj_sample"] = idx[keep]
        for name, val in out["traj"].items():
            arrays[f"traj_{name}"] = np.asarray(val)[v][keep]
    stats = dict(chunk=c, n_valid=int(n_valid), wall_s=wall, samples_per_s=n_valid / wall if wall > 0 else None,
                 pid=os.getpid(), host=platform.node(), finished=_now(),
                 counts={name: int(np.sum(status == k)) for k, name in enumerate(STATUS_NAMES)})
    arrays["stats"] = np.array(json.dumps(stats))

    chunks = pathlib.Path(plan.out) / "chunks"
    chunks.mkdir(parents=True, exist_ok=True)
    def write_npz(tmp):
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)

    _atomic(chunk_path(plan.out, c, "npz"), write_npz)
    _atomic(chunk_path(plan.out, c, "parquet"), lambda tmp: table.to_parquet(tmp, index=False))
    return stats


def _now() -> str:
    return datetime.datetime.now().astimezone().isoformat(timespec="seconds")


# ----------------------------------------------------------------------------------------------
# Merging
# ----------------------------------------------------------------------------------------------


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
        before = np.take_along_axis(cum, k[..., None], -1)[..., 0] - np.take_along_axis(counts, k[..., None], -1)[..., 0]
        inbin = np.take_along_axis(counts, k[..., None], -1)[..., 0]
        frac = np.where(inbin > 0, (target - before) / np.where(inbin > 0, inbin, 1), 0.5)
        x = lo + (k + np.clip(frac, 0, 1)) * width
        out[qi] = np.where(total > 0, 10.0**x, np.nan)
    return out


# Columns the plots and the printed summary read back (the rest stays on disk).
PLOT_COLUMNS = ("sample", "grid_point", "status", "success") + METRIC_COLUMNS + ("kappa", "lambda_min_stack")


def write_summary(out: pathlib.Path, n_chunks: int, n_total: int) -> None:
    """Stream the chunk tables, in chunk order (= sample order), into summary.parquet; check that
    they hold samples 0..n_total-1 exactly once. Memory: one chunk at a time."""
    import pyarrow as pa
    import pyarrow.parquet as pq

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


def read_summary(out, columns=PLOT_COLUMNS):
    """The summary table (only ``columns`` that exist; all columns with ``columns=None``)."""
    import pandas as pd
    import pyarrow.parquet as pq

    path = pathlib.Path(out) / "summary.parquet"
    if columns is not None:
        names = set(pq.read_schema(path).names)
        columns = [c for c in columns if c in names]
    return pd.read_parquet(path, columns=columns)


def merge_results(plan: Plan, session: dict | None = None) -> pathlib.Path:
    """Merge all chunk files into summary.parquet, timeseries.nc, trajectories.nc, plots and
    manifest.json (each written atomically). Raises if a chunk is missing or inconsistent.
    Streams the chunks: memory is one chunk plus the histograms and a few summary columns."""
    import xarray as xr

    cfg, out = plan.config, pathlib.Path(plan.out)
    missing = [c for c in range(plan.n_chunks) if not chunk_done(out, c)]
    if missing:
        raise RuntimeError(f"cannot merge {out}: chunks {missing[:10]}{'...' if len(missing) > 10 else ''} are missing")
    write_summary(out, plan.n_chunks, plan.n_total)
    table = read_summary(out)

    # histograms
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
    ds = xr.Dataset(data, coords=coords, attrs=dict(
        name=cfg.name, fingerprint=cfg.fingerprint(), hist_range_log10=[lo, hi],
        note="quantiles computed from merged histograms of log10 norms, linear within a bin"))
    _atomic(out / "timeseries.nc", lambda tmp: ds.to_netcdf(tmp, engine="h5netcdf"))

    if trajs:
        sample = np.concatenate(trajs.pop("sample"))
        order = np.argsort(sample)
        arr = {k: np.concatenate(v)[order] for k, v in trajs.items()}
        sample = sample[order]
        status = table["status"].to_numpy()[sample].astype(str)
        joint, param = ("sample", "time", "joint"), ("sample", "time", "param")
        tds = xr.Dataset(
            {
                "q": (joint, arr["q"]), "dq": (joint, arr["dq"]), "e": (joint, arr["e"]), "tau": (joint, arr["tau"]),
                "theta_hat": (param, arr["theta_hat"]), "theta_tilde": (param, arr["theta_tilde"]),
                "y_norm": (("sample", "time"), arr["y_norm"]),
                "e_norm": (("sample", "time"), np.linalg.norm(arr["e"], axis=-1)),
                "theta_tilde_norm": (("sample", "time"), np.linalg.norm(arr["theta_tilde"], axis=-1)),
                "status": (("sample",), status),
            },
            coords=dict(sample=sample, time=plan.ts, joint=np.arange(plan.n), param=np.arange(plan.p)),
            attrs=dict(name=cfg.name, fingerprint=cfg.fingerprint()),
        )
        _atomic(out / "trajectories.nc", lambda tmp: tds.to_netcdf(tmp, engine="h5netcdf"))

    if cfg.output.plots:
        from ._plots import write_plots

        write_plots(out, table, ds, cfg)

    manifest = build_manifest(plan, table, chunk_stats, session)
    atomic_write_text(out / "manifest.json", json.dumps(manifest, indent=2, default=str))
    for stale in (out / "chunks").glob(".*.tmp-*"):
        try:
            stale.unlink()
        except OSError:
            pass
    return out


def _git_commit() -> str | None:
    here = pathlib.Path(__file__).resolve().parent
    try:
        r = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10)
        return r.stdout.strip() or None if r.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def _versions() -> dict:
    from importlib import metadata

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


def build_manifest(plan: Plan, table, chunk_stats: list, session: dict | None) -> dict:
    from ._simulate import STATUS_NAMES

    cfg = plan.config
    sessions = []
    for f in sorted((pathlib.Path(plan.out) / "sessions").glob("*.json")):
        try:
            sessions.append(json.loads(f.read_text()))
        except (OSError, json.JSONDecodeError):
            pass
    total_wall = float(sum(s["wall_s"] for s in chunk_stats))
    session = session or {}
    return dict(
        name=cfg.name,
        fingerprint=cfg.fingerprint(),
        seed=cfg.seed,
        n_samples_total=plan.n_total,
        n_grid=cfg.n_grid,
        chunk_size=plan.chunk_size,
        n_chunks=plan.n_chunks,
        counts_by_status={name: int((table["status"] == name).sum()) for name in STATUS_NAMES},
        success_fraction=float(table["success"].mean()),
        git_commit=_git_commit(),
        versions=_versions(),
        device=dict(
            jax_devices=[str(d) for d in jax.devices()],
            jax_backend=jax.default_backend(),
            processor=platform.processor() or platform.machine(),
            cpu_count=os.cpu_count(),
            platform=platform.platform(),
        ),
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
        all_chunks=dict(wall_s=total_wall, samples_per_s=plan.n_total / total_wall if total_wall > 0 else None),
        sessions=sessions,
        merged=_now(),
    )


# ----------------------------------------------------------------------------------------------
# The experiment
# ----------------------------------------------------------------------------------------------


def default_out(config: ExperimentConfig) -> pathlib.Path:
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    return pathlib.Path("runs") / f"{config.name}-{stamp}"


def prepare_folder(plan: Plan) -> None:
    """Create the folder, or check that an existing one holds this very experiment."""
    out = pathlib.Path(plan.out)
    cfg = plan.config
    info = dict(fingerprint=cfg.fingerprint(), n_total=plan.n_total, chunk_size=plan.chunk_size,
                n_chunks=plan.n_chunks, n_grid=cfg.n_grid)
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
    atomic_write_text(out / "config.yaml", cfg.to_yaml())


def pending_chunks(plan: Plan, process_index: int = 0, process_count: int = 1) -> list[int]:
    return [c for c in range(plan.n_chunks) if c % process_count == process_index and not chunk_done(plan.out, c)]


def _worker_main(config_dict, out, process_index, process_count, queue):
    """Body of the supervised worker process: compile, run the pending chunks, report each."""
    import traceback

    try:
        configure_xla_cpu()
        enable_x64()
        plan = make_plan(load_config(config_dict), out)
        todo = pending_chunks(plan, process_index, process_count)
        plan.compiled()
        queue.put(("compiled", plan.compile_time_s))
        hang = os.environ.get("CLX_FAULT_HANG_ONCE")  # fault injection for the tests: "<chunk>:<marker file>"
        for c in todo:
            queue.put(("begin", c))
            if hang and int(hang.split(":", 1)[0]) == c and not os.path.exists(hang.split(":", 1)[1]):
                pathlib.Path(hang.split(":", 1)[1]).touch()
                time.sleep(10**6)
            queue.put(("chunk", run_chunk(plan, c)))
        queue.put(("done", peak_rss_mb()))
    except BaseException:  # noqa: BLE001 (everything goes back to the supervisor)
        queue.put(("error", traceback.format_exc()))


class WorkerFailed(RuntimeError):
    """The supervised worker failed (an exception, a crash, or too many hangs)."""


def _cpu_seconds(proc) -> float | None:
    """User + system CPU time of a process, all threads (None when unknown)."""
    try:
        import psutil

        t = psutil.Process(proc.pid).cpu_times()
        return float(t.user + t.system)
    except Exception:  # noqa: BLE001 (gone, or psutil missing: no stall detection)
        return None


def _supervise(plan: Plan, process_index, process_count, *, say, bar, chunk_timeout, stall_timeout=60.0,
               max_restarts=5) -> dict:
    """Run this process's pending chunks in a spawned worker process and watch it.

    The XLA:CPU deadlock (see ``configure_xla_cpu``) leaves every thread of the worker asleep, so
    a worker whose CPU time has not grown for ``stall_timeout`` seconds is taken for hung, killed
    and replaced; the new worker resumes from the saved chunks. ``chunk_timeout`` (seconds, off by
    default) also limits the wall time of one chunk (doubled after each restart). Returns the
    session statistics summed over the workers."""
    import multiprocessing as mp
    import queue as queue_mod

    ctx = mp.get_context("spawn")
    totals = dict(compile_time_s=0.0, run_time_s=0.0, samples_computed=0, chunks_computed=0, restarts=0,
                  peak_rss_mb=0.0, hung_chunks=[])
    scale = 1.0

    def give_up(why):
        raise WorkerFailed(f"{why}; {totals['restarts']} restarts so far. The saved chunks are kept: rerun the "
                           "same command to resume, or run with --in-process / a larger --chunk-timeout")

    config_dict = plan.config.to_dict()
    while pending_chunks(plan, process_index, process_count):
        q = ctx.Queue()
        proc = ctx.Process(target=_worker_main, args=(config_dict, str(plan.out), process_index, process_count, q),
                           daemon=True)
        proc.start()
        current, deadline = "start-up", None
        cpu_mark, cpu_mark_time = None, time.monotonic()
        try:
            while True:
                try:
                    kind, value = q.get(timeout=1.0)
                except queue_mod.Empty:
                    if not proc.is_alive():
                        totals["restarts"] += 1
                        if totals["restarts"] > max_restarts:
                            give_up(f"the worker died (exit code {proc.exitcode}) at chunk {current}")
                        say(f"\nclx: the worker died (exit code {proc.exitcode}) at chunk {current}; restarting it")
                        break
                    now = time.monotonic()
                    cpu = _cpu_seconds(proc)
                    if cpu is not None and (cpu_mark is None or cpu - cpu_mark >= 1.0):
                        cpu_mark, cpu_mark_time = cpu, now
                    stalled = cpu is not None and now - cpu_mark_time > stall_timeout
                    late = deadline is not None and now > deadline
                    if stalled or late:
                        totals["restarts"] += 1
                        totals["hung_chunks"].append(current)
                        why = (f"used no CPU for {stall_timeout:.0f} s" if stalled
                               else f"ran past its {chunk_timeout * scale:.0f} s limit")
                        say(f"\nclx: the worker {why} at chunk {current} (XLA:CPU hang); restarting it, it resumes "
                            "from the saved chunks")
                        proc.kill()
                        proc.join()
                        scale *= 2
                        if totals["restarts"] > max_restarts:
                            give_up(f"the worker hung at chunk {current}")
                        break
                    continue
                if kind == "compiled":
                    totals["compile_time_s"] += value
                    say(f"clx: worker compiled the batched run in {value:.1f} s")
                elif kind == "begin":
                    current = value
                    bar.set_postfix_str(f"chunk {value}")
                    deadline = time.monotonic() + chunk_timeout * scale if chunk_timeout else None
                elif kind == "chunk":
                    totals["run_time_s"] += value["wall_s"]
                    totals["samples_computed"] += value["n_valid"]
                    totals["chunks_computed"] += 1
                    bar.update(value["n_valid"])
                elif kind == "done":
                    totals["peak_rss_mb"] = max(totals["peak_rss_mb"], value)
                    proc.join()
                    break
                elif kind == "error":
                    proc.join()
                    raise WorkerFailed(f"the worker failed:\n{value}")
        finally:
            if proc.is_alive():
                proc.kill()
                proc.join()
    return totals


def run_experiment(config_or_path, out=None, *, overrides=(), progress=True, process_index: int = 0,
                   process_count: int = 1, executor=None, isolate: bool = False,
                   chunk_timeout: float | None = None, stall_timeout: float = 60.0) -> pathlib.Path:
    """Run (or resume) an experiment into folder ``out`` and return the folder.

    ``config_or_path``: a YAML path, a mapping or an ``ExperimentConfig``; ``overrides``:
    ``["a.b=value", ...]``. Chunks already in the folder are skipped; this process runs the
    chunks ``c % process_count == process_index``. The results are merged when every chunk file
    exists (by whichever process finishes last). ``executor``: see ``run_chunk``.

    ``isolate=True`` (the CLI's default) computes the chunks in a spawned worker process watched
    by this one: a worker that uses no CPU for ``stall_timeout`` seconds (or, if given, spends
    more than ``chunk_timeout`` seconds on one chunk) is taken for an XLA:CPU hang and replaced
    by a new worker that resumes (see ``_supervise``)."""
    configure_xla_cpu()
    enable_x64()
    if not 0 <= process_index < process_count:
        raise ValueError(f"need 0 <= process_index < process_count, got {process_index}, {process_count}")
    config = load_config(config_or_path, overrides)
    out = pathlib.Path(out) if out is not None else default_out(config)
    plan = make_plan(config, out)
    prepare_folder(plan)
    todo = pending_chunks(plan, process_index, process_count)
    mine = [c for c in range(plan.n_chunks) if c % process_count == process_index]
    say = (lambda *a: print(*a, file=sys.stderr, flush=True)) if progress else (lambda *a: None)
    say(f"clx: {config.name}: {plan.n_total} samples in {plan.n_chunks} chunks of {plan.chunk_size} -> {out}")
    if len(mine) > len(todo):
        say(f"clx: resuming: {len(mine) - len(todo)} of {len(mine)} chunks already done")
    session = dict(process_index=process_index, process_count=process_count, pid=os.getpid(), host=platform.node(),
                   started=_now(), isolated=bool(isolate and executor is None), compile_time_s=0.0,
                   compile_cached=False, run_time_s=0.0, samples_computed=0, chunks_computed=0,
                   chunks_resumed=len(mine) - len(todo), restarts=0)
    if todo:
        from tqdm.auto import tqdm

        n_todo = sum(plan.chunk_indices(c)[1] for c in todo)
        bar = tqdm(total=n_todo, unit="sample", desc=config.name, disable=not progress, dynamic_ncols=True,
                   file=sys.stderr)
        try:
            if isolate and executor is None:
                say(f"clx: computing in a watched worker process ({plan.chunk_size} samples per chunk)...")
                totals = _supervise(plan, process_index, process_count, say=say, bar=bar, chunk_timeout=chunk_timeout,
                                    stall_timeout=stall_timeout)
                session.update(totals)
            else:
                if executor is None:
                    say(f"clx: compiling the batched run ({plan.chunk_size} samples per chunk)...")
                    plan.compiled()
                    say("clx: compiled function reused" if plan.compile_cached
                        else f"clx: compiled in {plan.compile_time_s:.1f} s")
                session.update(compile_time_s=plan.compile_time_s, compile_cached=plan.compile_cached)
                for k, c in enumerate(todo):
                    bar.set_postfix_str(f"chunk {k + 1}/{len(todo)}")
                    stats = run_chunk(plan, c, executor=executor)
                    session["run_time_s"] += stats["wall_s"]
                    session["samples_computed"] += stats["n_valid"]
                    session["chunks_computed"] += 1
                    bar.update(stats["n_valid"])
        finally:
            bar.close()
            run_time = session["run_time_s"]
            session.update(finished=_now(), peak_rss_mb=max(session.get("peak_rss_mb") or 0.0, peak_rss_mb()),
                           samples_per_s=session["samples_computed"] / run_time if run_time > 0 else None)
            stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S-%f")
            atomic_write_text(out / "sessions" / f"{stamp}-p{process_index}.json", json.dumps(session, indent=2))
    else:
        session.update(samples_per_s=None, peak_rss_mb=peak_rss_mb())
    if all(chunk_done(out, c) for c in range(plan.n_chunks)):
        say("clx: merging results...")
        merge_results(plan, session)
    else:
        left = [c for c in range(plan.n_chunks) if not chunk_done(out, c)]
        say(f"clx: {len(left)} chunks of other processes are not finished; the last process to finish merges")
    return out
