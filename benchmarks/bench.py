"""clx benchmarks, side by side on one config, in one run.

    python -m benchmarks.bench               # full run: writes benchmarks/RESULTS.md, results.json, scaling.png
    python -m benchmarks.bench --quick       # smoke test (small N, few repeats), writes to --out
    python -m benchmarks.bench million       # the 10^6-run default-config job, chunked (see --help)
    clx bench [...]                          # the same, from the command line tool

Config: Theorem 1's FSFB law with its default gains, the default stack (20 instants on
[0.5, 5] s), t1 = 20 s, rtol = 1e-6, atol = 1e-8; q0 ~ U(-0.5, 0.5) rad per joint, plant theta
within +-20 % of nominal, theta_hat0 = 0 (configs/default.yaml's sampling). Compared:

- scipy: ``solve_ivp`` (RK45, same tolerances) over a numpy model, one run at a time
  (benchmarks/scipy_model.py); a few runs, per-run cost extrapolated;
- a Python loop over a jitted single ``clx.simulate``;
- ``clx.simulate`` under ``jax.vmap`` at N = 1 ... 16384 on one device (compile timed apart);
  the same batch sharded over all host devices (clx.experiments.shard_batch);
- fixed-step RK4 fused into ``lax.scan`` at matched final accuracy (benchmarks/ceiling.py).

The process splits the host into one XLA device per core (``--xla_force_host_platform_device_count``)
before importing jax, so that the sharded rows can use every core; the vmap rows run on device 0.
Like ``clx run``, it sets ``--xla_cpu_multi_thread_eigen=false`` (see clx.experiments.configure_xla_cpu).
"""

from __future__ import annotations

import os
import sys

if "jax" not in sys.modules:
    _flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in _flags and os.environ.get("CLX_BENCH_DEVICES", "auto") != "1":
        count = os.environ.get("CLX_BENCH_DEVICES", "auto")
        count = str(os.cpu_count() or 1) if count == "auto" else count
        _flags = os.environ["XLA_FLAGS"] = f"{_flags} --xla_force_host_platform_device_count={count}".strip()
    if "xla_cpu_multi_thread_eigen" not in _flags:  # as clx run does (clx.experiments.configure_xla_cpu)
        os.environ["XLA_FLAGS"] = f"{_flags} --xla_cpu_multi_thread_eigen=false".strip()
os.environ.setdefault("JAX_ENABLE_X64", "1")

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import pathlib  # noqa: E402
import platform  # noqa: E402
import subprocess  # noqa: E402
import tempfile  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parent

T1, RTOL, ATOL = 20.0, 1e-6, 1e-8
STACK_TIMES = np.linspace(0.5, 5.0, 20)
CONTROLLERS = ("FSFB", "OFBGradient", "OFBComposite")


# ----------------------------------------------------------------------------------------------
# machine, memory, timing helpers
# ----------------------------------------------------------------------------------------------


def machine_info() -> dict:
    import jax

    model = platform.processor() or platform.machine()
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        import psutil

        mem_gib = psutil.virtual_memory().total / 2**30
    except Exception:
        mem_gib = None
    from importlib import metadata

    versions = {}
    for pkg in ("jax", "jaxlib", "diffrax", "equinox", "numpy", "scipy"):
        try:
            versions[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            versions[pkg] = None
    return dict(
        cpu=model, cores=os.cpu_count(), memory_gib=mem_gib, platform=platform.platform(),
        python=platform.python_version(), versions=versions, backend=jax.default_backend(),
        devices=[str(d) for d in jax.devices()], device_kind=jax.devices()[0].device_kind,
        date=datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        load_average=os.getloadavg() if hasattr(os, "getloadavg") else None,
    )


class PeakRSS:
    """Peak resident memory of this process while the block runs (sampled every 20 ms)."""

    def __enter__(self):
        import psutil

        self._proc = psutil.Process()
        self.peak = self._proc.memory_info().rss
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def _run(self):
        while not self._stop.wait(0.02):
            self.peak = max(self.peak, self._proc.memory_info().rss)

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, self._proc.memory_info().rss)

    @property
    def peak_mib(self) -> float:
        return self.peak / 2**20


def timed(fn, *args, repeats: int = 1):
    """Best wall time of ``repeats`` calls (results blocked on) and the last result."""
    import jax

    best, out = float("inf"), None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return best, out


def say(*a):
    print(*a, file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------------------------
# the benchmark config
# ----------------------------------------------------------------------------------------------


def inputs(n: int, seed: int = 0) -> dict:
    from benchmarks.scipy_model import THETA

    rng = np.random.default_rng(seed)
    return dict(
        q0=rng.uniform(-0.5, 0.5, (n, 2)),
        theta=THETA * (1 + rng.uniform(-0.2, 0.2, (n, 5))),
    )


def setup(controller: str = "FSFB"):
    import jax.numpy as jnp

    import clx

    traj = clx.trajectories.SinusoidRamp()
    stack = clx.Stack(times=jnp.asarray(STACK_TIMES))
    ctrl = getattr(clx.controllers, controller)()
    return traj, stack, ctrl


def one_run_fn(controller: str = "FSFB", *, rtol=RTOL, atol=ATOL, max_steps=100_000, full_state=False, solver=None,
               gains=None):
    """``(q0, theta) -> final state summary`` of one clx run (traceable). ``solver``: a name in
    ``clx.SOLVERS`` (``None``: clx's default); ``gains``: FSFB-style overrides (stiff cases)."""
    import jax.numpy as jnp

    import clx

    traj, stack, ctrl = setup(controller)
    if gains:
        ctrl = getattr(clx.controllers, controller)(**gains)

    def run(q0, theta):
        system = clx.systems.TwoLinkPlanar(theta=theta)
        sol = clx.simulate(system, ctrl, traj, stack, q0=q0, theta_hat0=jnp.zeros(5), t1=T1, n_save=2,
                           rtol=rtol, atol=atol, max_steps=max_steps, solver=solver)
        out = dict(q=sol.q[-1], dq=sol.dq[-1], theta_hat=sol.theta_hat[-1], status=sol.status, num_steps=sol.num_steps)
        if full_state:
            out["final_state"] = sol.final_state
        return out

    return run


def batch_fn(controller: str = "FSFB", **kw):
    import jax

    run = one_run_fn(controller, **kw)
    return lambda x: jax.vmap(run)(x["q0"], x["theta"])


def state_vector(out) -> np.ndarray:
    """Final (q, dq, theta_hat) as one array per run."""
    return np.concatenate([np.asarray(out["q"]), np.asarray(out["dq"]), np.asarray(out["theta_hat"])], axis=-1)


# ----------------------------------------------------------------------------------------------
# the measurements
# ----------------------------------------------------------------------------------------------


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


def bench_sharded(controller: str, x: dict, n: int, repeats: int) -> dict:
    import jax

    from clx.experiments import shard_batch

    sb = shard_batch(batch_fn(controller))
    xs = {k: v[:n] for k, v in x.items()}
    t0 = time.perf_counter()
    compiled = sb.lower(xs).compile()
    compile_s = time.perf_counter() - t0
    placed, _ = sb.place(xs)
    with PeakRSS() as mem:
        wall, out = timed(compiled, placed, repeats=max(1, repeats))
    return dict(controller=controller, n=n, devices=sb.num_devices, compile_s=compile_s, wall_s=wall,
                runs_per_s=n / wall, per_run_ms=1e3 * wall / n,
                steps_mean=float(np.mean(np.asarray(out["num_steps"]))), peak_rss_mib=mem.peak_mib, out=out)


def bench_ceiling(x: dict, n: int, device, n_acc: int, clx_finals: np.ndarray | None) -> dict:
    """RK4 step chosen so that its final error vs a tight reference matches clx's (rtol 1e-6)."""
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
    for h in (0.004, 0.0035, 0.003, 0.0025, 0.002, 0.0016, 0.00125, 0.001, 0.0008, 0.0006, 0.0004, 0.0003):
        err = float(np.max(np.abs(state_vector(rk4_batch(h)(xa)) - ref)))
        err = err if np.isfinite(err) else float("inf")
        tried.append(dict(h=h, steps=num_steps(stack, T1, h), max_abs_error=err))
        say(f"  RK4 h = {h}: final error {err:.3g} (clx at rtol 1e-6: {clx_err:.3g})")
        if err <= clx_err:
            chosen = h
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
                compile_s=compile_s, wall_s=wall, runs_per_s=n / wall, per_run_ms=1e3 * wall / n, n_acc=n_acc)


STIFF_CASES = {"default": {}, "k_theta = 10": {"k_theta": 10.0}, "Gamma x 10": {"gamma": 50.0},
               "k_n at 10x bounds": {"kn1": 0.125, "kn2": 2.384}}  # configs/exp_thm1_conditions.yaml
# On the k_n case Tsit5 needs ~1e6 steps per run and the CL-only IMEX solvers stall: not run.
VELOCITY_STIFF_ONLY = {"k_n at 10x bounds": ("kencarp5_arm",)}


def bench_solvers(x: dict, n_acc: int, device, quick: bool = False) -> dict:
    """Median steps and max final-state error (vs Tsit5 at rtol 1e-12) per solver at rtol 1e-6,
    and the steps of the stiff cases, on the first ``n_acc`` runs."""
    import jax

    xa = _on(device, {k: v[:n_acc] for k, v in x.items()})
    ref = state_vector(jax.jit(batch_fn("FSFB", rtol=1e-12, atol=1e-14, max_steps=1_000_000, solver="tsit5"))(xa))
    out = dict(n_runs=n_acc, rows=[])
    solvers = ("tsit5", "kencarp5") if quick else ("tsit5", "kencarp5", "kencarp5_arm", "kencarp4", "etdrk4")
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


# ----------------------------------------------------------------------------------------------
# the full run
# ----------------------------------------------------------------------------------------------


def full(args) -> dict:
    import jax

    out_dir = pathlib.Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    info = machine_info()
    say(f"clx bench: {info['cpu']}, {info['cores']} cores, jax {info['versions']['jax']}, devices {info['devices']}")
    sizes = [int(s) for s in args.sizes.split(",")]
    other_sizes = [int(s) for s in args.other_sizes.split(",")]
    shard_sizes = [int(s) for s in args.shard_sizes.split(",")] if args.shard_sizes else []
    nmax = max(sizes + other_sizes + shard_sizes + [args.scipy_runs, args.loop_runs])
    x = inputs(nmax)
    dev0 = jax.devices()[0]
    res: dict = dict(machine=info, config=dict(controller="FSFB (default gains)", t1=T1, rtol=RTOL, atol=ATOL,
                                                stack=f"linspace(0.5, 5.0, 20)", q0="U(-0.5, 0.5)",
                                                theta="nominal * (1 + U(-0.2, 0.2))", theta_hat0=0.0),
                     command=" ".join(["python -m benchmarks.bench"] + sys.argv[1:]))
    t_all = time.perf_counter()

    say(f"scipy solve_ivp loop: {args.scipy_runs} runs")
    sc = bench_scipy(x, args.scipy_runs)
    res["scipy"] = {k: v for k, v in sc.items() if k != "finals"}
    say(f"  {sc['per_run_s']:.2f} s per run")

    say(f"python loop over jitted clx.simulate: {args.loop_runs} runs")
    res["python_loop"] = bench_python_loop(x, args.loop_runs, dev0)
    say(f"  {res['python_loop']['per_run_s'] * 1e3:.1f} ms per run")

    res["vmap"] = []
    for controller in CONTROLLERS:
        for n in sizes if controller == "FSFB" else other_sizes:
            say(f"clx vmap {controller} N = {n} (one device)")
            r = bench_vmap(controller, x, n, dev0, repeats=3 if n <= 256 else 1)
            o = r.pop("out")
            if controller == "FSFB" and n >= args.scipy_runs and "agreement" not in res:
                res["agreement"] = dict(
                    runs=args.scipy_runs,
                    max_abs_diff_final_state=float(np.max(np.abs(state_vector(o)[: args.scipy_runs] - sc["finals"]))))
            res["vmap"].append(r)
            say(f"  compile {r['compile_s']:.1f} s, {r['wall_s']:.2f} s warm, {r['runs_per_s']:.1f} runs/s, "
                f"{r['steps_mean']:.0f} steps/run, peak RSS {r['peak_rss_mib']:.0f} MiB")

    res["sharded"] = []
    if len(jax.devices()) > 1:
        for n in shard_sizes:
            say(f"clx vmap FSFB N = {n} sharded over {len(jax.devices())} devices")
            r = bench_sharded("FSFB", x, n, repeats=1)
            o = r.pop("out")
            single = next((v for v in res["vmap"] if v["controller"] == "FSFB" and v["n"] == n), None)
            res["sharded"].append(r)
            say(f"  compile {r['compile_s']:.1f} s, {r['wall_s']:.2f} s warm, {r['runs_per_s']:.1f} runs/s")

    say(f"solvers: steps, accuracy and stiff cases ({args.acc_runs} runs); {args.alt_solver} rows at N = {args.alt_sizes}")
    res["solvers"] = bench_solvers(x, args.acc_runs, dev0, quick=args.quick)
    res["vmap_alt"] = []
    for n in [int(v) for v in args.alt_sizes.split(",") if v]:
        r = bench_vmap("FSFB", x, n, dev0, repeats=3 if n <= 256 else 1, solver=args.alt_solver)
        r.pop("out")
        res["vmap_alt"].append(r)
        say(f"  {args.alt_solver} N = {n}: {r['runs_per_s']:.1f} runs/s, {r['steps_mean']:.0f} steps/run")

    say(f"scipy peers with a numba-compiled RHS, one process per core, {args.peer_runs} runs each")
    res["peers"] = bench_peers(x, args.peer_runs)

    say("RK4 fused-scan ceiling at matched accuracy")
    res["ceiling"] = bench_ceiling(x, args.ceiling_n, dev0, args.acc_runs, None)
    c = res["ceiling"]
    say(f"  h = {c['h']} ({c['steps']} steps): {c['runs_per_s']:.1f} runs/s")

    if not args.no_probe:
        say("compile-cache probe: two fresh processes, same shapes, empty then warm cache")
        with tempfile.TemporaryDirectory(prefix="clx-cache-") as cache:
            cold = run_probe(args.probe_n, cache)
            warm = run_probe(args.probe_n, cache)
        res["compile"] = dict(n=args.probe_n, cold=cold, warm=warm)
        say(f"  cold {cold['compile_s']:.1f} s, warm-cache {warm['compile_s']:.1f} s")

    res["total_wall_s"] = time.perf_counter() - t_all
    million = out_dir / "million.json"
    if million.exists():
        res["million"] = json.loads(million.read_text())
    (out_dir / "results.json").write_text(json.dumps(res, indent=2, default=float))
    plot(res, out_dir / "scaling.png")
    (out_dir / "RESULTS.md").write_text(report(res))
    say(f"wrote {out_dir / 'RESULTS.md'}, results.json, scaling.png in {res['total_wall_s']:.0f} s")
    return res


# ----------------------------------------------------------------------------------------------
# the 10^6-run job
# ----------------------------------------------------------------------------------------------


def million(args) -> dict:
    """The default config at ``--n`` samples in chunks through the Monte Carlo engine; peak RSS
    sampled every 20 ms. With ``--extrapolate-to``, the wall time is scaled to that many runs."""
    import jax

    import clx
    from clx.experiments import enable_compilation_cache

    enable_compilation_cache()
    out = pathlib.Path(args.results or tempfile.mkdtemp(prefix="clx-million-"))
    overrides = [f"n_samples={args.n}", f"chunk_size={args.chunk}", "output.plots=false"] + list(args.set or [])
    executor = None
    if args.sharded:
        from clx.experiments import batch_function, make_plan, shard_batch

        plan = make_plan(clx.experiments.load_config(ROOT / "configs" / "default.yaml", overrides), out)
        executor = shard_batch(batch_function(plan))
    t0 = time.perf_counter()
    with PeakRSS() as mem:
        clx.experiments.run(ROOT / "configs" / "default.yaml", out, overrides=overrides, progress=True,
                           executor=executor)
    wall = time.perf_counter() - t0
    manifest = json.loads((out / "manifest.json").read_text())
    r = dict(n=args.n, chunk_size=args.chunk, n_chunks=manifest["n_chunks"], wall_s=wall,
             runs_per_s=args.n / wall, peak_rss_mib=mem.peak_mib, devices_used=jax.local_device_count(),
             counts_by_status=manifest["counts_by_status"], results=str(out),
             date=datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
             machine=machine_info()["cpu"], devices=machine_info()["devices"])
    if args.extrapolate_to:
        r["extrapolated_to"] = args.extrapolate_to
        r["extrapolated_wall_s"] = wall * args.extrapolate_to / args.n
    if args.write:
        path = HERE / "million.json"
        old = json.loads(path.read_text()) if path.exists() else {}
        old.setdefault("runs", []).append(r)
        path.write_text(json.dumps(old, indent=2, default=float))
    print(json.dumps(r, indent=2, default=float))
    return r


# ----------------------------------------------------------------------------------------------
# report
# ----------------------------------------------------------------------------------------------


def plot(res: dict, path: pathlib.Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 5))
    markers = dict(FSFB="o", OFBGradient="s", OFBComposite="^")
    for controller in CONTROLLERS:
        rows = [r for r in res["vmap"] if r["controller"] == controller]
        if rows:
            ax.loglog([r["n"] for r in rows], [r["per_run_ms"] for r in rows], marker=markers[controller],
                      label=f"clx vmap, {controller} (1 device)")
    if res.get("sharded"):
        rows = res["sharded"]
        ax.loglog([r["n"] for r in rows], [r["per_run_ms"] for r in rows], marker="D", ls="--",
                  label=f"clx vmap, FSFB, sharded over {rows[0]['devices']} devices")
    ax.axhline(1e3 * res["scipy"]["per_run_s"], color="k", ls=":", label="scipy solve_ivp loop (FSFB)")
    ax.axhline(1e3 * res["python_loop"]["per_run_s"], color="gray", ls="-.", label="Python loop of jitted clx.simulate")
    c = res["ceiling"]
    ax.scatter([c["n"]], [c["per_run_ms"]], marker="*", s=160, color="crimson", zorder=5,
               label=f"RK4 fused scan ceiling (h = {c['h']}), FSFB")
    ax.set_xlabel("batch size N (runs per call)")
    ax.set_ylabel("wall time per run (ms)")
    ax.set_title(f"Per-run cost, t1 = {T1:g} s, rtol 1e-6\n{res['machine']['cpu']}, {res['machine']['cores']} cores")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _fmt(x, d=1):
    return "-" if x is None else f"{x:,.{d}f}"


def report_solvers(res: dict, sc: float) -> list[str]:
    """The solver comparison and the numba peers (sections absent from older results.json)."""
    L = []
    sv = res.get("solvers")
    if sv:
        L.append(f"## Solvers (FSFB, {sv['n_runs']} runs; error: max final (q, q', theta_hat) difference against "
                 "Tsit5 at rtol 1e-12)\n")
        stiff = [c for c in STIFF_CASES if c != "default"]
        L.append("| solver | steps/run (median) | final error at rtol 1e-6 | " + " | ".join(f"{c} steps" for c in stiff) + " |")
        L.append("|---|---:|---:|" + "---:|" * len(stiff))
        rows = {(r["solver"], r["case"]): r for r in sv["rows"]}
        for solver in dict.fromkeys(r["solver"] for r in sv["rows"]):
            d = rows[(solver, "default")]
            cells = [f"{rows[(solver, c)]['steps_median']:.0f} ({rows[(solver, c)]['steps_median'] / d['steps_median']:.2f}x)"
                     if (solver, c) in rows else "-" for c in stiff]
            L.append(f"| {solver} | {d['steps_median']:.0f} | {d['max_abs_error']:.2g} | " + " | ".join(cells) + " |")
        L.append("\n(x: the stiff case's steps over the solver's own default-gain steps. \"-\" on the k_n case: not "
                 "run; Tsit5 needs ~1e6 steps per run there (108,247 for the first 2 s) and the solvers with only the "
                 "CL block implicit stall at max_steps: benchmarks/notes.md.)\n")
    rows = res.get("vmap_alt") or []
    if rows:
        default = {r["n"]: r for r in res["vmap"] if r["controller"] == "FSFB"}
        alt = rows[0]["solver"]
        L.append(f"`{alt}` against the default solver (FSFB), same run, 1 device (ratio = {alt} / default):\n")
        L.append(f"| N | {alt} runs/s | default runs/s | ratio | {alt} steps | default steps |")
        L.append("|---:|---:|---:|---:|---:|---:|")
        for r in rows:
            d = default.get(r["n"])
            if d:
                L.append(f"| {r['n']} | {_fmt(r['runs_per_s'])} | {_fmt(d['runs_per_s'])} | "
                         f"{r['runs_per_s'] / d['runs_per_s']:.2f} | {r['steps_mean']:.0f} | {d['steps_mean']:.0f} |")
        L.append("")
    peers = res.get("peers")
    if peers:
        L.append("## Strong peers: numba-compiled RHS under scipy, one process per core (`benchmarks/numba_model.py`)\n")
        if "error" in peers:
            L.append(f"Not run: {peers['error']}.\n")
        else:
            best = max((v["runs_per_s"] for k, v in peers.items() if isinstance(v, dict)), default=None)
            clx_best = max([r["runs_per_s"] for r in res.get("sharded", [])] +
                           [r["runs_per_s"] for r in res["vmap"] if r["controller"] == "FSFB"])
            L.append("| peer | processes | runs/s (all cores) | ms per run per core | steps/run | x scipy loop |")
            L.append("|---|---:|---:|---:|---:|---:|")
            for k, v in peers.items():
                if isinstance(v, dict):
                    L.append(f"| numba RHS + {k} | {v['processes']} | {_fmt(v['runs_per_s'])} | "
                             f"{_fmt(1e3 * v['per_run_s_one_core'])} | {v['steps_mean'] or 0:.0f} | {_fmt(v['runs_per_s'] / sc)} |")
            L.append(f"\nnumbalsoda: {peers['numbalsoda']}. Best clx row of this run: {_fmt(clx_best)} runs/s, "
                     f"{clx_best / best:.1f}x the best peer.\n")
    return L


def report(res: dict) -> str:
    m = res["machine"]
    sc = res["scipy"]["runs_per_s"]
    vm = {(r["controller"], r["n"]): r for r in res["vmap"]}
    sh = {r["n"]: r for r in res.get("sharded", [])}
    c = res["ceiling"]
    L = []
    L.append("# clx benchmarks\n")
    L.append(f"Produced by `{res['command']}` (see `benchmarks/bench.py`; `clx bench` runs the same).\n")
    L.append(f"- Machine: {m['cpu']}, {m['cores']} cores, {m['memory_gib']:.0f} GiB; {m['platform']}")
    L.append(f"- Date: {m['date']}; load average at start {tuple(round(v, 1) for v in m['load_average'] or ())}")
    L.append(f"- jax {m['versions']['jax']}, jaxlib {m['versions']['jaxlib']}, diffrax {m['versions']['diffrax']}, "
             f"equinox {m['versions']['equinox']}, scipy {m['versions']['scipy']}; backend {m['backend']}, "
             f"devices {len(m['devices'])} ({m['device_kind']})")
    cfg = res["config"]
    L.append(f"- Config: {cfg['controller']}, stack {cfg['stack']}, t1 = {cfg['t1']:g} s, rtol {cfg['rtol']:g}, "
             f"atol {cfg['atol']:g}; q0 ~ {cfg['q0']} rad, theta ~ {cfg['theta']}, theta_hat0 = 0; float64.")
    L.append(f"- Whole benchmark: {res['total_wall_s'] / 60:.1f} min.\n")
    L.append("## Side by side (FSFB, warm; ratio = throughput / scipy loop's, measured in this run)\n")
    L.append("| method | N | runs/s | ms per run | x scipy | steps/run | compile (s) |")
    L.append("|---|---:|---:|---:|---:|---:|---:|")
    L.append(f"| scipy `solve_ivp` loop (RK45), {res['scipy']['n_runs']} runs, extrapolated | 1 | {_fmt(sc, 3)} | "
             f"{_fmt(1e3 * res['scipy']['per_run_s'])} | 1 | {res['scipy']['steps_mean']:.0f} | - |")
    pl = res["python_loop"]
    L.append(f"| Python loop over jitted `clx.simulate`, {pl['n_runs']} runs | 1 | {_fmt(pl['runs_per_s'], 2)} | "
             f"{_fmt(1e3 * pl['per_run_s'])} | {_fmt(pl['runs_per_s'] / sc)} | {pl['steps_mean']:.0f} | "
             f"{_fmt(pl['first_call_s'])} (first call) |")
    for (ctrl, n), r in sorted(vm.items(), key=lambda kv: (CONTROLLERS.index(kv[0][0]), kv[0][1])):
        if ctrl != "FSFB":
            continue
        L.append(f"| clx `vmap`, 1 device | {n} | {_fmt(r['runs_per_s'])} | {_fmt(r['per_run_ms'], 2)} | "
                 f"{_fmt(r['runs_per_s'] / sc, 0)} | {r['steps_mean']:.0f} | {_fmt(r['compile_s'])} |")
    for n, r in sorted(sh.items()):
        L.append(f"| clx `vmap`, sharded over {r['devices']} devices | {n} | {_fmt(r['runs_per_s'])} | "
                 f"{_fmt(r['per_run_ms'], 2)} | {_fmt(r['runs_per_s'] / sc, 0)} | {r['steps_mean']:.0f} | "
                 f"{_fmt(r['compile_s'])} |")
    L.append(f"| fixed-step RK4 fused `lax.scan` (ceiling), h = {c['h']} | {c['n']} | {_fmt(c['runs_per_s'])} | "
             f"{_fmt(c['per_run_ms'], 2)} | {_fmt(c['runs_per_s'] / sc, 0)} | {c['steps']} | {_fmt(c['compile_s'])} |")
    if "agreement" in res:
        a = res["agreement"]
        L.append(f"\nscipy and clx agree: max |difference| of the final (q, q', theta_hat) over the {a['runs']} "
                 f"scipy runs = {a['max_abs_diff_final_state']:.1e}.")
    L.append(f"\nRK4 step: the largest h in the tried list whose max final-state error over {c['n_acc']} runs, "
             f"against clx at rtol 1e-12, is at most clx's at rtol 1e-6 ({c['clx_max_abs_error']:.2e}); "
             f"RK4's at h = {c['h']}: {c['rk4_max_abs_error']:.2e}. Tried: "
             + ", ".join(f"h = {t['h']}: {t['max_abs_error']:.1e}" for t in c["tried"]) + ".\n")

    L.extend(report_solvers(res, sc))
    L.append("## All three controllers (clx vmap, 1 device, warm)\n")
    L.append("| controller | N | runs/s | ms per run | x scipy (FSFB) | steps/run | compile (s) | peak RSS (MiB) |")
    L.append("|---|---:|---:|---:|---:|---:|---:|---:|")
    for (ctrl, n), r in sorted(vm.items(), key=lambda kv: (CONTROLLERS.index(kv[0][0]), kv[0][1])):
        L.append(f"| {ctrl} | {n} | {_fmt(r['runs_per_s'])} | {_fmt(r['per_run_ms'], 2)} | {_fmt(r['runs_per_s'] / sc, 0)} | "
                 f"{r['steps_mean']:.0f} | {_fmt(r['compile_s'])} | {_fmt(r['peak_rss_mib'], 0)} |")
    L.append("\n![per-run cost against N](scaling.png)\n")

    L.append("## Targets\n")
    L.append("| target | measured | met |")
    L.append("|---|---|---|")
    best4096 = max([r for r in [vm.get(("FSFB", 4096)), sh.get(4096)] if r], key=lambda r: r["runs_per_s"], default=None)
    if best4096:
        ratio = best4096["runs_per_s"] / sc
        L.append(f"| >= 1000x scipy loop at N = 4096 (warm) | {ratio:,.0f}x ({best4096['devices']} device(s)); "
                 f"1 device: {vm[('FSFB', 4096)]['runs_per_s'] / sc:,.0f}x | {'yes' if ratio >= 1000 else 'no'} |")
    for label, rows in (("1 device", vm), ("sharded", {("FSFB", k): v for k, v in sh.items()})):
        a, b = rows.get(("FSFB", 4096)), rows.get(("FSFB", 16384))
        if a and b:
            g = b["per_run_ms"] / a["per_run_ms"]
            L.append(f"| per-run cost N = 16384 within 1.3x of N = 4096 ({label}) | {g:.2f}x "
                     f"(peak RSS {a['peak_rss_mib']:.0f} -> {b['peak_rss_mib']:.0f} MiB) | {'yes' if g <= 1.3 else 'no'} |")
    ref = vm.get(("FSFB", c["n"]))
    if ref:
        g = c["runs_per_s"] / ref["runs_per_s"]
        L.append(f"| within 2x of the fixed-step fused ceiling (same N = {c['n']}, 1 device) | ceiling is {g:.1f}x faster "
                 f"| {'yes' if g <= 2 else 'no'} |")
    if "compile" in res:
        co = res["compile"]
        L.append(f"| cold compile under 30 s | {co['cold']['compile_s']:.1f} s (trace + XLA, N = {co['n']}) | "
                 f"{'yes' if co['cold']['compile_s'] < 30 else 'no'} |")
        L.append(f"| second process reuses the persistent cache, starts in seconds | {co['warm']['compile_s']:.1f} s "
                 f"(import + compile {co['warm']['import_and_compile_s']:.1f} s; cold {co['cold']['import_and_compile_s']:.1f} s) "
                 f"| {'yes' if co['warm']['compile_s'] < 10 else 'no'} |")
    if "million" in res:
        for r in res["million"].get("runs", []):
            ext = (f"; extrapolated to {r['extrapolated_to']:,}: {r['extrapolated_wall_s'] / 3600:.1f} h"
                   if r.get("extrapolated_to") else "")
            L.append(f"| 10^6 runs in chunks, peak memory < 4 GiB | ran {r['n']:,} runs ({r['n_chunks']} chunks of "
                     f"{r['chunk_size']}, {r.get('devices_used', 1)} devices): {r['wall_s'] / 60:.1f} min, "
                     f"{r['runs_per_s']:.0f} runs/s, peak RSS {r['peak_rss_mib']:.0f} MiB{ext} | "
                     f"{'memory: yes' if r['peak_rss_mib'] < 4096 else 'no'}"
                     f"{'' if r['n'] >= 1_000_000 else '; 10^6 itself not run'}"
                     f"{'; time: yes' if r['n'] >= 1_000_000 and r['wall_s'] < 600 else ''} |")
    L.append("")
    if "million" in res:
        m = res["million"]
        L.append("## The chunked job (`python -m benchmarks.bench million`)\n")
        L.append("The default config (`configs/default.yaml`, with its metrics, histograms and 101 save points per run) "
                 "through `clx.run_experiment`, chunk by chunk; each chunk's summary rows and histograms are written "
                 "when it finishes and merged at the end.\n")
        L.append("| runs | chunks | devices | wall | runs/s | peak RSS (MiB) | date |")
        L.append("|---:|---:|---:|---:|---:|---:|---|")
        for r in m.get("runs", []):
            L.append(f"| {r['n']:,} | {r['n_chunks']} x {r['chunk_size']} | {r.get('devices_used', 1)} | "
                     f"{r['wall_s'] / 60:.1f} min | {r['runs_per_s']:.0f} | {r['peak_rss_mib']:.0f} | {r['date']} |")
        mem = m.get("memory_per_chunk")
        if mem:
            pk = mem["chunk_peaks_mib"]
            L.append(f"\nMemory per chunk ({mem['note']}): {pk[0]} MiB in the first chunk, {pk[9]} in the 10th, "
                     f"{pk[19]} in the 20th, {pk[-1]} in the {len(pk)}th (levelling off); the merge adds "
                     + ", ".join(f"{v} MiB at {int(k):,} runs" for k, v in mem["merge_peak_increment_mib"].items())
                     + ". Memory is set by the chunk size, not by the number of runs.\n")
    notes = HERE / "notes.md"
    if notes.exists():
        L.append(notes.read_text().rstrip())
    L.append("")
    return "\n".join(L)


# ----------------------------------------------------------------------------------------------


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd")
    p.add_argument("--out", default=str(HERE), help="folder for RESULTS.md, results.json, scaling.png")
    p.add_argument("--sizes", default="1,16,256,4096,16384", help="FSFB batch sizes (one device)")
    p.add_argument("--other-sizes", default="1,16,256,1024", help="batch sizes for OFBGradient and OFBComposite")
    p.add_argument("--shard-sizes", default="4096,16384", help="FSFB batch sizes sharded over all devices")
    p.add_argument("--scipy-runs", type=int, default=3)
    p.add_argument("--loop-runs", type=int, default=20)
    p.add_argument("--ceiling-n", type=int, default=4096)
    p.add_argument("--acc-runs", type=int, default=8, help="runs for the accuracy match of the RK4 ceiling")
    p.add_argument("--probe-n", type=int, default=4096, help="batch size of the compile-cache probe")
    p.add_argument("--no-probe", action="store_true")
    p.add_argument("--alt-solver", default="tsit5", help="solver of the extra FSFB rows (clx.SOLVERS; the "
                   "default rows use clx's default, \"auto\": kencarp5 for FSFB)")
    p.add_argument("--alt-sizes", default="256,4096", help="FSFB batch sizes also run with --alt-solver")
    p.add_argument("--peer-runs", type=int, default=32, help="runs of each numba+scipy peer (split over the cores)")
    p.add_argument("--quick", action="store_true", help="smoke test: small sizes, written to a temporary folder")
    p.add_argument("--report-only", action="store_true", help="rewrite RESULTS.md and scaling.png from results.json")
    pp = sub.add_parser("compile-probe", help="(internal) compile timing in a fresh process")
    pp.add_argument("--n", type=int, default=4096)
    pp.add_argument("--cache", default=None)
    pm = sub.add_parser("million", help="the 10^6-run default-config job, chunked, streamed summary")
    pm.add_argument("--n", type=int, default=1_000_000)
    pm.add_argument("--chunk", type=int, default=4096)
    pm.add_argument("--results", default=None, help="results folder (default: a temporary one)")
    pm.add_argument("--sharded", action="store_true", help="pass an explicit shard_batch executor (the engine "
                    "already shards each chunk over all host devices when there are several)")
    pm.add_argument("--extrapolate-to", type=int, default=None)
    pm.add_argument("--write", action="store_true", help="append the figures to benchmarks/million.json")
    pm.add_argument("--set", action="append", help="extra config override KEY=VALUE")
    args = p.parse_args(argv)
    if args.cmd == "compile-probe":
        print(json.dumps(compile_probe(args.n, args.cache)))
        return
    if args.cmd == "million":
        million(args)
        return
    if args.report_only:
        res = json.loads((pathlib.Path(args.out) / "results.json").read_text())
        million_file = pathlib.Path(args.out) / "million.json"
        if million_file.exists():
            res["million"] = json.loads(million_file.read_text())
        plot(res, pathlib.Path(args.out) / "scaling.png")
        (pathlib.Path(args.out) / "RESULTS.md").write_text(report(res))
        return
    if args.quick:
        args.sizes, args.other_sizes, args.shard_sizes = "1,16", "16", "16"
        args.scipy_runs, args.loop_runs, args.ceiling_n, args.acc_runs, args.probe_n = 1, 2, 16, 2, 16
        args.alt_sizes, args.peer_runs = "16", 2
        if args.out == str(HERE):
            args.out = tempfile.mkdtemp(prefix="clx-bench-")
    full(args)


if __name__ == "__main__":
    main()
