"""Run every shipped experiment of issue 4 at a given scale, then ``clx report`` over them.

    python experiments/run_all.py --scale small       # CI size: 8 runs per batch (minutes, mostly compiling)
    python experiments/run_all.py --scale moderate    # ~15 min on 2 CPU cores: 256 runs per batch
    python experiments/run_all.py --scale full        # the configs' own sizes (4096 per batch)

Each experiment is a config in ``configs/`` run with ``clx run`` into ``OUT/<name>/``; the
config's own ``report:`` section is the folder's role in the report (recorded in its
``config.yaml`` and ``manifest.json``), so ``clx run configs/X.yaml`` alone gives the same folder.
Finished folders are skipped (``--force`` reruns them; a partial one resumes).
Then ``clx.experiments.report`` (``clx report OUT``) writes ``OUT/report.md`` (``--report`` to put it elsewhere, e.g.
``experiments/results/REPORT.md``). The Theorem-1 batch (``thm1``), the four baselines and the
three stack placements share seed, n_samples, sampling and t1: they run on the same random
initial conditions and plants (the driver checks it after the runs).

Experiments (SPEC section 5, issue 4):
1. rate distributions of each theorem's default configuration (``thm1``, ``thm2``, ``thm3``) and
   of Theorem 1 inside its gain conditions (``thm1_conditions``, small: the loop is stiff);
2. semi-global region: success against |e(0)| bins and a damping / feedback gain sweep;
3. the stack: early / late / spread instants, k_theta sweep with wide |e(0)|, theta_hat0 sweep,
   fixed vs refreshed;
4. baselines on the Theorem-1 batch: no CL, Slotine-Li, integral-CL-style stack, refreshed stack;
5. theorem-bound check: ``certified_rate`` of every run (reported for every batch);
6. robustness (SPEC section 7): per law (FSFB, OFB gradient, OFB composite, no CL, ICL), a grid
   over one robustness input's level (``exp_robust_{noise,disturbance,coulomb,drift}_<law>``);
   the corrected claims are measured on every run (their verdicts read the theorem batches and
   the refreshed / ICL baselines).
"""

from __future__ import annotations

import argparse
import concurrent.futures
import os
import pathlib
import shutil
import subprocess
import sys
import time

import jax
import numpy as np
import pandas as pd

import clx.experiments as ex

ROOT = pathlib.Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
# the command-line tool installed with clx (beside this interpreter in a virtual environment)
_BESIDE = pathlib.Path(sys.executable).parent / "clx"
CLX = str(_BESIDE) if _BESIDE.exists() else shutil.which("clx") or "clx"

# name -> (config file, size group); the folder's role in the report is the config's report: section
EXPERIMENTS = {
    "thm1": ("thm1_fsfb.yaml", "batch"),
    "thm2": ("thm2_ofb_gradient.yaml", "ofb"),
    "thm3": ("thm3_ofb_composite.yaml", "ofb"),
    "thm1_conditions": ("exp_thm1_conditions.yaml", "conditions"),
    "baseline_no_cl": ("baseline_no_cl.yaml", "batch"),
    "baseline_slotine_li": ("baseline_slotine_li.yaml", "batch"),
    "baseline_icl": ("baseline_icl.yaml", "batch"),
    "baseline_accel_cl": ("baseline_accel_cl.yaml", "batch"),
    "baseline_refreshed": ("baseline_refreshed.yaml", "batch"),
    "stack_early": ("exp_stack_early.yaml", "batch"),
    "stack_late": ("exp_stack_late.yaml", "batch"),
    "stack_spread": ("exp_stack_spread.yaml", "batch"),
    "stack_ktheta": ("exp_stack_ktheta.yaml", "grid"),
    "stack_theta0": ("exp_stack_theta0.yaml", "grid"),
    "semiglobal_fsfb": ("exp_semiglobal_fsfb.yaml", "grid"),
    "semiglobal_ofb_gradient": ("exp_semiglobal_ofb_gradient.yaml", "grid_ofb"),
    "semiglobal_ofb_composite": ("exp_semiglobal_ofb_composite.yaml", "grid_ofb"),
}
ROBUST_LAWS = ("fsfb", "ofb_gradient", "ofb_composite", "no_cl", "icl")
ROBUST_INPUTS = ("noise", "disturbance", "coulomb", "drift")
for _inp in ROBUST_INPUTS:  # 6. robustness: one input's level grid per law (SPEC section 7)
    for _law in ROBUST_LAWS:
        EXPERIMENTS[f"robust_{_inp}_{_law}"] = (f"exp_robust_{_inp}_{_law}.yaml", "robust")
SAME_BATCH = ("thm1", "baseline_no_cl", "baseline_slotine_li", "baseline_icl", "baseline_accel_cl", "baseline_refreshed",
              "stack_early", "stack_late", "stack_spread")

# samples per batch (per grid point for sweeps); None: the config's own n_samples
SCALES = {
    "small": dict(batch=8, ofb=8, conditions=2, grid=8, grid_ofb=8, robust=2),
    "moderate": dict(batch=256, ofb=192, conditions=24, grid=64, grid_ofb=32, robust=32),
    "full": dict(batch=None, ofb=None, conditions=None, grid=None, grid_ofb=None, robust=None),
}
MAX_TRAJECTORIES = 4096  # per-run trajectories kept (for the per-run stall test of the floor)


def overrides_for(config_path: pathlib.Path, group: str, scale: str) -> list[str]:
    cfg = ex.load_config(config_path)
    n = SCALES[scale][group] or cfg.n_samples
    total = n * cfg.n_grid
    # 256 a chunk: work is saved as it goes, and a chunk that XLA:CPU hangs on (the watched worker
    # restarts it) costs less; 1024-run chunks hung twice in the full-scale run.
    chunk = 256
    out = [f"n_samples={n}", f"chunk_size={min(total, chunk)}", f"output.n_trajectories={min(total, MAX_TRAJECTORIES)}"]
    if scale == "small" and group == "conditions":
        out.append("t1=2.0")  # the stiff in-hypothesis batch: only a smoke check at CI size
    return out


def run_one(name: str, out_root: pathlib.Path, scale: str, force: bool) -> pathlib.Path:
    file, group = EXPERIMENTS[name]
    out = out_root / name
    if (out / "manifest.json").exists() and (out / "summary.parquet").exists() and not force:
        print(f"[run_all] {name}: already done in {out}", flush=True)
    else:
        if force and out.exists():
            shutil.rmtree(out)
        ov = overrides_for(CONFIGS / file, group, scale)
        print(f"[run_all] {name}: {file} {' '.join(ov)}", flush=True)
        t0 = time.perf_counter()
        # Through `clx run`: its watched worker process is restarted if XLA:CPU hangs (a 1024-run
        # chunk did, once, at full scale), and several experiments can run side by side.
        cmd = [str(CLX), "run", str(CONFIGS / file), "--out", str(out), "--no-progress"]
        log = subprocess.run(cmd + [a for o in ov for a in ("--set", o)], capture_output=True, text=True)
        if log.returncode != 0:
            raise RuntimeError(f"{name}: `clx run` exited {log.returncode}:\n{log.stdout[-2000:]}{log.stderr[-4000:]}")
        print(f"[run_all] {name}: {time.perf_counter() - t0:.0f} s", flush=True)
    return out


def check_same_batch(out_root: pathlib.Path) -> bool:
    frames = {n: pd.read_parquet(out_root / n / "summary.parquet") for n in SAME_BATCH
              if (out_root / n / "summary.parquet").exists()}
    if len(frames) < 2:
        return True
    ref_name, ref = next(iter(frames.items()))
    cols = [c for c in ref.columns if c.startswith("q0_") or (c.startswith("theta_") and c[6:].isdigit())]
    same = True
    for n, df in frames.items():
        if len(df) != len(ref) or not np.array_equal(df[cols].to_numpy(float), ref[cols].to_numpy(float)):
            print(f"[run_all] WARNING: {n} is not on the same batch as {ref_name}", flush=True)
            same = False
    print(f"[run_all] same batch ({', '.join(frames)}): {same}", flush=True)
    return same


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scale", choices=sorted(SCALES), default="small")
    ap.add_argument("--out", type=pathlib.Path, default=None, help="results root (default runs/verdicts-<scale>)")
    ap.add_argument("--only", nargs="*", choices=sorted(EXPERIMENTS), help="run only these experiments")
    ap.add_argument("--report", type=pathlib.Path, default=None, help="report file (default OUT/report.md)")
    ap.add_argument("--no-report", action="store_true")
    ap.add_argument("--force", action="store_true", help="rerun finished experiments")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1,
                    help="experiments run at once, each a `clx run` process on its share of the cores "
                         "(default: one per core)")
    args = ap.parse_args(argv)

    ex.configure_xla_cpu()  # before load_config starts jax's backend (see its docstring)
    # the `clx run` processes share the cores: each splits its chunks over its share of them
    at_once = max(1, min(args.jobs, len(args.only or EXPERIMENTS)))
    os.environ.setdefault("CLX_HOST_DEVICES", str(max(1, len(os.sched_getaffinity(0)) // at_once)))
    jax.config.update("jax_enable_x64", True)
    out_root = args.out or ROOT / "runs" / f"verdicts-{args.scale}"
    out_root.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    names = list(args.only or EXPERIMENTS)
    if args.jobs <= 1:
        for name in names:
            run_one(name, out_root, args.scale, args.force)
    else:  # independent experiments side by side, each its own `clx run` process
        with concurrent.futures.ThreadPoolExecutor(args.jobs) as pool:
            futures = {n: pool.submit(run_one, n, out_root, args.scale, args.force) for n in names}
        failed = {n: f.exception() for n, f in futures.items() if f.exception() is not None}
        for name, err in failed.items():
            print(f"[run_all] {name} FAILED: {err!r}", flush=True)
        if failed:
            return 1
    print(f"[run_all] experiments: {time.perf_counter() - t0:.0f} s ({args.jobs} at once)", flush=True)
    check_same_batch(out_root)
    if not args.no_report:
        path = ex.report([out_root], out=args.report)
        lines = path.read_text().splitlines()
        cmd = " ".join(["python", "experiments/run_all.py"] + list(argv if argv is not None else sys.argv[1:]))
        lines[1:1] = ["", f"Produced by `{cmd}` (scale `{args.scale}`; results in `{out_root}`)."]
        path.write_text("\n".join(lines) + "\n")
        print(f"[run_all] report: {path}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
