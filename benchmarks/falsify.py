"""Falsification benchmark: simulations to a counterexample (or the best margin) of the Theorem 1
envelope claim inside its gain conditions (configs/exp_thm1_conditions.yaml), by the gradient
search, CMA-ES and random sampling at the same budget, each through ``clx.experiments.falsify``.

    python benchmarks/falsify.py --budget 64 --batch 8 --out runs/bench-falsify

Prints one line per method and writes ``<out>/falsify_bench.json``: per method the simulations
used, the simulations to the first counterexample (None: none found), the best exact score (the
replayed run's), the simulations random sampling needed to reach that score (None: it never did)
and the wall time.
"""

from __future__ import annotations

import argparse
import csv
import json
import pathlib
import platform
import time

import clx.experiments as ex

ROOT = pathlib.Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "exp_thm1_conditions.yaml"


def history(folder: pathlib.Path) -> dict:
    rows = list(csv.DictReader((folder / "history.csv").open()))
    out: dict = {}
    for r in rows:
        out.setdefault(r["method"], []).append((int(r["simulations"]), float(r["best_score"])))
    return out


def simulations_to(rows, margin: float):
    hit = [s for s, b in rows if b <= margin]
    return hit[0] if hit else None


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--budget", type=int, default=64)
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=pathlib.Path, default=ROOT / "runs" / "bench-falsify")
    p.add_argument("--set", dest="overrides", action="append", default=[], help="config override, e.g. t1=100")
    p.add_argument("--methods", default="random,cmaes,gradient")
    p.add_argument("--stop-at-counterexample", action="store_true",
                   help="stop each search at its first counterexample (default: use the whole budget to find the "
                        "most negative score, the deepest violation)")
    args = p.parse_args(argv)
    results = {}
    curves = {}
    for method in args.methods.split(","):
        t0 = time.perf_counter()
        folder = ex.falsify(CONFIG, args.out / method, method=method, budget=args.budget, seed=args.seed,
                            batch=args.batch, compare_random=False, overrides=args.overrides,
                            **({} if method == "random" else dict(stop_at_counterexample=args.stop_at_counterexample)))
        wall = time.perf_counter() - t0
        rec = json.loads((folder / "falsify.json").read_text())
        curves[method] = history(folder)[method]
        results[method] = dict(simulations=rec["search"]["simulations"],
                               first_counterexample=rec["search"]["first_counterexample"],
                               best_exact_score=float(rec["exact_score"]), search_wall_s=rec["search"]["wall_s"],
                               total_wall_s=wall)
    if "random" in curves:
        for method, r in results.items():
            r["random_simulations_to_same_margin"] = simulations_to(curves["random"], r["best_exact_score"])
    for method, r in results.items():
        print(f"{method:9s} sims {r['simulations']:5d}  first counterexample at {r['first_counterexample']}  "
              f"best exact score {r['best_exact_score']:.5g}  random reached it after "
              f"{r.get('random_simulations_to_same_margin')}  search {r['search_wall_s']:.1f} s "
              f"(total {r['total_wall_s']:.1f} s)")
    report = dict(config=str(CONFIG.relative_to(ROOT)), budget=args.budget, batch=args.batch, seed=args.seed,
                  stop_at_counterexample=args.stop_at_counterexample,
                  overrides=args.overrides, machine=platform.processor() or platform.machine(), results=results)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "falsify_bench.json").write_text(json.dumps(report, indent=2))
    return report


if __name__ == "__main__":
    main()
