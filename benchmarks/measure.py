"""The benchmark's measurements: scipy, the Python loop, vmap, sharded, the RK4 ceiling, the
solvers and stiff cases, the numba peers, the compile-cache probe. Each returns a dict for results.json."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np

from benchmarks.config import ATOL, ROOT, RTOL, STACK_TIMES, T1, batch_fn, inputs, one_run_fn, setup, state_vector
from benchmarks.machine import PeakRSS, say, timed


def bench_scipy(x: dict, n_runs: int) -> dict:
    from benchmarks import scipy_model

    finals, steps, walls = [], [], []
    for i in range(n_runs):
        t0 = time.perf_counter()
        y, s = scipy_model.run(x["q0"][i], x["theta"][i], t1=T1, stack_times=STACK_TIMES, rtol=RTOL, atol=ATOL)
        walls.append(time.perf_counter() - t0)
        finals.append(np.concatenate([y[0:4], y[16:21]]))
        steps.append(s)
    per_run = float(np.mean(walls))
    return dict(n_runs=n_runs, per_run_s=per_run, runs_per_s=1 / per_run, steps_mean=float(np.mean(steps)),
                finals=np.stack(finals))


def bench_python_loop(x: dict, n_runs: int, device) -> dict:
    import jax

    run = jax.jit(one_run_fn("FSFB"), device=device) if _jit_accepts_device() else jax.jit(one_run_fn("FSFB"))
    t0 = time.perf_counter()
    jax.block_until_ready(run(x["q0"][0], x["theta"][0]))
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    outs = [jax.block_until_ready(run(x["q0"][i], x["theta"][i])) for i in range(n_runs)]
    wall = time.perf_counter() - t0
    return dict(n_runs=n_runs, first_call_s=first, per_run_s=wall / n_runs, runs_per_s=n_runs / wall,
                steps_mean=float(np.mean([int(o["num_steps"]) for o in outs])))


def _jit_accepts_device() -> bool:
    return False  # inputs committed to device 0 decide placement (jax.jit(device=) is deprecated)


def _on(device, x: dict) -> dict:
    import jax

    return {k: jax.device_put(v, device) for k, v in x.items()}


def bench_vmap(controller: str, x: dict, n: int, device, repeats: int, solver=None) -> dict:
    import jax

    xs = _on(device, {k: v[:n] for k, v in x.items()})
    fn = jax.jit(batch_fn(controller, solver=solver))
    t0 = time.perf_counter()
    compiled = fn.lower(xs).compile()
    compile_s = time.perf_counter() - t0
    if repeats > 1 or n <= 256:
        jax.block_until_ready(compiled(xs))  # first execution: page in buffers, thread pool start
    with PeakRSS() as mem:
        wall, out = timed(compiled, xs, repeats=max(1, repeats))
    status = np.asarray(out["status"])
    return dict(controller=controller, solver=solver or "default", n=n, devices=1, compile_s=compile_s, wall_s=wall,
                runs_per_s=n / wall,
                per_run_ms=1e3 * wall / n, steps_mean=float(np.mean(np.asarray(out["num_steps"]))),
                ok=int(np.sum(status == 0)), peak_rss_mib=mem.peak_mib, out=out)


def bench_sharded(controller: str, x: dict, n: int, repeats: int, solver=None) -> dict:
    from clx.experiments import shard_batch

    sb = shard_batch(batch_fn(controller, solver=solver))
    xs = {k: v[:n] for k, v in x.items()}
    t0 = time.perf_counter()
    compiled = sb.lower(xs).compile()
    compile_s = time.perf_counter() - t0
    placed, _ = sb.place(xs)
    with PeakRSS() as mem:
        wall, out = timed(compiled, placed, repeats=max(1, repeats))
    return dict(controller=controller, solver=solver or "default", n=n, devices=sb.num_devices, compile_s=compile_s,
                wall_s=wall,
                runs_per_s=n / wall, per_run_ms=1e3 * wall / n,
                steps_mean=float(np.mean(np.asarray(out["num_steps"]))), peak_rss_mib=mem.peak_mib, out=out)


def bench_ceiling(x: dict, n: int, device, n_acc: int, clx_finals: np.ndarray | None, h: float | None = None) -> dict:
    """RK4 step chosen so that its final error vs a tight reference matches clx's (rtol 1e-6): the
    largest in a list that does, or ``h`` as given (its error is still measured and reported)."""
    import jax
    import jax.numpy as jnp

    import clx
    from benchmarks.ceiling import num_steps, rk4_run

    traj, stack, ctrl = setup("FSFB")
    xa = _on(device, {k: v[:n_acc] for k, v in x.items()})
    say(f"  reference: clx at rtol 1e-12, atol 1e-14 on {n_acc} runs")
    ref = jax.jit(batch_fn("FSFB", rtol=1e-12, atol=1e-14, max_steps=1_000_000))(xa)
    ref = state_vector(ref)
    clx_out = jax.jit(batch_fn("FSFB"))(xa)
    clx_err = float(np.max(np.abs(state_vector(clx_out) - ref)))

    def rk4_batch(h):
        def one(q0, theta):
            s = rk4_run(clx.systems.TwoLinkPlanar(theta=theta), ctrl, traj, stack, q0, jnp.zeros(5), t1=T1, h=h)
            return dict(q=s.q, dq=s.dq, theta_hat=s.ctrl)

        return jax.jit(lambda x: jax.vmap(one)(x["q0"], x["theta"]))

    tried = []
    chosen = None
    given = h is not None
    candidates = (h,) if given else (0.004, 0.0035, 0.003, 0.0025, 0.002, 0.0016, 0.00125, 0.001, 0.0008, 0.0006,
                                     0.0004, 0.0003)
    for step in candidates:
        err = float(np.max(np.abs(state_vector(rk4_batch(step)(xa)) - ref)))
        err = err if np.isfinite(err) else float("inf")
        tried.append(dict(h=step, steps=num_steps(stack, T1, step), max_abs_error=err))
        say(f"  RK4 h = {step}: final error {err:.3g} (clx at rtol 1e-6: {clx_err:.3g})")
        if err <= clx_err:
            chosen = step
            break
    if chosen is None:
        chosen = tried[-1]["h"]
    fn = rk4_batch(chosen)
    xs = _on(device, {k: v[:n] for k, v in x.items()})
    t0 = time.perf_counter()
    compiled = fn.lower(xs).compile()
    compile_s = time.perf_counter() - t0
    wall, _ = timed(compiled, xs)
    return dict(n=n, h=chosen, steps=num_steps(stack, T1, chosen), clx_max_abs_error=clx_err,
                rk4_max_abs_error=next(t["max_abs_error"] for t in tried if t["h"] == chosen), tried=tried,
                compile_s=compile_s, wall_s=wall, runs_per_s=n / wall, per_run_ms=1e3 * wall / n, n_acc=n_acc,
                h_given=given)


STIFF_CASES = {"default": {}, "k_theta = 10": {"k_theta": 10.0}, "Gamma x 10": {"gamma": 50.0},
               "k_n at 10x bounds": {"kn1": 0.125, "kn2": 2.384}}  # configs/exp_thm1_conditions.yaml
# On the k_n case Tsit5 needs ~1e6 steps per run and the CL-only IMEX solvers stall: not run.
VELOCITY_STIFF_ONLY = {"k_n at 10x bounds": ("kencarp5_arm", "rodas5", "rodas5p")}


def bench_solvers(x: dict, n_acc: int, device, quick: bool = False) -> dict:
    """Median steps and max final-state error (vs Tsit5 at rtol 1e-12) per solver at rtol 1e-6,
    and the steps of the stiff cases, on the first ``n_acc`` runs."""
    import jax

    xa = _on(device, {k: v[:n_acc] for k, v in x.items()})
    ref = state_vector(jax.jit(batch_fn("FSFB", rtol=1e-12, atol=1e-14, max_steps=1_000_000, solver="tsit5"))(xa))
    out = dict(n_runs=n_acc, rows=[])
    solvers = ("tsit5", "kencarp5", "rodas5") if quick else ("tsit5", "kencarp5", "kencarp5_arm", "kencarp4", "etdrk4",
                                                             "rodas5", "rodas5p")
    for solver in solvers:
        for case, gains in STIFF_CASES.items() if not quick else [("default", {})]:
            if solver not in VELOCITY_STIFF_ONLY.get(case, (solver,)):
                continue
            o = jax.jit(batch_fn("FSFB", solver=solver, gains=gains, max_steps=1_000_000))(xa)
            row = dict(solver=solver, case=case, steps_median=float(np.median(np.asarray(o["num_steps"]))),
                       ok=int(np.sum(np.asarray(o["status"]) == 0)))
            if case == "default":
                row["max_abs_error"] = float(np.max(np.abs(state_vector(o) - ref)))
            out["rows"].append(row)
            say(f"  {solver} {case}: {row['steps_median']:.0f} steps" + (
                f", final error {row['max_abs_error']:.2g}" if "max_abs_error" in row else ""))
    return out


def bench_peers(x: dict, n_runs: int) -> dict:
    try:
        from benchmarks import numba_model
    except ImportError as err:  # pragma: no cover
        return dict(error=str(err))
    if numba_model.numba is None:
        return dict(error="numba is not installed")
    out = dict(numbalsoda="numbalsoda does not build here (no Fortran compiler, no wheel for this platform)"
               if numba_model.numbalsoda is None else "installed")
    methods = ["LSODA", "RK45"] + (["numbalsoda"] if numba_model.numbalsoda is not None else [])
    q0s, thetas = np.asarray(x["q0"][:n_runs]), np.asarray(x["theta"][:n_runs])
    for m in methods:
        r = numba_model.peer_throughput(q0s, thetas, m, t1=T1, stack_times=STACK_TIMES, rtol=RTOL, atol=ATOL)
        r.pop("finals")
        out[m] = r
        say(f"  numba RHS + {m}: {r['runs_per_s']:.1f} runs/s on {r['processes']} processes "
            f"({1e3 * r['per_run_s_one_core']:.0f} ms per run per core), {r['steps_mean'] or 0:.0f} steps")
    return out


def compile_probe(n: int, cache: str | None) -> dict:
    """In this (fresh) process: time to trace and compile the FSFB batch of ``n`` runs, and to
    the first result of a 16-run batch, with the persistent cache at ``cache``."""
    t_start = time.perf_counter()
    import jax

    import clx
    from clx.experiments import enable_compilation_cache

    if cache:
        enable_compilation_cache(cache)
    x = inputs(n)
    xs = _on(jax.devices()[0], x)
    t0 = time.perf_counter()
    compiled = jax.jit(batch_fn("FSFB")).lower(xs).compile()
    compile_s = time.perf_counter() - t0
    del compiled
    return dict(n=n, compile_s=compile_s, import_and_compile_s=time.perf_counter() - t_start,
                jax_version=jax.__version__, clx=clx.__version__)


def run_probe(n: int, cache: str | None) -> dict:
    cmd = [sys.executable, "-m", "benchmarks.bench", "compile-probe", "--n", str(n)]
    if cache:
        cmd += ["--cache", cache]
    env = dict(os.environ, CLX_BENCH_DEVICES="1")
    env.pop("XLA_FLAGS", None)
    t0 = time.perf_counter()
    r = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise RuntimeError(f"compile probe failed:\n{r.stderr[-3000:]}")
    out = json.loads(r.stdout.strip().splitlines()[-1])
    out["process_wall_s"] = wall
    return out
