"""The ``clx`` command line: ``clx run``, ``clx validate``, ``clx resume``, ``clx demo``."""

from __future__ import annotations

import contextlib
import json
import pathlib
import sys
import time
import warnings

import click
import jax.numpy as jnp
import numpy as np
from tabulate import tabulate

from ._bench import bench_command
from .._errors import ConfigError, ConfigWarning, FolderBusy
from .._yaml import read_yaml_file
from ..experiments._jax_setup import prepare_jax, split_host_devices
from ..experiments._loading import load_config
from ..experiments._runner import WorkerFailed, resume as resume_folder, run_experiment
from ..experiments._sections import StackConfig
from ..results._store import read_summary
from ..simulation._decay import decay_rate
from ..simulation._metrics import theorem_constant
from ..experiments._registry import CONTROLLERS, DEFAULT_TRAJECTORY, TRAJECTORIES, make_system
from ..report._report import report_command
from ..report._text import max_steps_advice, stalled_inertia_ratio
from ..simulation._simulate import STATUS_NAMES, simulate
from ..stacks._stack import Stack
from ..stats._confidence import chernoff_sample_size

_SET_HELP = "override a config key, e.g. --set controller.gains.kp=30 (value read as YAML); repeatable"


def _prepare_jax():
    prepare_jax()  # the XLA flag before the first computation starts the backend, then float64


def _split_host_devices():
    try:
        split_host_devices()
    except ValueError as err:  # a bad CLX_HOST_DEVICES: refused before any work
        _fail(err)


def _fail(err) -> None:
    click.echo(str(err), err=True)
    sys.exit(2)


def _format_warning(message, category, filename, lineno, line=None, _plain=warnings.formatwarning):
    """A ``ConfigWarning`` is said on one line, without the internal source line of the warning."""
    if issubclass(category, ConfigWarning):
        return f"clx: warning: {message}\n"
    return _plain(message, category, filename, lineno, line)


@click.group()
@click.version_option(package_name="clx")
def main():
    """clx: adaptive controllers of Euler-Lagrange systems, simulated by the thousands."""
    warnings.formatwarning = _format_warning


def sample_size_text(accuracy: float, confidence: float) -> str:
    """What ``n_samples: {accuracy, confidence}`` resolves to, as a sentence."""
    n = chernoff_sample_size(accuracy, confidence)
    return (f"accuracy {accuracy:g} at confidence {confidence:g} needs n_samples = {n} per grid point "
            "(Chernoff-Hoeffding: ceil(ln(2/delta) / (2 accuracy^2)), delta = 1 - confidence)")


@main.command()
@click.argument("config", type=click.Path(dir_okay=False))
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE", help=_SET_HELP)
@click.option("--accuracy", type=float, default=None,
              help="also print the n_samples this accuracy of the success fraction needs (with --confidence)")
@click.option("--confidence", type=float, default=None, help="confidence of --accuracy (e.g. 0.999)")
def validate(config, overrides, accuracy, confidence):
    """Check CONFIG (and overrides) without running anything."""
    _prepare_jax()
    try:
        cfg = load_config(config, overrides)
    except ConfigError as err:
        _fail(err)
    grid = f" ({cfg.n_grid} grid points x {cfg.n_samples})" if cfg.n_grid > 1 else ""
    click.echo(f"ok: {cfg.name}: {cfg.n_total} samples{grid}, {cfg.n_chunks} chunks of {cfg.resolved_chunk_size}, "
               f"controller {cfg.controller.name}{' (user law from ' + cfg.controller.module + ')' if cfg.controller.module else ''}"
               f", t1 = {cfg.t1} s")
    if cfg.n_samples_request is not None:
        click.echo("n_samples: " + sample_size_text(cfg.n_samples_request.accuracy, cfg.n_samples_request.confidence))
    if (accuracy is None) != (confidence is None):
        _fail("--accuracy and --confidence go together")
    if accuracy is not None:
        try:
            click.echo("requested: " + sample_size_text(accuracy, confidence))
        except ValueError as err:
            _fail(f"--accuracy/--confidence: {err}")


def summary_rows(table) -> list[list]:
    rows = []
    for col in ("e_final", "theta_tilde_final", "decay_rate_e", "decay_rate_theta", "decay_rate_y", "rate_theorem",
                "kappa", "lambda_min_stack"):
        if col not in table:
            continue
        v = table[col].to_numpy(float)
        v = v[np.isfinite(v)]
        if len(v):
            rows.append([col, f"{np.median(v):.4g}", f"{np.percentile(v, 95):.4g}", len(v)])
        else:
            rows.append([col, "-", "-", 0])
    return rows


def _ci_text(ci) -> str:
    return f"[{ci[0]:.3f}, {ci[1]:.3f}]" if ci else "-"


def fraction_rows(manifest: dict) -> list[list]:
    """Counts by status and the success count, each with its fraction and exact 95 % interval
    (read from the manifest; a manifest from before the intervals were recorded shows "-")."""
    counts = manifest["counts_by_status"]
    n = sum(counts.values())
    cis = manifest.get("counts_ci95", {})
    rows = [[k, v, f"{v / n:.3f}" if n else "-", _ci_text(cis.get(k))] for k, v in counts.items()]
    k = manifest.get("success_count", round(manifest["success_fraction"] * n))
    rows.append(["success", k, f"{manifest['success_fraction']:.3f}", _ci_text(manifest.get("success_ci95"))])
    return rows


def print_summary(out: pathlib.Path) -> None:
    table = read_summary(out)
    manifest = json.loads((out / "manifest.json").read_text())
    click.echo("")
    rows = fraction_rows(manifest)
    click.echo(tabulate(rows[:-1], headers=["status", "samples", "fraction", "95% CI"]))
    _, k, fraction, ci = rows[-1]
    n = sum(manifest["counts_by_status"].values())
    click.echo(f"\nsuccess: {k} of {n} samples ({fraction}, 95% CI {ci})")
    stalled = manifest["counts_by_status"].get("max_steps", 0)
    if stalled:
        solver = read_yaml_file(out / "config.yaml")["solver"]
        advice = max_steps_advice(solver["method"], solver["max_steps"],
                                  stalled_inertia_ratio(read_summary(out, columns=("status", "m1", "m2"))))
        click.echo(f"\n{stalled} of {n} samples stopped at max_steps ({solver['max_steps']}) on solver "
                   f"{solver['method']}: {advice}.")
    click.echo("")
    click.echo(tabulate(summary_rows(table), headers=["column", "median", "95%", "finite"]))
    rate = manifest.get("samples_per_s")
    timing = (f"compile {manifest['compile_time_s']:.1f} s, run {manifest['run_time_s']:.1f} s, "
              f"{rate:.1f} samples/s, " if rate else "")
    click.echo(f"\n{timing}peak memory {manifest['peak_rss_mb']:.0f} MB")
    click.echo(f"results: {out}")


@contextlib.contextmanager
def _exit_codes(out, bad_input: tuple, failed: tuple):
    """The CLI's exit codes for a run: 2 bad input (``bad_input``), 1 chunks failed (``failed``), 130
    interrupted (the finished chunks are saved; a rerun with ``--out`` resumes)."""
    try:
        yield
    except bad_input as err:
        _fail(err)
    except failed as err:
        click.echo(f"clx: {err}", err=True)
        sys.exit(1)
    except KeyboardInterrupt:
        click.echo(f"\ninterrupted: finished chunks are saved; rerun with --out {out or '<the folder above>'} "
                   "to resume", err=True)
        sys.exit(130)


def _run(config, out, overrides, progress, process_index, process_count, in_process=False, chunk_timeout=None,
         allow_modules=()):
    with _exit_codes(out, (ConfigError, FolderBusy), (WorkerFailed,)):
        if config is None:  # resume
            folder = resume_folder(out, progress=progress, isolate=not in_process, chunk_timeout=chunk_timeout,
                                   allow_modules=allow_modules)
        else:
            folder = run_experiment(config, out, overrides=overrides, progress=progress, process_index=process_index,
                                    process_count=process_count, isolate=not in_process, chunk_timeout=chunk_timeout)
    if (folder / "manifest.json").exists() and (folder / "summary.parquet").exists():
        print_summary(folder)
    else:
        click.echo(f"this process's chunks are done; results will be merged into {folder} by the last process")


def _run_on_cluster(config, out, overrides, progress, cluster) -> pathlib.Path:
    """``clx run CONFIG --cluster SPEC``: ``clx.experiments.run_cluster`` with the CLI's exit codes."""
    from ..experiments._cluster import ChunksFailed, ClusterSpecError, run_cluster

    try:
        with _exit_codes(out, (ConfigError, ClusterSpecError, FolderBusy), (ChunksFailed,)):
            return run_cluster(config, out, cluster=cluster, overrides=overrides, progress=progress)
    except ImportError as err:  # Dask is imported when the cluster starts
        _fail(f"--cluster needs Dask distributed: pip install 'clx[cluster]' ({err})")


@main.command()
@click.argument("config", type=click.Path(dir_okay=False))
@click.option("--out", type=click.Path(file_okay=False), default=None,
              help="results folder (default runs/<name>-<timestamp>); an existing one is resumed")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE", help=_SET_HELP)
@click.option("--progress/--no-progress", default=True, help="progress bar on stderr")
@click.option("--process-index", type=int, default=0, show_default=True, help="this process runs chunks c % count == index")
@click.option("--process-count", type=int, default=1, show_default=True)
@click.option("--in-process", is_flag=True,
              help="compute in this process (default: in a watched worker process that is restarted if XLA hangs)")
@click.option("--chunk-timeout", type=float, default=None, metavar="SECONDS",
              help="also limit the wall time of one chunk (default: none; a worker that uses no CPU for 60 s is "
                   "taken for hung and replaced)")
@click.option("--cluster", default=None, metavar="local:N | tcp://HOST:PORT",
              help="schedule the chunks with Dask: N local worker processes, or a running scheduler "
                   "(pip install 'clx[cluster]'; see docs/scaling.md)")
def run(config, out, overrides, progress, process_index, process_count, in_process, chunk_timeout, cluster):
    """Run the Monte Carlo experiment of CONFIG (resumes when --out holds a partial run). On a CPU
    host each chunk is split over one XLA device per core (CLX_HOST_DEVICES=N or auto, the
    default; not with --cluster or --process-count > 1, where the processes share the cores)."""
    if not cluster and process_count == 1:
        _split_host_devices()
    _prepare_jax()
    if cluster:
        return print_summary(_run_on_cluster(config, out, overrides, progress, cluster))
    _run(config, out, overrides, progress, process_index, process_count, in_process, chunk_timeout)


@main.command()
@click.argument("config", type=click.Path(dir_okay=False))
@click.option("--out", type=click.Path(file_okay=False), required=True, help="the falsification folder")
@click.option("--budget", type=int, default=200, show_default=True, help="simulations the search may use")
@click.option("--method", type=click.Choice(["gradient", "cmaes", "random"]), default="gradient", show_default=True)
@click.option("--claim", type=click.Choice(["envelope", "theta_convergence", "tracking"]), default="envelope",
              show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--batch", type=int, default=16, show_default=True,
              help="candidates per batched call (gradient restarts, CMA-ES population, random draws)")
@click.option("--no-random", is_flag=True, help="skip the comparison with random sampling at the same budget")
@click.option("--from-results", "starts_from", type=click.Path(file_okay=False, exists=True), default=None,
              help="a results folder of CONFIG: the gradient search starts from its worst runs")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE", help=_SET_HELP)
def falsify(config, out, budget, method, claim, seed, batch, no_random, starts_from, overrides):
    """Search CONFIG's sampled inputs for a counterexample to a claim; replay the best one (docs/falsification.md)."""
    import json

    from ..experiments._falsify import falsify as run_falsify

    _prepare_jax()
    try:
        folder = run_falsify(config, out, claim=claim, method=method, budget=budget, seed=seed, batch=batch,
                             compare_random=not no_random, overrides=overrides, starts_from=starts_from)
    except (ConfigError, ValueError) as err:
        _fail(err)
    result = json.loads((pathlib.Path(folder) / "falsify.json").read_text())
    click.echo(result["line"])
    click.echo(f"wrote {folder} (replay: clx run {pathlib.Path(folder) / result['replay']})")


@main.command()
@click.argument("folder", type=click.Path(file_okay=False, exists=True))
@click.option("--progress/--no-progress", default=True)
@click.option("--in-process", is_flag=True, help="compute in this process (default: a watched worker process)")
@click.option("--chunk-timeout", type=float, default=None, metavar="SECONDS")
@click.option("--allow-module", "allow_modules", multiple=True, type=click.Path(dir_okay=False), metavar="FILE",
              help="import this user file of the config although it lies outside the original config's folder "
                   "(a module file executes as Python); repeatable")
def resume(folder, progress, in_process, chunk_timeout, allow_modules):
    """Resume (or re-merge) the run in FOLDER from its own config.yaml (host devices as for run).
    The recorded config and user files are checked before anything is imported."""
    _split_host_devices()
    _prepare_jax()
    _run(None, pathlib.Path(folder), (), progress, 0, 1, in_process, chunk_timeout, allow_modules)


@main.command()
@click.option("--t1", type=float, default=40.0, show_default=True)
def demo(t1):
    """Run the paper's three controllers once each on the default plant, trajectory and stack."""
    _prepare_jax()
    system = make_system("two_link_planar")
    tname, tkw = DEFAULT_TRAJECTORY["two_link_planar"]
    traj = TRAJECTORIES[tname](**tkw)
    stack = Stack(times=StackConfig().time_values())
    rows = []
    for name in ("fsfb", "ofb_gradient", "ofb_composite"):
        ctrl = CONTROLLERS[name]()
        t0 = time.perf_counter()
        sol = simulate(system, ctrl, traj, stack, q0=jnp.array([0.3, -0.3]), theta_hat0=jnp.zeros(system.p), t1=t1,
                       rtol=1e-8, atol=1e-10, n_save=401)
        wall = time.perf_counter() - t0
        kappa = theorem_constant(system, ctrl)
        e_norm = jnp.linalg.norm(sol.e, axis=-1)
        th_norm = jnp.linalg.norm(sol.theta_tilde, axis=-1)
        rows.append([name, ctrl.theorem, STATUS_NAMES[int(sol.status)], f"{float(e_norm[-1]):.3e}",
                     f"{float(th_norm[-1]):.3e}", f"{float(decay_rate(sol.ts, e_norm)):.3f}",
                     f"{float(decay_rate(sol.ts, th_norm)):.3f}", f"{kappa:.3g}", f"{wall:.1f}"])
    click.echo(f"two_link_planar, {tname}, {stack.size}-point stack, q0 = (0.3, -0.3), theta_hat0 = 0, t1 = {t1} s, "
               "rtol 1e-8, atol 1e-10")
    click.echo(tabulate(rows, headers=["controller", "theorem", "status", "|e(t1)|", "|theta_tilde(t1)|",
                                       "decay rate e", "decay rate theta", "kappa", "wall s"]))
    click.echo("decay rates: over the decay phase only (nan: less than a decade of decay above the floor); the "
               "default gains give the theorems no rate of their own to compare with (k_n1 = k_n2 = 0)")


main.add_command(report_command, name="report")
main.add_command(bench_command, name="bench")



@main.command()
@click.argument("config", type=click.Path(dir_okay=False))
@click.option("--out", type=click.Path(file_okay=False), required=True, help="the search folder to write")
@click.option("--set", "overrides", multiple=True, metavar="KEY=VALUE", help=_SET_HELP)
def search(config, out, overrides):
    """The radius search of CONFIG (its search section): per gain, R* by doubling and bisection, every
    probe recorded in OUT, with the theorem's predicted radius; writes OUT/search.md and radius.png."""
    from ..experiments._radius_search import radius_search
    from ..report._radius import RADIUS_PLOT, radius_section

    _split_host_devices()
    _prepare_jax()
    try:
        folder = radius_search(config, out, overrides=overrides)
    except (ConfigError, ValueError) as err:
        _fail(err)
    text = radius_section([folder], folder / RADIUS_PLOT)
    (folder / "search.md").write_text(text)
    click.echo(text)
