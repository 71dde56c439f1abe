"""RESULTS.md and scaling.png from the benchmark's results (``results.json``)."""

from __future__ import annotations

import pathlib

from benchmarks.config import CONTROLLERS, HERE, T1
from benchmarks.measure import STIFF_CASES

# the targets the report checks (issue 9 and earlier); each row of the targets table reads its threshold here
SCIPY_RATIO_TARGET = 1000.0  # throughput over the plain scipy RK45 loop at N = 4096
STEPS_TARGET = 1600  # median steps per run at default gains (the plant's count without CL)
STIFF_RATIO_TARGET = 2.0  # a stiff case's steps over the default run's
PEER_RATIO_TARGET = 20.0  # throughput over the numba + LSODA peer on all cores
MILLION_TIME_TARGET_S = 600.0  # 10^6 default-config runs through clx run
GROWTH_RATIO_TARGET = 1.3  # per-run cost at N = 16384 over N = 4096
CEILING_RATIO_TARGET = 2.0  # the fixed-step fused ceiling's throughput over clx's
COLD_COMPILE_TARGET_S = 30.0  # trace + XLA compile in a fresh process, empty cache
WARM_COMPILE_TARGET_S = 10.0  # the same with the persistent cache warm
MEMORY_TARGET_MIB = 4096.0  # peak RSS of the chunked 10^6 job


def plot(res: dict, path: pathlib.Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 5))
    markers = dict(FSFB="o", OFBGradient="s", OFBComposite="^")
    for controller in CONTROLLERS:
        rows = [r for r in res.get("vmap", []) if r["controller"] == controller]
        if rows:
            ax.loglog([r["n"] for r in rows], [r["per_run_ms"] for r in rows], marker=markers[controller],
                      label=f"clx vmap, {controller} (1 device)")
    rows = [r for r in res.get("sharded", []) if r.get("solver", "default") == "default"]
    if rows:
        ax.loglog([r["n"] for r in rows], [r["per_run_ms"] for r in rows], marker="D", ls="--",
                  label=f"clx vmap, FSFB, sharded over {rows[0]['devices']} devices")
    ax.axhline(1e3 * res["scipy"]["per_run_s"], color="k", ls=":", label="scipy solve_ivp loop (FSFB)")
    if res.get("python_loop"):
        ax.axhline(1e3 * res["python_loop"]["per_run_s"], color="gray", ls="-.",
                   label="Python loop of jitted clx.simulate")
    c = res.get("ceiling")
    if c:
        ax.scatter([c["n"]], [c["per_run_ms"]], marker="*", s=160, color="crimson", zorder=5,
                   label=f"RK4 fused scan ceiling (h = {c['h']}), FSFB")
    ax.set_xlabel("batch size N (runs per call)")
    ax.set_ylabel("wall time per run (ms)")
    m = res["machine"]
    where = f"{m['device_kind']} ({m['backend']}); host " if m.get("backend") not in (None, "cpu") else ""
    ax.set_title(f"Per-run cost, t1 = {T1:g} s, rtol 1e-6\n{where}{m['cpu']}, {m['cores']} cores")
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
        default = {r["n"]: r for r in res.get("vmap", []) if r["controller"] == "FSFB"}
        L.append("Other solvers against the default solver (FSFB), same run, 1 device (ratio = solver / default):\n")
        L.append("| solver | N | runs/s | default runs/s | ratio | steps | default steps |")
        L.append("|---|---:|---:|---:|---:|---:|---:|")
        for r in rows:
            d = default.get(r["n"])
            if d:
                L.append(f"| {r['solver']} | {r['n']} | {_fmt(r['runs_per_s'])} | {_fmt(d['runs_per_s'])} | "
                         f"{r['runs_per_s'] / d['runs_per_s']:.2f} | {r['steps_mean']:.0f} | {d['steps_mean']:.0f} |")
        L.append("")
    peers = res.get("peers")
    if peers:
        L.append("## Strong peers: numba-compiled RHS under scipy, one process per core (`benchmarks/numba_model.py`)\n")
        if "error" in peers:
            L.append(f"Not run: {peers['error']}.\n")
        else:
            best = max((v["runs_per_s"] for k, v in peers.items() if isinstance(v, dict)), default=None)
            clx_best = max([r["runs_per_s"] for r in res.get("sharded", []) + (res.get("vmap_alt") or [])] +
                           [r["runs_per_s"] for r in res.get("vmap", []) if r["controller"] == "FSFB"], default=None)
            L.append("| peer | processes | runs/s (all cores) | ms per run per core | steps/run | x scipy loop |")
            L.append("|---|---:|---:|---:|---:|---:|")
            for k, v in peers.items():
                if isinstance(v, dict):
                    L.append(f"| numba RHS + {k} | {v['processes']} | {_fmt(v['runs_per_s'])} | "
                             f"{_fmt(1e3 * v['per_run_s_one_core'])} | {v['steps_mean'] or 0:.0f} | {_fmt(v['runs_per_s'] / sc)} |")
            versus = (f" Best clx row of this run: {_fmt(clx_best)} runs/s, {clx_best / best:.1f}x the best peer."
                      if clx_best and best else "")
            L.append(f"\nnumbalsoda: {peers['numbalsoda']}.{versus}\n")
    return L


def solver_target_rows(res: dict, best4096: dict | None) -> list[str]:
    """Issue 9's step, stiffness and peer targets, each with its ratio."""
    L = []
    sv = res.get("solvers")
    if sv:
        rows = {(r["solver"], r["case"]): r for r in sv["rows"]}
        ref = rows.get(("tsit5", "default"))
        if ref:
            matched = [r for r in sv["rows"] if r["case"] == "default" and r["max_abs_error"] <= ref["max_abs_error"]]
            best = min(matched, key=lambda r: r["steps_median"])
            fewest = min((r for r in sv["rows"] if r["case"] == "default"), key=lambda r: r["steps_median"])
            L.append(f"| median steps <= {STEPS_TARGET} at default gains, final error no worse than Tsit5's at rtol 1e-6 "
                     f"({ref['max_abs_error']:.2g}) | {best['solver']}: {best['steps_median']:,.0f} "
                     f"({best['steps_median'] / STEPS_TARGET:.2f}x the target; fewest at any error: {fewest['solver']} "
                     f"{fewest['steps_median']:,.0f} at {fewest['max_abs_error']:.2g}) | "
                     f"{'yes' if best['steps_median'] <= STEPS_TARGET else 'no'} |")
        stiff_cases = [case for case in STIFF_CASES if case != "default"]
        # kencarp5 (the default) does not run the k_n case: kencarp5_arm stands in for it there
        stand_ins = {"kencarp5": "kencarp5_arm"}
        by_solver = {}  # solver -> (worst ratio, cells) over its own default-gain steps, where every case ran
        for solver in dict.fromkeys(r["solver"] for r in sv["rows"]):
            d = rows.get((solver, "default"))
            cases = {case: rows.get((solver, case)) or rows.get((stand_ins.get(solver), case)) for case in stiff_cases}
            if d is None or None in cases.values():
                continue
            ratios = {case: r["steps_median"] / d["steps_median"] for case, r in cases.items()}
            by_solver[solver] = (max(ratios.values()), "; ".join(
                f"{case} {g:.2f}x" + ("" if cases[case]["solver"] == solver else f" ({cases[case]['solver']})")
                for case, g in ratios.items()))
        if by_solver:
            least = min(by_solver, key=lambda k: by_solver[k][0])
            others = [f"{k}: {c}" for k, (_, c) in by_solver.items() if k != least]
            L.append(f"| stiff cases <= {STIFF_RATIO_TARGET:g}x the default run's steps (each solver over its own "
                     f"default-gain steps) | {least}: {by_solver[least][1]}" + (f" (others: {' / '.join(others)})" if others else "")
                     + f" | {'yes' if by_solver[least][0] <= STIFF_RATIO_TARGET else 'no'} |")
    peer = (res.get("peers") or {}).get("LSODA")
    if isinstance(peer, dict) and best4096:
        g = best4096["runs_per_s"] / peer["runs_per_s"]
        L.append(f"| >= {PEER_RATIO_TARGET:g}x the numba + LSODA peer on all cores (N = 4096) | {g:.1f}x "
                 f"({best4096['runs_per_s']:.1f} against {peer['runs_per_s']:.1f} runs/s; {best4096['devices']} device(s), "
                 f"{best4096.get('solver', 'default')}) | "
                 f"{'yes' if g >= PEER_RATIO_TARGET else 'no'} |")
    return L


def report(res: dict) -> str:
    m = res["machine"]
    sc = res["scipy"]["runs_per_s"]
    vm = {(r["controller"], r["n"]): r for r in res.get("vmap", [])}
    sh = {r["n"]: r for r in res.get("sharded", []) if r.get("solver", "default") == "default"}
    sh_other = [r for r in res.get("sharded", []) if r.get("solver", "default") != "default"]
    c = res.get("ceiling")
    L = []
    L.append("# clx benchmarks\n")
    L.append(f"Produced by `{res['command']}` (see `benchmarks/bench.py`; `clx bench` runs the same).\n")
    if res.get("partial"):
        L.append("**Partial:** the run stopped before its end (a time limit or an error); these are the sections it "
                 "finished, from `results.partial.json`.\n")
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
    if "default_solver" in res:
        name = res["default_solver"]
        why = (" (`clx.auto_solver`: KenCarp5 for a law that exposes its CL block, as all three laws here do)"
               if name == "auto" else "")
        L.append(f"The clx rows use clx's default solver, `\"{name}\"`{why}.\n")
    L.append("| method | N | runs/s | ms per run | x scipy | steps/run | compile (s) |")
    L.append("|---|---:|---:|---:|---:|---:|---:|")
    L.append(f"| scipy `solve_ivp` loop (RK45), {res['scipy']['n_runs']} runs, extrapolated | 1 | {_fmt(sc, 3)} | "
             f"{_fmt(1e3 * res['scipy']['per_run_s'])} | 1 | {res['scipy']['steps_mean']:.0f} | - |")
    pl = res.get("python_loop")
    if pl:
        L.append(f"| Python loop over jitted `clx.simulate`, {pl['n_runs']} runs | 1 | {_fmt(pl['runs_per_s'], 2)} | "
                 f"{_fmt(1e3 * pl['per_run_s'])} | {_fmt(pl['runs_per_s'] / sc)} | {pl['steps_mean']:.0f} | "
                 f"{_fmt(pl['first_call_s'])} (first call) |")
    for (ctrl, n), r in sorted(vm.items(), key=lambda kv: (CONTROLLERS.index(kv[0][0]), kv[0][1])):
        if ctrl != "FSFB":
            continue
        L.append(f"| clx `vmap`, 1 device | {n} | {_fmt(r['runs_per_s'])} | {_fmt(r['per_run_ms'], 2)} | "
                 f"{_fmt(r['runs_per_s'] / sc, 0)} | {r['steps_mean']:.0f} | {_fmt(r['compile_s'])} |")
    for r in [r for _, r in sorted(sh.items())] + sh_other:
        mode = "" if r.get("solver", "default") == "default" else f", `{r['solver']}`"
        L.append(f"| clx `vmap`, sharded over {r['devices']} devices{mode} | {r['n']} | {_fmt(r['runs_per_s'])} | "
                 f"{_fmt(r['per_run_ms'], 2)} | {_fmt(r['runs_per_s'] / sc, 0)} | {r['steps_mean']:.0f} | "
                 f"{_fmt(r['compile_s'])} |")
    if c:
        L.append(f"| fixed-step RK4 fused `lax.scan` (ceiling), h = {c['h']} | {c['n']} | {_fmt(c['runs_per_s'])} | "
                 f"{_fmt(c['per_run_ms'], 2)} | {_fmt(c['runs_per_s'] / sc, 0)} | {c['steps']} | {_fmt(c['compile_s'])} |")
    if "agreement" in res:
        a = res["agreement"]
        L.append(f"\nscipy and clx agree: max |difference| of the final (q, q', theta_hat) over the {a['runs']} "
                 f"scipy runs = {a['max_abs_diff_final_state']:.1e}.")
    if c and c.get("h_given"):
        L.append(f"\nRK4 step: h = {c['h']} as given (`--ceiling-h`, not searched); its max final-state error over "
                 f"{c['n_acc']} runs against clx at rtol 1e-12: {c['rk4_max_abs_error']:.2e}, clx's at rtol 1e-6: "
                 f"{c['clx_max_abs_error']:.2e}.\n")
    elif c:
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
    at4096 = [vm.get(("FSFB", 4096)), sh.get(4096)] + [r for r in sh_other + (res.get("vmap_alt") or [])
                                                       if r["n"] == 4096 and r.get("controller", "FSFB") == "FSFB"]
    best4096 = max([r for r in at4096 if r], key=lambda r: r["runs_per_s"], default=None)
    if best4096:
        ratio = best4096["runs_per_s"] / sc
        L.append(f"| >= {SCIPY_RATIO_TARGET:g}x scipy loop at N = 4096 (warm) | {ratio:,.0f}x ({best4096['devices']} device(s), "
                 f"{best4096.get('solver', 'default')}); "
                 + (f"1 device: {vm[('FSFB', 4096)]['runs_per_s'] / sc:,.0f}x" if ("FSFB", 4096) in vm else "")
                 + f" | {'yes' if ratio >= SCIPY_RATIO_TARGET else 'no'} |")
    L.extend(solver_target_rows(res, best4096))
    for label, rows in (("1 device", vm), ("sharded", {("FSFB", k): v for k, v in sh.items()})):
        a, b = rows.get(("FSFB", 4096)), rows.get(("FSFB", 16384))
        if a and b:
            g = b["per_run_ms"] / a["per_run_ms"]
            L.append(f"| per-run cost N = 16384 within {GROWTH_RATIO_TARGET:g}x of N = 4096 ({label}) | {g:.2f}x "
                     f"(peak RSS {a['peak_rss_mib']:.0f} -> {b['peak_rss_mib']:.0f} MiB) | "
                     f"{'yes' if g <= GROWTH_RATIO_TARGET else 'no'} |")
    ref = vm.get(("FSFB", c["n"])) if c else None
    if ref:
        g = c["runs_per_s"] / ref["runs_per_s"]
        L.append(f"| within {CEILING_RATIO_TARGET:g}x of the fixed-step fused ceiling (same N = {c['n']}, 1 device) | "
                 f"ceiling is {g:.1f}x faster | {'yes' if g <= CEILING_RATIO_TARGET else 'no'} |")
    if "compile" in res:
        co = res["compile"]
        L.append(f"| cold compile under {COLD_COMPILE_TARGET_S:g} s | {co['cold']['compile_s']:.1f} s (trace + XLA, "
                 f"N = {co['n']}) | {'yes' if co['cold']['compile_s'] < COLD_COMPILE_TARGET_S else 'no'} |")
        L.append(f"| second process reuses the persistent cache, starts in seconds | {co['warm']['compile_s']:.1f} s "
                 f"(import + compile {co['warm']['import_and_compile_s']:.1f} s; cold {co['cold']['import_and_compile_s']:.1f} s) "
                 f"| {'yes' if co['warm']['compile_s'] < WARM_COMPILE_TARGET_S else 'no'} |")
    if "million" in res:
        for r in res["million"].get("runs", []):
            ext = (f"; extrapolated to {r['extrapolated_to']:,}: {r['extrapolated_wall_s'] / 3600:.1f} h"
                   if r.get("extrapolated_to") else "")
            L.append(f"| 10^6 runs in chunks, peak memory < {MEMORY_TARGET_MIB / 1024:g} GiB | ran {r['n']:,} runs ({r['n_chunks']} chunks of "
                     f"{r['chunk_size']}, {r.get('devices_used', 1)} devices): {r['wall_s'] / 60:.1f} min, "
                     f"{r['runs_per_s']:.0f} runs/s, peak RSS {r['peak_rss_mib']:.0f} MiB{ext} | "
                     f"{'memory: yes' if r['peak_rss_mib'] < MEMORY_TARGET_MIB else 'no'}"
                     f"{'' if r['n'] >= 1_000_000 else '; 10^6 itself not run'} |")
            if r["n"] >= 1_000_000:
                wall = r["n"] / r.get("runs_per_s_alone", r["runs_per_s"])
                L.append(f"| 10^6 runs through `clx run` in under {MILLION_TIME_TARGET_S / 60:.0f} min | "
                         f"{wall / 60:.0f} min at {r['n'] / wall:.0f} runs/s"
                         f"{' (the machine otherwise idle)' if 'runs_per_s_alone' in r else ''}: "
                         f"{wall / MILLION_TIME_TARGET_S:.1f}x the target | {'yes' if wall < MILLION_TIME_TARGET_S else 'no'} |")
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
        for r in m.get("runs", []):
            if r.get("note"):
                L.append(f"\n{r['n']:,} runs (`{r.get('command', 'python -m benchmarks.bench million')}`): {r['note']}.")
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
