"""Several processes (hosts) on one experiment, coordinated by ``jax.distributed``.

Every process runs the same command with its own ``--process-id``::

    python -m clx._distributed CONFIG OUT --coordinator 10.0.0.1:12345 --num-processes 4 --process-id K

``jax.distributed.initialize`` connects the processes through the coordinator (process 0 hosts
it), which gives each one its index and the process count. Process ``k`` then runs the chunks
``c % count == k`` of the experiment (``clx.experiments.run(..., process_index=k,
process_count=count)``) into the shared results folder ``OUT`` (a network or shared file system
across hosts), each chunk on all of its own local devices (``clx.experiments.shard_batch``). The runs are
independent, so processes never exchange arrays: the coordinator's only other job is a barrier
after the last chunk, after which process 0 merges the chunk files into the summary. The merged
results equal a single-process run of the same config (the chunks, their inputs and their
compiled program are the same).

Why ``jax.distributed`` and not another engine (Ray, Dask, MPI): it ships with jax, needs no
daemon or extra dependency, its coordinator gives process ids and a barrier, and the same
processes could share arrays across hosts later (multi-host sharding) without a new launcher.
Resumption needs nothing from it: a chunk is done when its files exist, so a failed process is
restarted with the same command and skips the chunks already written.
"""

from __future__ import annotations

import pathlib

import jax

from .._sharding import shard_batch
from .jax_setup import prepare_jax
from .loading import load_config
from .measure import batch_function
from .merge import merge_results
from .runner import run_experiment
from .sampling import make_plan
from .store import chunk_path, prepare_folder

__all__ = ["initialize", "run_distributed"]


def initialize(coordinator_address: str, num_processes: int, process_id: int, *, timeout_s: int = 300) -> None:
    """``jax.distributed.initialize`` for a CPU or GPU cluster; call before any jax computation.
    A one-process "cluster" is accepted and skips the coordinator."""
    if num_processes < 1 or not 0 <= process_id < num_processes:
        raise ValueError(f"need 0 <= process_id < num_processes, got {process_id}, {num_processes}")
    if num_processes == 1:
        return
    jax.distributed.initialize(
        coordinator_address=coordinator_address, num_processes=num_processes, process_id=process_id,
        initialization_timeout=timeout_s,
    )


def _barrier(name: str, timeout_s: int) -> bool:
    """Wait until every process reaches ``name`` (the coordinator's barrier); False if unavailable."""
    try:
        from jax._src import distributed

        client = distributed.global_state.client
    except Exception:  # noqa: BLE001 (private API moved)
        return False
    if client is None:
        return False
    client.wait_at_barrier(name, timeout_in_ms=int(timeout_s * 1000))
    return True


def run_distributed(
    config_or_path,
    out,
    *,
    coordinator_address: str,
    num_processes: int,
    process_id: int,
    overrides=(),
    progress: bool = True,
    shard: bool = True,
    merge_timeout_s: int = 24 * 3600,
) -> pathlib.Path:
    """Initialize ``jax.distributed``, run this process's share of the chunks into ``out``, wait
    for the others, and (process 0) merge. Returns the results folder.

    ``shard``: spread each chunk over this process's local devices (when it has several)."""
    prepare_jax()  # before initialize: the XLA flag must precede the backend
    initialize(coordinator_address, num_processes, process_id)
    index, count = (jax.process_index(), jax.process_count()) if num_processes > 1 else (0, 1)
    out = pathlib.Path(out)
    config = load_config(config_or_path, overrides)
    executor = None
    if shard and jax.local_device_count() > 1:
        executor = shard_batch(batch_function(make_plan(config, out)))
    if index == 0:
        prepare_folder(make_plan(config, out))
    if count > 1:
        _barrier("clx-folder-ready", 600)  # process 0 created the folder and plan.json
    run_experiment(config, out, progress=progress, process_index=index, process_count=count, executor=executor)
    if count > 1 and _barrier("clx-chunks-done", merge_timeout_s) and index == 0:
        plan = make_plan(config, out)
        if not (out / "manifest.json").exists() or any(
            chunk_path(out, c, "parquet").stat().st_mtime > (out / "manifest.json").stat().st_mtime
            for c in range(plan.n_chunks)
        ):
            merge_results(plan)
    return out
