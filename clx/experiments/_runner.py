"""The runner: ``run_experiment`` (run or resume a config into a results folder), ``run_chunk``
(one chunk: sample, measure, store) and the watched worker process.

Processes: ``run_experiment(..., process_index=k, process_count=m)`` runs the chunks
``c % m == k`` into the shared folder. After its own chunks, a process merges the results if
every chunk file exists; so the last process to finish merges (merging is idempotent, and a
later ``clx run`` on a finished folder re-merges without computing anything).
"""

from __future__ import annotations

import datetime
import multiprocessing as mp
import os
import pathlib
import platform
import queue as queue_mod
import sys
import time
import traceback
import warnings

from tqdm.auto import tqdm

from ._guard import die_with_parent, folder_lock, naming_the_parent
from ._jax_setup import prepare_jax
from ._loading import load_config
from ._manifest import peak_rss_mb
from ._measure import compile_batch, measure_chunk
from ._merge import merge_results
from ._recorded import check_resumable
from ._sampling import Plan, make_plan
from ._schema import ExperimentConfig
from .._errors import ConfigError, FolderError
from ..results._files import read_record
from ..results._store import (chunk_path, discard_chunk, done_chunks, merge_is_current, now, pending_chunks,
                              prepare_folder, remove_stale_temporaries, verify_chunk, write_chunk, write_session)


def run_chunk(plan: Plan, c: int, *, executor=None) -> dict:
    """Simulate chunk ``c`` and write its files atomically; return its stats.

    ``executor``: a callable ``inputs -> outputs`` replacing the compiled batch function (e.g.
    ``clx.experiments.shard_batch(clx.experiments.batch_function(plan))``)."""
    compiled = compile_batch(plan) if executor is None else None
    result = measure_chunk(plan, c, executor if executor is not None else compiled.fn)
    wall = result.wall_s
    stats = dict(chunk=c, n_valid=result.n_valid, wall_s=wall,
                 samples_per_s=result.n_valid / wall if wall > 0 else None, pid=os.getpid(), host=platform.node(),
                 finished=now(), counts=result.counts, devices=None if compiled is None else compiled.devices)
    write_chunk(plan.out, c, result.table, result.arrays, stats)
    return stats


def default_out(config: ExperimentConfig) -> pathlib.Path:
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    return pathlib.Path("runs") / f"{config.name}-{stamp}"


def _worker_main(config_dict, out, process_index, process_count, queue, parent_pid=None):
    """Body of the supervised worker process: compile, run the pending chunks, report each. It
    dies with its parent (``guard.die_with_parent``)."""
    if parent_pid is not None:
        die_with_parent(parent_pid)
    try:
        prepare_jax()
        with warnings.catch_warnings():  # the parent already said them
            warnings.simplefilter("ignore")
            config = load_config(config_dict)
        plan = make_plan(config, out)
        todo = pending_chunks(plan, process_index, process_count)
        queue.put(("compiled", compile_batch(plan).compile_time_s))
        hang = os.environ.get("CLX_FAULT_HANG_ONCE")  # fault injection for the tests: "<chunk>:<marker file>"
        for c in todo:
            queue.put(("begin", c))
            if hang and int(hang.split(":", 1)[0]) == c and not os.path.exists(hang.split(":", 1)[1]):
                pathlib.Path(hang.split(":", 1)[1]).touch()
                time.sleep(10**6)
            queue.put(("chunk", run_chunk(plan, c)))
        queue.put(("done", peak_rss_mb()))
    except ConfigError as err:  # a refusal (a full disk, a folder that is not clx's): said as such
        queue.put(("refused", err.problems))
    except BaseException:  # noqa: BLE001 (everything goes back to the supervisor)
        queue.put(("error", traceback.format_exc()))


class WorkerFailed(RuntimeError):
    """The supervised worker failed (an exception, a crash, or too many hangs)."""


def _cpu_seconds(proc) -> float | None:
    """User + system CPU time of a process, all threads (None when unknown)."""
    try:
        import psutil  # optional: without it, no stall detection

        t = psutil.Process(proc.pid).cpu_times()
        return float(t.user + t.system)
    except Exception:  # noqa: BLE001 (gone, or psutil missing)
        return None


def _supervise(plan: Plan, process_index, process_count, *, say, bar, chunk_timeout, stall_timeout=60.0,
               max_restarts=5) -> dict:
    """Run this process's pending chunks in a spawned worker process and watch it.

    The XLA:CPU deadlock (see ``jax_setup.configure_xla_cpu``) leaves every thread of the worker
    asleep, so a worker whose CPU time has not grown for ``stall_timeout`` seconds is taken for
    hung, killed and replaced; the new worker resumes from the saved chunks. ``chunk_timeout``
    (seconds, off by default) also limits the wall time of one chunk (doubled after each restart).
    Returns the session statistics summed over the workers."""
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
        proc = ctx.Process(target=_worker_main, args=(config_dict, str(plan.out), process_index, process_count, q, os.getpid()),
                           daemon=True)
        with naming_the_parent():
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
                        say(f"clx: the worker died (exit code {proc.exitcode}) at chunk {current}; restarting it")
                        break
                    t = time.monotonic()
                    cpu = _cpu_seconds(proc)
                    if cpu is not None and (cpu_mark is None or cpu - cpu_mark >= 1.0):
                        cpu_mark, cpu_mark_time = cpu, t
                    stalled = cpu is not None and t - cpu_mark_time > stall_timeout
                    late = deadline is not None and t > deadline
                    if stalled or late:
                        totals["restarts"] += 1
                        totals["hung_chunks"].append(current)
                        why = (f"used no CPU for {stall_timeout:.0f} s" if stalled
                               else f"ran past its {chunk_timeout * scale:.0f} s limit")
                        say(f"clx: the worker {why} at chunk {current} (XLA:CPU hang); restarting it, it resumes "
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
                    _restart_rate(bar)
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
                elif kind == "refused":
                    proc.join()
                    raise FolderError(value)
        finally:
            if proc.is_alive():
                proc.kill()
                proc.join()
    return totals


def _restart_rate(bar) -> None:
    """Start the bar's clock after a compile, so its samples/s are compute only (the compile is
    reported on its own line)."""
    if bar.n == 0:
        bar.reset(total=bar.total)
    else:
        bar.unpause()


def _messages(progress: bool):
    """``say``: progress lines (hidden by ``progress=False``); ``tell``: what is always said (a
    resume, a recomputed chunk). Both print above the bar (``tqdm.write``)."""

    def tell(*parts):
        tqdm.write(" ".join(map(str, parts)), file=sys.stderr)
        sys.stderr.flush()

    return (tell if progress else (lambda *a: None)), tell


def verify_chunks(out, chunks, tell) -> list[int]:
    """Check the content of the finished ``chunks`` against their index; a bad one is removed
    (so it is recomputed) with a line naming it. Returns the bad chunks."""
    bad = []
    for c in chunks:
        problem = verify_chunk(out, c)
        if problem is not None:
            tell(f"clx: warning: chunk {c} ({chunk_path(out, c, 'parquet').name}) is corrupt: {problem}; "
                 "it is recomputed")
            discard_chunk(out, c)
            bad.append(c)
    return bad


def _run_in_process(plan: Plan, todo, executor, session: dict, say, bar) -> None:
    if executor is None:
        say(f"clx: compiling the batched run ({plan.chunk_size} samples per chunk)...")
        compiled = compile_batch(plan)
        say("clx: compiled function reused" if compiled.reused else f"clx: compiled in {compiled.compile_time_s:.1f} s")
        session.update(compile_time_s=compiled.compile_time_s, compile_cached=compiled.reused)
        _restart_rate(bar)
    for k, c in enumerate(todo):
        bar.set_postfix_str(f"chunk {k + 1}/{len(todo)}")
        stats = run_chunk(plan, c, executor=executor)
        session["run_time_s"] += stats["wall_s"]
        session["samples_computed"] += stats["n_valid"]
        session["chunks_computed"] += 1
        bar.update(stats["n_valid"])


def run_experiment(config_or_path, out=None, *, overrides=(), progress=True, process_index: int = 0,
                   process_count: int = 1, executor=None, isolate: bool = False,
                   chunk_timeout: float | None = None, stall_timeout: float = 60.0, controller=None,
                   trajectory=None) -> pathlib.Path:
    """Run (or resume) an experiment into folder ``out`` and return the folder.

    ``config_or_path``: a YAML path, a mapping or an ``ExperimentConfig``; ``overrides``:
    ``["a.b=value", ...]``. Chunks already in the folder are skipped; this process runs the
    chunks ``c % process_count == process_index``. The results are merged when every chunk file
    exists (by whichever process finishes last). ``executor``: see ``run_chunk``.

    ``isolate=True`` (the CLI's default) computes the chunks in a spawned worker process watched
    by this one: a worker that uses no CPU for ``stall_timeout`` seconds (or, if given, spends
    more than ``chunk_timeout`` seconds on one chunk) is taken for an XLA:CPU hang and replaced
    by a new worker that resumes (see ``_supervise``).

    ``controller`` / ``trajectory``: a class or factory defined in Python (a notebook cell) that
    takes the place of the config's controller / trajectory section (see ``load_config``); it
    runs in this process (``isolate=False``: a spawned worker could not import it)."""
    prepare_jax()
    if not 0 <= process_index < process_count:
        raise ValueError(f"need 0 <= process_index < process_count, got {process_index}, {process_count}")
    if isolate and (controller is not None or trajectory is not None):
        raise ValueError("a controller or trajectory given as a Python object runs in this process: use "
                         "isolate=False (a spawned worker cannot import a class defined in a notebook), or put it "
                         "in a file and name it in the config (module: my_law.py, name: MyLaw)")
    config = load_config(config_or_path, overrides, controller=controller, trajectory=trajectory)
    out = pathlib.Path(out) if out is not None else default_out(config)
    plan = make_plan(config, out)
    prepare_folder(plan)
    say, tell = _messages(progress)
    with folder_lock(out, process_index, process_count):
        if process_count == 1:  # no other process writes the folder now
            remove_stale_temporaries(out)
        _run_locked(plan, say, tell, process_index, process_count, executor, isolate, chunk_timeout,
                    stall_timeout, progress)
    return out


def roles_recorded(out: pathlib.Path, config: ExperimentConfig) -> bool:
    """The manifest records the config's ``report:`` and ``claim:`` as they are now (else a merge,
    which computes nothing, records them: e.g. a section added to a finished folder's config.yaml)."""
    try:
        manifest = read_record(pathlib.Path(out) / "manifest.json")
    except (OSError, ValueError):
        return False
    return all(manifest.get(key) == value for key, value in config.report_records().items())


def _run_locked(plan, say, tell, process_index, process_count, executor, isolate, chunk_timeout, stall_timeout,
                progress) -> None:
    config, out = plan.config, plan.out
    mine_done = [c for c in sorted(done_chunks(out)) if c % process_count == process_index and c < plan.n_chunks]
    verified = set(mine_done) - set(verify_chunks(out, mine_done, tell))
    todo = pending_chunks(plan, process_index, process_count)
    n_mine = len(range(process_index, plan.n_chunks, process_count))
    say(f"clx: {config.name}: {plan.n_total} samples in {plan.n_chunks} chunks of {plan.chunk_size} -> {out}")
    if n_mine > len(todo):
        tell(f"clx: resuming: {n_mine - len(todo)} of {n_mine} chunks already done")
    isolated = bool(isolate and executor is None)
    session = dict(process_index=process_index, process_count=process_count, pid=os.getpid(), host=platform.node(),
                   started=now(), isolated=isolated, compile_time_s=0.0, compile_cached=False, run_time_s=0.0,
                   samples_computed=0, chunks_computed=0, chunks_resumed=n_mine - len(todo), restarts=0)
    start_done = set(mine_done)
    outputs = ("plots/rates.png",) if config.output.plots else ()
    if (not todo and len(verified) == plan.n_chunks and merge_is_current(out, plan.n_chunks, outputs)
            and roles_recorded(out, config)):
        tell(f"clx: nothing to compute: all {plan.n_chunks} chunks are done and merged in {out}")
        return

    def unverified(done):  # finished chunks not verified yet and not written by this process
        return sorted(c for c in done - verified
                      if not (c % process_count == process_index and c not in start_done))

    for _attempt in range(2):  # a second pass recomputes chunks found corrupt before the merge
        if todo:
            _compute(plan, todo, session, say, process_index, process_count, executor, isolated, chunk_timeout,
                     stall_timeout, progress)
        elif "samples_per_s" not in session:
            session.update(samples_per_s=None, peak_rss_mb=peak_rss_mb())
        done = {c for c in done_chunks(out) if c < plan.n_chunks}
        if len(done) < plan.n_chunks:
            break
        bad = verify_chunks(out, unverified(done), tell)
        verified |= done - set(bad)
        start_done -= set(bad)
        todo = pending_chunks(plan, process_index, process_count)
        if not todo:
            break
    done = {c for c in done_chunks(out) if c < plan.n_chunks}
    if len(done) == plan.n_chunks:
        say("clx: merging results...")
        merge_results(plan, session)
    else:
        say(f"clx: {plan.n_chunks - len(done)} chunks of other processes are not finished; the last process to "
            "finish merges")


def _compute(plan, todo, session, say, process_index, process_count, executor, isolated, chunk_timeout,
             stall_timeout, progress) -> None:
    config, out = plan.config, plan.out
    n_todo = todo.n_samples(plan.chunk_size, plan.n_total)
    bar = tqdm(total=n_todo, unit="sample", desc=config.name, disable=not progress, dynamic_ncols=True,
               file=sys.stderr)
    try:
        if isolated:
            say(f"clx: computing in a watched worker process ({plan.chunk_size} samples per chunk)...")
            totals = _supervise(plan, process_index, process_count, say=say, bar=bar, chunk_timeout=chunk_timeout,
                                stall_timeout=stall_timeout)
            for key, value in totals.items():
                if key == "peak_rss_mb":
                    session[key] = max(session.get(key) or 0.0, value)
                elif isinstance(value, list):
                    session[key] = session.get(key, []) + value
                else:
                    session[key] = session.get(key, 0) + value
        else:
            _run_in_process(plan, todo, executor, session, say, bar)
    finally:
        bar.close()
        run_time = session["run_time_s"]
        session.update(finished=now(), peak_rss_mb=max(session.get("peak_rss_mb") or 0.0, peak_rss_mb()),
                       samples_per_s=session["samples_computed"] / run_time if run_time > 0 else None)
        write_session(out, session, process_index)


def resume(folder, *, progress=True, isolate: bool = False, chunk_timeout: float | None = None,
           allow_modules=()) -> pathlib.Path:
    """Resume (or re-merge, computing nothing) the run in ``folder`` from its own config.yaml,
    after ``recorded.check_resumable`` (nothing is imported before it passes; ``allow_modules``:
    user files the caller names explicitly, which may then lie anywhere)."""
    folder = pathlib.Path(folder)
    for name in ("config.yaml", "plan.json"):
        if not (folder / name).exists():
            raise FolderError([("", f"{folder} has no {name}: not a clx results folder")])
    check_resumable(folder, allow_modules)
    return run_experiment(folder / "config.yaml", folder, progress=progress, isolate=isolate,
                          chunk_timeout=chunk_timeout)
