"""An experiment's chunks as Dask tasks: dynamic scheduling, retries, lost workers, a dashboard.

``run_cluster(config, out, cluster="local:4")`` (``clx run CONFIG --out DIR --cluster local:4``)
starts a ``distributed.LocalCluster`` of 4 worker processes with one thread each;
``cluster="tcp://HOST:PORT"`` (or ``tls://...``, or ``file:SCHEDULER.json`` written by
``dask scheduler --scheduler-file``) connects to a running scheduler whose workers may be on other
hosts (Slurm, PBS: see docs/scaling.md). The client submits one task per pending chunk; a worker
computes its chunk on all of its local devices and writes the chunk files atomically into ``out``,
which must be the same path on every host (a shared file system). The client collects the tasks
as they complete, shows the usual progress bar and merges when every chunk is there.

Failures: a task that raises is retried ``retries`` times (Dask ``retries=``); a task whose worker
dies is rescheduled by the scheduler on another worker (at most ``retries`` times here, through
``distributed.scheduler.allowed-failures``, for a local cluster; a running scheduler keeps its own
setting). A chunk that still fails is reported by index while the others complete; nothing is then
merged (a summary never covers part of an experiment) and ``ChunksFailed`` names the chunks. A rerun
of the same command, like a rerun after an interrupted client, computes only the missing chunks.

Compilation: the first worker to need the batched program traces, exports (``jax.export``) and
compiles it, filling the persistent compilation cache (``CLX_CACHE_DIR``, on a shared file system
for several hosts), and publishes the export on the scheduler; the other workers of the same
device kind wait for it, then deserialize it and load the compiled program from the cache instead
of tracing and compiling it again (see ``_program``). Every worker keeps it for its later chunks.

Results equal a single-process run sample for sample: a chunk's inputs depend on the sample indices
only and every worker runs the same program on the same chunk shape.
"""

from __future__ import annotations

import contextlib
import datetime
import hashlib
import json
import os
import pathlib
import platform
import sys
import time
import uuid
import warnings

# The runner, in one place: the only functions of the experiment engine this module uses.
from ._cache import cache_dir, enable_compilation_cache
from .._caches import BoundedCache
from ._jax_setup import configure_xla_cpu, enable_x64
from ._loading import load_config
from ._manifest import peak_rss_mb
from ._measure import batch_function, compile_batch
from ._merge import merge_results
from ._guard import folder_lock
from ._runner import default_out, run_chunk, verify_chunks
from ._sampling import make_plan
from ..results._files import atomic_write_text
from ..results._store import (chunk_done, chunk_path, discard_chunk, done_chunks, pending_chunks,
                                prepare_folder, remove_stale_temporaries, verify_chunk)

__all__ = ["ChunksFailed", "ClusterSpecError", "compute_chunk", "connect", "parse_cluster", "run_cluster"]

SCHEMES = ("tcp://", "tls://", "ucx://", "ws://", "wss://")
SPEC_HELP = ("local:N (N >= 1 worker processes on this host), a scheduler address tcp://HOST:PORT "
             "(also tls://, ucx://, ws://, wss://), or file:PATH (a scheduler file of `dask scheduler --scheduler-file`)")
COMPILE_WAIT_POLL_S = 5.0
CONNECT_TIMEOUT_S = 30.0


def _now() -> str:
    return datetime.datetime.now().astimezone().isoformat(timespec="seconds")


class ClusterSpecError(ValueError):
    """A ``--cluster`` value that is none of the allowed forms."""


class ChunksFailed(RuntimeError):
    """Some chunks failed after their retries; the others are saved. ``failed``: chunk -> reason."""

    def __init__(self, out: pathlib.Path, failed: dict[int, str]):
        self.out, self.failed = out, dict(sorted(failed.items()))
        lines = "\n".join(f"  chunk {c}: {why}" for c, why in self.failed.items())
        super().__init__(f"{len(self.failed)} chunks failed after their retries: {sorted(self.failed)} (nothing merged; "
                         f"the other chunks are saved in {out}: rerun the same command to retry only these)\n{lines}")


def parse_cluster(spec: str) -> tuple[str, object]:
    """``("local", N)``, ``("address", "tcp://...")`` or ``("file", path)`` for a ``--cluster`` value."""
    s = str(spec).strip()
    if s.startswith("local:"):
        try:
            n = int(s[len("local:"):])
        except ValueError:
            n = 0
        if n >= 1:
            return "local", n
    elif s.startswith(SCHEMES) and len(s.split("://", 1)[1]) > 0:
        return "address", s
    elif s.startswith("file:") and len(s) > len("file:"):
        return "file", os.path.expanduser(s[len("file:"):])
    raise ClusterSpecError(f"--cluster: {spec!r} is not a cluster; allowed: {SPEC_HELP}")


def worker_env() -> dict:
    """Environment of local worker processes: float64, the single-threaded Eigen pool, this
    process's compilation cache (resolved, so a relative ``CLX_CACHE_DIR`` means the same folder)."""
    configure_xla_cpu()
    directory = cache_dir()
    return {"XLA_FLAGS": os.environ["XLA_FLAGS"], "JAX_ENABLE_X64": "1",
            "CLX_CACHE_DIR": str(directory) if directory is not None else "off"}


@contextlib.contextmanager
def connect(cluster, *, retries: int = 2, dashboard_address: str | None = ":8787"):
    """A ``distributed.Client`` for ``cluster`` (a spec of ``parse_cluster`` or a ``Client``),
    closed (with its local cluster) on exit."""
    import dask
    from distributed import Client, LocalCluster

    if isinstance(cluster, Client):
        yield cluster
        return
    kind, value = parse_cluster(cluster)
    local = None
    if kind == "local":
        with dask.config.set({"distributed.scheduler.allowed-failures": retries}):
            local = LocalCluster(n_workers=value, threads_per_worker=1, processes=True, env=worker_env(),
                                 dashboard_address=dashboard_address)
        client = Client(local)
    else:
        client = _reach(Client, kind, value, cluster)
    try:
        yield client
    finally:
        client.close()
        if local is not None:
            local.close()


def _reach(Client, kind: str, value: str, spec):
    """A client of the running scheduler at ``value`` (an address, or a scheduler file that must
    exist), or ``ClusterSpecError`` after ``CONNECT_TIMEOUT_S`` (Dask would otherwise wait forever
    for a scheduler file to appear)."""
    if kind == "file" and not os.path.isfile(value):
        raise ClusterSpecError(f"--cluster {spec}: the scheduler file {value} does not exist (`dask scheduler "
                               "--scheduler-file PATH` writes it)")
    try:
        if kind == "file":
            return Client(scheduler_file=value, timeout=CONNECT_TIMEOUT_S)
        return Client(value, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError, ValueError) as err:
        why = str(err).splitlines()[0][:200] if str(err) else type(err).__name__
        raise ClusterSpecError(f"--cluster {spec}: cannot reach the scheduler within {CONNECT_TIMEOUT_S:.0f} s "
                               f"({why})") from None


# ----------------------------------------------------------------------------------------------
# Worker side
# ----------------------------------------------------------------------------------------------

_PLANS = BoundedCache("a worker's plans by (fingerprint, out)", 4)
_PROGRAMS = BoundedCache("a worker's compiled batch functions by program name", 4)
_CACHE_HITS = [0]  # persistent-cache hits of this process (jax.monitoring)


def _setup_worker() -> None:
    """Idempotent: float64, the Eigen flag (effective before the backend starts), the compilation
    cache, and a counter of its hits."""
    if getattr(_setup_worker, "done", False):
        return
    import jax.monitoring

    configure_xla_cpu()
    enable_x64()
    enable_compilation_cache()
    jax.monitoring.register_event_listener(
        lambda event, **kw: _CACHE_HITS.__setitem__(0, _CACHE_HITS[0] + 1)
        if event == "/jax/compilation_cache/cache_hits" else None)
    _setup_worker.done = True


def _in_dask_worker() -> bool:
    try:
        from distributed import get_worker

        get_worker()
        return True
    except (ImportError, ValueError):
        return False


def _compile_exported(plan, exported):
    """``exported`` (a ``jax.export.Exported`` of the batch function) compiled for the chunk shape
    (loaded from the persistent compilation cache when another worker compiled it), and whether it was."""
    import jax

    lowered = jax.jit(exported.call).lower(plan.sample_inputs(plan.chunk_indices(0)[0]))
    hits = _CACHE_HITS[0]
    return lowered.compile(), _CACHE_HITS[0] > hits


def _compile_plan(plan):
    """``compile_batch(plan)`` (sharded over the local devices), and whether XLA's part came from the cache."""
    plan.sample_inputs(plan.chunk_indices(0)[0])  # compiles the input sampler first, outside the count
    hits = _CACHE_HITS[0]
    return compile_batch(plan).fn, _CACHE_HITS[0] > hits


def _program(plan) -> tuple[object, dict]:
    """The batch function of ``plan`` compiled for its chunk shape, shared by the workers.

    Tracing the batched program takes as long as compiling it, and JAX's persistent cache keeps
    only the compiled part; so the first worker to need a program traces it, exports it
    (``jax.export``), compiles it (filling the cache) and publishes the export on the scheduler;
    the workers of the same device kind wait meanwhile, then deserialize it and load the compiled
    program from the cache (a few seconds). A worker with several local devices, outside Dask, or
    when exporting fails, compiles with ``compile_batch(plan)`` (sharded over its devices)."""
    import jax

    t0 = time.perf_counter()
    tag = repr((plan.cache_key(), jax.__version__, jax.devices()[0].device_kind, jax.local_device_count()))
    name = "clx-program-" + hashlib.sha1(tag.encode()).hexdigest()[:16]

    def record(how, compiled, **extra):
        fn, hit = compiled
        _PROGRAMS.put(name, fn)
        took = time.perf_counter() - t0 - extra.get("wait_s", 0.0)  # the waiting is reported apart
        return fn, dict(how=how, program_s=took, cache_hit=hit, **extra)

    if name in _PROGRAMS:
        return _PROGRAMS.get(name), None
    if jax.local_device_count() > 1 or not _in_dask_worker():
        return record("compiled", _compile_plan(plan))
    from distributed import Event, Lock, Variable
    from jax import export

    lock, ready, shared = Lock(name), Event(name), Variable(name)
    while not ready.is_set():
        if lock.acquire(blocking=False):  # a dead holder's lease expires, so a waiter takes over
            blob = b""
            try:
                example = plan.sample_inputs(plan.chunk_indices(0)[0])
                try:
                    exported = export.export(jax.jit(batch_function(plan)))(example)
                    blob = bytes(exported.serialize())
                except Exception as err:  # noqa: BLE001 (not exportable: every worker compiles)
                    return record("compiled", _compile_plan(plan), export_error=repr(err)[:300])
                return record("compiled", _compile_exported(plan, exported))
            finally:
                shared.set(blob)
                ready.set()
                lock.release()
        ready.wait(timeout=COMPILE_WAIT_POLL_S)
    waited = time.perf_counter() - t0
    try:
        blob = shared.get(timeout=30)
    except Exception:  # noqa: BLE001 (the holder failed before publishing)
        blob = b""
    if not blob:
        return record("compiled", _compile_plan(plan), wait_s=waited)
    return record("loaded", _compile_exported(plan, export.deserialize(bytearray(blob))), wait_s=waited)


def _read_stats(out, c: int) -> dict:
    import numpy as np

    with np.load(chunk_path(out, c, "npz")) as z:
        return json.loads(str(z["stats"]))


def compute_chunk(config: dict, out: str, c: int) -> dict:
    """The task: compute chunk ``c`` of ``config`` (a dict) into folder ``out`` on this worker's
    local devices and return its stats (a chunk already saved is read back, not recomputed).
    The plan and its compiled program are kept for the worker's later chunks."""
    _setup_worker()
    if chunk_done(out, c):
        if verify_chunk(out, c) is None:
            return dict(_read_stats(out, c), already_done=True, compile_time_s=0.0)
        discard_chunk(out, c)  # its files do not match its index: computed again
    with warnings.catch_warnings():  # the client already said them, once
        warnings.simplefilter("ignore")
        cfg = load_config(config)
    key = (cfg.fingerprint(), out)
    plan = _PLANS.get(key)
    if plan is None:
        plan = _PLANS.put(key, make_plan(cfg, out))
    fn, record = _program(plan)
    stats = run_chunk(plan, c, executor=fn)
    try:
        from distributed import get_worker

        worker = get_worker().address
    except (ImportError, ValueError):
        worker = f"{platform.node()}:{os.getpid()}"
    stats.update(worker=worker, peak_rss_mb=peak_rss_mb(), compile=record,
                 compile_time_s=record["program_s"] if record else 0.0)
    return stats


# ----------------------------------------------------------------------------------------------
# Client side
# ----------------------------------------------------------------------------------------------


def _reason(future) -> str:
    if future.status == "error":
        exc = future.exception()
        return f"{type(exc).__name__}: {exc}".strip().splitlines()[0][:300]
    return f"task {future.status}"


def _gather(client, plan, todo, *, task, retries, bar, say) -> tuple[list, dict]:
    """Submit one task per chunk in ``todo``; collect stats as they complete, and failures."""
    from distributed import as_completed

    config, out = plan.config.to_dict(), str(plan.out)
    token = uuid.uuid4().hex[:8]
    futures = {client.submit(task, config, out, c, key=f"clx-chunk-{c:05d}-{token}", retries=retries, pure=False): c
               for c in todo}
    done, failed = [], {}
    try:
        for future in as_completed(futures):
            c = futures[future]
            if future.status == "finished":
                stats = future.result()
                done.append(stats)
                record = stats.get("compile")
                if record:
                    say(f"\nclx: worker {stats['worker']} {record['how']} the program in {record['program_s']:.1f} s"
                        + (f" (waited {record['wait_s']:.1f} s)" if "wait_s" in record else "")
                        + (" using the compilation cache" if record["cache_hit"] else ""))
                bar.update(stats["n_valid"])
            else:
                failed[c] = _reason(future)
                say(f"\nclx: chunk {c} failed after {retries} retries: {failed[c]}")
            bar.set_postfix_str(f"{len(done)}/{len(todo)} chunks" + (f", {len(failed)} failed" if failed else ""))
    finally:
        client.cancel([f for f in futures if not f.done()])
    return done, failed


def run_cluster(config_or_path, out=None, *, cluster, overrides=(), progress: bool = True, retries: int = 2,
                task=compute_chunk, dashboard_address: str | None = ":8787") -> pathlib.Path:
    """Run (or resume) an experiment into ``out`` with Dask; returns the folder.

    ``cluster``: ``"local:N"``, a scheduler address, ``"file:PATH"`` or a ``distributed.Client``.
    ``retries``: how many times a failed chunk (an exception, or a lost worker on a local cluster) is
    tried again. Raises ``ChunksFailed`` (after saving every other chunk, merging nothing) when
    some chunk still fails. ``task(config_dict, out, c) -> stats`` computes one chunk on a worker
    (default ``compute_chunk``; a wrapper may add instrumentation)."""
    import importlib.util

    if isinstance(cluster, str):
        parse_cluster(cluster)  # a bad spec fails before any work
    if importlib.util.find_spec("distributed") is None:
        raise ImportError("Dask distributed is not installed")
    configure_xla_cpu()
    enable_x64()
    config = load_config(config_or_path, overrides)
    out = (pathlib.Path(out) if out is not None else default_out(config)).expanduser().resolve()
    plan = make_plan(config, out)
    prepare_folder(plan)
    with folder_lock(out):  # the same lock as a local run: one run per folder, whichever path it takes
        _run_locked(plan, cluster, progress, retries, task, dashboard_address)
    return out


def _run_locked(plan, cluster, progress, retries, task, dashboard_address) -> None:
    config, out = plan.config, plan.out
    remove_stale_temporaries(out)
    say = (lambda *a: print(*a, file=sys.stderr, flush=True)) if progress else (lambda *a: None)
    verify_chunks(out, sorted(done_chunks(out)), lambda line: print(line, file=sys.stderr, flush=True))
    todo = pending_chunks(plan)
    say(f"clx: {config.name}: {plan.n_total} samples in {plan.n_chunks} chunks of {plan.chunk_size} -> {out}")
    if len(todo) < plan.n_chunks:
        say(f"clx: resuming: {plan.n_chunks - len(todo)} of {plan.n_chunks} chunks already done")
    session = dict(process_index=0, process_count=1, host=platform.node(), started=_now(), isolated=False,
                   cluster=str(cluster), compile_time_s=0.0, run_time_s=0.0, samples_computed=0, chunks_computed=0,
                   chunks_resumed=plan.n_chunks - len(todo), workers={})
    failed = {}
    if todo:
        from tqdm.auto import tqdm

        t0 = time.perf_counter()
        with connect(cluster, retries=retries, dashboard_address=dashboard_address) as client:
            say(f"clx: Dask scheduler {client.scheduler.address}, dashboard {client.dashboard_link}")
            bar = tqdm(total=sum(plan.chunk_indices(c)[1] for c in todo), unit="sample", desc=config.name,
                       disable=not progress, dynamic_ncols=True, file=sys.stderr)
            try:
                done, failed = _gather(client, plan, todo, task=task, retries=retries, bar=bar, say=say)
            finally:
                bar.close()
        for stats in done:
            if not stats.get("already_done"):
                session["run_time_s"] += stats["wall_s"]
                session["samples_computed"] += stats["n_valid"]
                session["chunks_computed"] += 1
            session["compile_time_s"] += stats.get("compile_time_s") or 0.0
            w = session["workers"].setdefault(stats.get("worker", "?"), dict(chunks=[], compile=None))
            w["chunks"].append(stats["chunk"])
            w["compile"] = w["compile"] or stats.get("compile")
            w["peak_rss_mb"] = max(w.get("peak_rss_mb", 0.0), stats.get("peak_rss_mb") or 0.0)
        wall = time.perf_counter() - t0
        session.update(wall_s=wall, failed_chunks=sorted(failed), finished=_now(),
                       samples_per_s=session["samples_computed"] / wall if wall > 0 else None,
                       peak_rss_mb=max([w["peak_rss_mb"] for w in session["workers"].values()] + [peak_rss_mb()]))
        # microseconds first, so that sessions sort in time order even within one second
        stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S-%f") + f"-{uuid.uuid4().hex[:6]}"
        atomic_write_text(out / "sessions" / f"{stamp}-cluster.json", json.dumps(session, indent=2, default=str))
    if failed:
        raise ChunksFailed(out, failed)
    say("clx: merging results...")
    merge_results(plan, session)
