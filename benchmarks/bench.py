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

After each section the run writes ``results.partial.json`` (removed when it ends), so a run stopped
midway (a GPU call's time limit, ``benchmarks/gpu.sh``) still has its figures; ``--report-only``
reports them. The host-CPU peers run first: they are the ratios' denominators.

Modules: ``config`` (the config and its runs), ``measure`` (each measurement), ``machine`` (the
machine record, the memory sampler, the timer), ``report`` (RESULTS.md, scaling.png); this one
holds the full run, the 10^6 job and the command line.

Like ``clx run``, the process splits the host into one XLA device per core before jax's backend
starts (``clx.experiments.split_host_devices``), so that the sharded rows can use every core (the
vmap rows run on device 0), and sets ``--xla_cpu_multi_thread_eigen=false``
(``clx.experiments.configure_xla_cpu``).
"""

from __future__ import annotations

import os
import sys

os.environ.setdefault("JAX_ENABLE_X64", "1")

import clx.experiments as _ex  # noqa: E402 (imports jax; its backend starts later, after the flags below)

# As `clx run` sets up XLA:CPU: one device per core (CLX_BENCH_DEVICES: "auto", as clx run's
# CLX_HOST_DEVICES; N for N; 1 for one), and the single-threaded Eigen pool. Neither changes a
# backend that has already started (the benchmark imported by a test).
_devices = os.environ.get("CLX_BENCH_DEVICES", "auto")
if _devices != "1":
    _ex.split_host_devices(None if _devices == "auto" else int(_devices))
_ex.configure_xla_cpu()

import argparse  # noqa: E402
import datetime  # noqa: E402
import json  # noqa: E402
import pathlib  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from benchmarks.config import ATOL, CONTROLLERS, HERE, ROOT, RTOL, T1, inputs, state_vector  # noqa: E402
from benchmarks.machine import PeakRSS, machine_info, say  # noqa: E402
from benchmarks.measure import (  # noqa: E402
    bench_ceiling,
    bench_peers,
    bench_python_loop,
    bench_scipy,
    bench_sharded,
    bench_solvers,
    bench_vmap,
    compile_probe,
    run_probe,
)
from benchmarks.report import plot, report  # noqa: E402


def full(args) -> dict:
    import jax

    import clx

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
                                                stack="linspace(0.5, 5.0, 20)", q0="U(-0.5, 0.5)",
                                                theta="nominal * (1 + U(-0.2, 0.2))", theta_hat0=0.0),
                     command=" ".join(["python -m benchmarks.bench"] + sys.argv[1:]), default_solver=clx.DEFAULT_SOLVER)
    t_all = time.perf_counter()

    partial = out_dir / "results.partial.json"

    def checkpoint():  # what a run stopped midway (a device call's time limit) still leaves; never half-written
        tmp = partial.with_suffix(".tmp")
        tmp.write_text(json.dumps(dict(res, total_wall_s=time.perf_counter() - t_all, partial=True), indent=2,
                                  default=float))
        os.replace(tmp, partial)

    say(f"scipy solve_ivp loop: {args.scipy_runs} runs")
    sc = bench_scipy(x, args.scipy_runs)
    res["scipy"] = {k: v for k, v in sc.items() if k != "finals"}
    say(f"  {sc['per_run_s']:.2f} s per run")

    # the host-CPU peers first: their figures are the ratios' denominators
    say(f"scipy peers with a numba-compiled RHS, one process per core, {args.peer_runs} runs each")
    res["peers"] = bench_peers(x, args.peer_runs)
    checkpoint()

    say(f"python loop over jitted clx.simulate: {args.loop_runs} runs")
    res["python_loop"] = bench_python_loop(x, args.loop_runs, dev0)
    say(f"  {res['python_loop']['per_run_s'] * 1e3:.1f} ms per run")
    checkpoint()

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
            checkpoint()

    res["sharded"] = []
    if len(jax.devices()) > 1:
        for solver in [v for v in args.shard_solvers.split(",") if v]:
            for n in shard_sizes:
                say(f"clx vmap FSFB N = {n} sharded over {len(jax.devices())} devices, solver {solver}")
                r = bench_sharded("FSFB", x, n, repeats=1, solver=None if solver == "default" else solver)
                r.pop("out")
                res["sharded"].append(r)
                say(f"  compile {r['compile_s']:.1f} s, {r['wall_s']:.2f} s warm, {r['runs_per_s']:.1f} runs/s, "
                    f"{r['steps_mean']:.0f} steps/run")
                checkpoint()

    if not args.no_solvers:
        say(f"solvers: steps, accuracy and stiff cases ({args.acc_runs} runs)")
        res["solvers"] = bench_solvers(x, args.acc_runs, dev0, quick=args.quick)
        checkpoint()
    say(f"{args.alt_solvers} rows at N = {args.alt_sizes}")
    res["vmap_alt"] = []
    for solver in [v for v in args.alt_solvers.split(",") if v]:
        for n in [int(v) for v in args.alt_sizes.split(",") if v]:
            r = bench_vmap("FSFB", x, n, dev0, repeats=3 if n <= 256 else 1, solver=solver)
            r.pop("out")
            res["vmap_alt"].append(r)
            say(f"  {solver} N = {n}: {r['runs_per_s']:.1f} runs/s, {r['steps_mean']:.0f} steps/run")
            checkpoint()

    say("RK4 fused-scan ceiling " + ("at matched accuracy" if args.ceiling_h is None else f"at h = {args.ceiling_h}"))
    res["ceiling"] = bench_ceiling(x, args.ceiling_n, dev0, args.acc_runs, None, h=args.ceiling_h)
    checkpoint()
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
    partial.unlink(missing_ok=True)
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
    stopped = None
    with PeakRSS() as mem:
        try:
            clx.experiments.run(ROOT / "configs" / "default.yaml", out, overrides=overrides, progress=True,
                               executor=executor)
        except KeyboardInterrupt as err:  # a time limit (benchmarks/gpu.sh): report the chunks that finished
            stopped = err
    wall = time.perf_counter() - t0
    r = dict(chunk_size=args.chunk, wall_s=wall, peak_rss_mib=mem.peak_mib, devices_used=jax.local_device_count(),
             results=str(out), date=datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
             machine=machine_info()["cpu"], devices=machine_info()["devices"])
    if stopped is None:
        manifest = json.loads((out / "manifest.json").read_text())
        r.update(n=args.n, n_chunks=manifest["n_chunks"], runs_per_s=args.n / wall,
                 counts_by_status=manifest["counts_by_status"])
    else:
        done = min(len(list((out / "chunks").glob(f"chunk-*.{ext}"))) for ext in ("json", "parquet"))
        n_done = min(args.n, done * args.chunk)
        r.update(n=n_done, n_chunks=done, runs_per_s=n_done / wall,
                 note=f"stopped by a time limit after {done} chunks ({n_done:,} of the {args.n:,} runs asked for); "
                      "the rate includes the first compile")
    if args.extrapolate_to:
        r["extrapolated_to"] = args.extrapolate_to
        r["extrapolated_wall_s"] = wall * args.extrapolate_to / args.n
    if args.write:
        path = HERE / "million.json"
        old = json.loads(path.read_text()) if path.exists() else {}
        old.setdefault("runs", []).append(r)
        path.write_text(json.dumps(old, indent=2, default=float))
    print(json.dumps(r, indent=2, default=float))
    if args.json_out:  # million.json's form, which --report-only reads beside results.json
        pathlib.Path(args.json_out).write_text(json.dumps(dict(runs=[r]), indent=2, default=float))
    if stopped is not None:
        raise stopped
    return r


# ----------------------------------------------------------------------------------------------


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m benchmarks.bench", description=__doc__.split("\n\n")[0],
                                allow_abbrev=False)  # the million subcommand's --n is no abbreviation
    sub = p.add_subparsers(dest="cmd")
    p.add_argument("--out", default=str(HERE), help="folder for RESULTS.md, results.json, scaling.png")
    p.add_argument("--sizes", default="1,16,256,4096,16384", help="FSFB batch sizes (one device)")
    p.add_argument("--other-sizes", default="1,16,256,1024", help="batch sizes for OFBGradient and OFBComposite")
    p.add_argument("--shard-sizes", default="4096,16384", help="FSFB batch sizes sharded over all devices")
    p.add_argument("--shard-solvers", default="default,tsit5+lockstep,kencarp5+lockstep",
                   help="solvers of the sharded rows, comma-separated (a '+lockstep' suffix: a lock-step batch)")
    p.add_argument("--scipy-runs", type=int, default=3)
    p.add_argument("--loop-runs", type=int, default=20)
    p.add_argument("--ceiling-n", type=int, default=4096)
    p.add_argument("--acc-runs", type=int, default=8, help="runs for the accuracy match of the RK4 ceiling")
    p.add_argument("--probe-n", type=int, default=4096, help="batch size of the compile-cache probe")
    p.add_argument("--no-probe", action="store_true")
    p.add_argument("--no-solvers", action="store_true", help="skip the solver section (steps, errors, stiff cases: "
                   "they do not depend on the machine)")
    p.add_argument("--ceiling-h", type=float, default=None, help="the RK4 ceiling's step, given instead of searched "
                   "for (the search compiles one program per step tried)")
    p.add_argument("--alt-solvers", default="tsit5,rodas5,rodas5p,rodas5p_dense,tsit5+lockstep,kencarp5+lockstep",
                   help="solvers of the extra FSFB rows, comma-separated (clx.SOLVERS, or rodas5_dense / "
                   "rodas5p_dense: Rodas5 on the dense Jacobian; a '+lockstep' suffix: a lock-step batch; the "
                   "default rows use clx's default, \"auto\": kencarp5 for FSFB)")
    p.add_argument("--alt-sizes", default="256,4096", help="FSFB batch sizes also run with each --alt-solvers entry")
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
    pm.add_argument("--json-out", default=None, help="also write the figures to this file")
    return p


def main(argv=None):
    args = parser().parse_args(argv)
    if args.cmd == "compile-probe":
        print(json.dumps(compile_probe(args.n, args.cache)))
        return
    if args.cmd == "million":
        million(args)
        return
    if args.report_only:
        path = pathlib.Path(args.out) / "results.json"
        if not path.exists() and (pathlib.Path(args.out) / "results.partial.json").exists():
            path = pathlib.Path(args.out) / "results.partial.json"  # a run stopped midway
        res = json.loads(path.read_text())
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
