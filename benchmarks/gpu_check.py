"""Before the GPU benchmark: which packages this interpreter imports, and whether clx on the
accelerator agrees with clx on the host CPU.

    python -m benchmarks.gpu_check --out DIR [--allow-cpu] [--n 32] [--t1 5]

Runs the benchmark's FSFB batch (``--n`` runs, ``--t1`` seconds, rtol 1e-6) with the default
solver and with ``rodas5``, once on device 0 and once on the host CPU, and compares the final
(q, q', theta_hat). Writes ``DIR/check.json``. Exits 2 (``BROKEN``) when a package is missing or
clx fails to import or run (``benchmarks/gpu.sh`` then tries the image's own jax-side libraries),
1 when the accelerator is not a GPU (unless ``--allow-cpu``), float64 is off, a run is not ``ok``,
or the two disagree by more than ``AGREEMENT_TOL``. ``benchmarks/gpu.sh`` runs it first, so that a
wrong package set costs seconds of device time, not the whole call.
"""

from __future__ import annotations

import os

os.environ.setdefault("JAX_ENABLE_X64", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import pathlib  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402

import numpy as np  # noqa: E402

# The solver's own final error at rtol 1e-6 is 2e-7 to 5e-7 (benchmarks/RESULTS.md); the two
# devices round differently, which can flip a step's acceptance and move the result by about
# that much (noted above AGREEMENT_WARN). A float32 fallback or a wrong kernel moves it by 1e-3 or
# more (refused above AGREEMENT_TOL).
AGREEMENT_WARN, AGREEMENT_TOL = 1e-5, 1e-4
BROKEN = 2  # the exit status when a package is missing or clx fails to import or run (gpu.sh falls back)
SOLVERS_CHECKED = ("auto", "rodas5")
PACKAGES = ("jax", "jaxlib", "diffrax", "equinox", "lineax", "optimistix", "jaxtyping", "pydantic", "h5netcdf", "numpy",
            "scipy", "numba")


def package_record() -> dict:
    """Version and import location of each package clx's benchmark needs (None: missing)."""
    import importlib
    from importlib import metadata

    out = {}
    for name in PACKAGES:
        try:
            mod = importlib.import_module(name)
        except Exception as err:  # noqa: BLE001 (a copy that does not fit this jax can fail any way)
            out[name] = dict(version=None, error=f"{type(err).__name__}: {err}")
            continue
        try:
            version = metadata.version(name)
        except metadata.PackageNotFoundError:
            version = getattr(mod, "__version__", None)
        out[name] = dict(version=version, path=str(pathlib.Path(mod.__file__).parent))
    return out


def batch_fn(solver: str, t1: float):
    """The benchmark's FSFB batch, jitted once per solver: called with inputs on the accelerator and
    on the host it compiles for each device, and only once where the two are the same CPU."""
    import jax

    from benchmarks.config import one_run_fn

    return jax.jit(jax.vmap(one_run_fn("FSFB", solver=solver, t1=t1)))


def final_states(fn, x: dict, device) -> tuple[np.ndarray, np.ndarray]:
    import jax

    from benchmarks.config import state_vector

    xs = {k: jax.device_put(v, device) for k, v in x.items()}
    out = jax.block_until_ready(fn(xs["q0"], xs["theta"]))
    return state_vector(out), np.asarray(out["status"])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.gpu_check", description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True)
    p.add_argument("--n", type=int, default=32)
    p.add_argument("--t1", type=float, default=5.0)
    p.add_argument("--allow-cpu", action="store_true", help="accept a CPU as device 0 (to test this script)")
    args = p.parse_args(argv)
    out_dir = pathlib.Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)

    record = dict(packages=package_record(), python=sys.version.split()[0], ok=False, problems=[], broken=False)
    problems = record["problems"]
    missing = [k for k, v in record["packages"].items() if v["version"] is None and k != "numba"]
    if missing:
        problems.append(f"missing or broken packages: {missing}")
        record["broken"] = True
    else:
        try:
            compare(record, args)
        except Exception:  # noqa: BLE001 (a library that does not fit this jax fails here: record it, fall back)
            problems.append("clx failed to import or run:\n" + traceback.format_exc(limit=8))
            record["broken"] = True
    record["ok"] = not problems
    (out_dir / "check.json").write_text(json.dumps(record, indent=2))
    for k, v in record["packages"].items():
        print(f"gpu_check: {k} {v['version']} ({v.get('path', v.get('error'))})")
    print("gpu_check: " + ("ok" if record["ok"] else "FAILED: " + "; ".join(problems)), flush=True)
    return 0 if record["ok"] else (BROKEN if record["broken"] else 1)


def compare(record: dict, args) -> None:
    """clx on device 0 against clx on the host CPU, into ``record`` (problems appended)."""
    import jax
    import jax.numpy as jnp

    import clx
    from benchmarks.config import inputs

    problems = record["problems"]
    dev0 = jax.devices()[0]
    record.update(backend=jax.default_backend(), device=str(dev0), device_kind=dev0.device_kind,
                  x64=jnp.asarray(1.0).dtype == jnp.float64, clx_path=str(pathlib.Path(clx.__file__).parent))
    try:
        host = jax.devices("cpu")[0]
    except RuntimeError as err:
        problems.append(f"no host CPU backend to compare with ({err}; JAX_PLATFORMS must include cpu)")
        return
    if dev0.platform != "gpu" and not args.allow_cpu:
        problems.append(f"device 0 is {dev0.platform}, not a GPU")
    if not record["x64"]:
        problems.append("float64 is off")
    x = inputs(args.n)
    record["solvers"] = {}
    for solver in SOLVERS_CHECKED:
        fn = batch_fn(solver, args.t1)
        t0 = time.perf_counter()
        on_dev, status_dev = final_states(fn, x, dev0)
        t_dev = time.perf_counter() - t0
        on_host, status_host = final_states(fn, x, host)
        diff = float(np.max(np.abs(on_dev - on_host)))
        all_ok = bool((status_dev == clx.Status.OK).all() and (status_host == clx.Status.OK).all())
        record["solvers"][solver] = dict(max_abs_diff=diff, all_ok=all_ok, device_compile_and_run_s=t_dev)
        print(f"gpu_check: {solver}: max |device - host| = {diff:.2e} over {args.n} runs to t1 = {args.t1:g} s "
              f"({t_dev:.1f} s on {dev0.device_kind}, compile included)", flush=True)
        if not diff <= AGREEMENT_TOL:
            problems.append(f"{solver}: device and host disagree by {diff:.2e} > {AGREEMENT_TOL:g}")
        elif diff > AGREEMENT_WARN:
            print(f"gpu_check: note: {solver} differs by {diff:.2e}, more than rounding ({AGREEMENT_WARN:g}) but "
                  f"within the solver's tolerance ({AGREEMENT_TOL:g})", flush=True)
        if not all_ok:
            problems.append(f"{solver}: a run's status is not ok")


if __name__ == "__main__":
    sys.exit(main())
