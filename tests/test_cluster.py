"""Chunks scheduled by Dask (clx.experiments._cluster): a local cluster of 2 worker processes gives the
single-process table; a worker killed mid-chunk is replaced and the table is complete; an
interrupted client resumes; a chunk that always fails is reported by index after its retries.

The default tests share one 2-worker cluster (reached through its tcp:// address, as a remote
scheduler is): its first worker compiles the program, the other loads it, and both keep it for the
later tests. Small runs: 8 samples in 4 chunks of 2, t1 = 1.5 s (one chunk shape, one program)."""

import copy
import json
import os
import pathlib
import signal
import subprocess
import sys
import time

import numpy as np
import distributed  # noqa: F401 (the [cluster] extra; '.[dev]' installs it: fail, don't skip, without it)
import pandas as pd
import pytest

from clx.experiments import _cluster as cl
import clx.experiments as mc
from clx.results._store import chunk_done

mc.configure_xla_cpu()  # at collection, before any test starts jax's backend

ROOT = pathlib.Path(__file__).resolve().parents[1]
BASE = {
    "name": "cluster-test",
    "seed": 5,
    "n_samples": 8,
    "chunk_size": 2,
    "t1": 1.5,
    "system": {"name": "two_link_planar"},
    "controller": {"name": "fsfb", "gains": {"alpha": 2.0, "kp": 20.0, "kr": 20.0, "gamma": 5.0}},
    "stack": {"times": {"linspace": [0.25, 1.25, 5]}},
    "sampling": {"q0": {"uniform": [-0.5, 0.5]}, "theta": {"relative_uniform": 0.2}},
    "solver": {"rtol": 1e-6, "atol": 1e-8, "max_steps": 2000},
    "output": {"n_save": 7, "n_trajectories": 3, "plots": False},
}


def config(**changes):
    cfg = copy.deepcopy(BASE)
    cfg.update(changes)
    return cfg


def table(out):
    return pd.read_parquet(pathlib.Path(out) / "summary.parquet")


def sessions(out):
    return [json.loads(f.read_text()) for f in sorted((pathlib.Path(out) / "sessions").glob("*-cluster.json"))]


def chunk_stats(out, c):
    with np.load(pathlib.Path(out) / "chunks" / f"chunk-{c:05d}.npz") as z:
        return json.loads(str(z["stats"]))


def settled_chunks(address, out, timeout_s=120.0):
    """The finished chunks, once the tasks still running when their client stopped are done."""
    from distributed import Client

    with Client(address) as client:
        start = time.monotonic()
        while any(client.run(lambda dask_worker: len(dask_worker.state.all_running_tasks)).values()):
            assert time.monotonic() - start < timeout_s
            time.sleep(0.2)
    return {int(p.stem.split("-")[1]) for p in (pathlib.Path(out) / "chunks").glob("chunk-*.parquet")}


def assert_same_table(a, b):
    """Every column, every sample, bit for bit: the same program on the same chunk inputs."""
    assert list(a["sample"]) == list(range(len(b)))
    pd.testing.assert_frame_equal(a, b, check_exact=True)


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """A compilation cache of this module's own, for this process and the workers it starts."""
    with pytest.MonkeyPatch.context() as mp:
        directory = tmp_path_factory.mktemp("jax-cache")
        mp.setenv("CLX_CACHE_DIR", str(directory))
        yield directory
    mc.enable_compilation_cache()  # CLX_CACHE_DIR is back to conftest's "off": later tests write no cache


@pytest.fixture(scope="module")
def reference(tmp_path_factory, cache):
    out = tmp_path_factory.mktemp("cluster") / "single"
    mc.run_experiment(config(), out, progress=False)  # in this process
    return out


@pytest.fixture(scope="module")
def address(reference):
    """A local cluster of 2 worker processes; its tcp address."""
    with cl.connect("local:2", retries=2, dashboard_address=None) as client:
        client.wait_for_workers(2)
        yield client.scheduler.address


@pytest.mark.slow  # a Dask cluster of 2 processes (~80 s with its reference run): the default run stays under 10 minutes
def test_two_workers_give_the_single_process_table(reference, address, tmp_path):
    out = cl.run_cluster(config(), tmp_path / "two", cluster=address, progress=False)
    assert_same_table(table(out), table(reference))
    workers = {chunk_stats(out, c)["pid"] for c in range(4)}
    assert len(workers) == 2 and os.getpid() not in workers  # both worker processes computed chunks
    (session,) = sessions(out)
    assert session["chunks_computed"] == 4 and session["failed_chunks"] == []
    records = [w["compile"] for w in session["workers"].values()]
    # one worker compiled the program, the other loaded it (export + compilation cache)
    assert sorted(r["how"] for r in records) == ["compiled", "loaded"]
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["n_samples_total"] == 8 and manifest["chunks_computed"] == 4


@pytest.mark.slow  # a Dask cluster of 2 processes (~80 s with its reference run): the default run stays under 10 minutes
def test_a_worker_killed_mid_chunk_is_replaced_and_the_table_is_complete(reference, address, tmp_path):
    """The worker of chunk 1 computes it, but is killed (SIGKILL) after its first file is in
    place and before its second: the scheduler reschedules the chunk, which is computed again."""
    marker = tmp_path / "killed-pid"

    def killed_once(config_dict, out, c):
        if c == 1 and not marker.exists():
            marker.write_text(str(os.getpid()))
            cl.compute_chunk(config_dict, out, c)
            parquet = pathlib.Path(out) / "chunks" / "chunk-00001.parquet"
            parquet.rename(parquet.with_name(f".chunk-00001.parquet.tmp-{os.getpid()}"))
            os.kill(os.getpid(), signal.SIGKILL)
        return cl.compute_chunk(config_dict, out, c)

    out = cl.run_cluster(config(), tmp_path / "killed", cluster=address, progress=False,
                         task=killed_once)
    assert marker.exists()  # the fault really fired
    assert chunk_stats(out, 1)["pid"] != int(marker.read_text())  # chunk 1 by another process
    t = table(out)
    assert len(t) == 8 and t["sample"].is_unique
    assert_same_table(t, table(reference))
    assert not list((out / "chunks").glob(".*tmp*"))  # the killed write's leftover was cleaned


@pytest.mark.slow  # a Dask cluster of 2 processes (~80 s with its reference run): the default run stays under 10 minutes
def test_an_interrupted_client_resumes_from_the_finished_chunks(reference, address, tmp_path, monkeypatch):
    out = tmp_path / "resume"
    from tqdm.auto import tqdm

    real_update = tqdm.update

    def interrupted(self, n=1):
        raise KeyboardInterrupt("the client is interrupted after its first chunk")

    monkeypatch.setattr(tqdm, "update", interrupted)
    with pytest.raises(KeyboardInterrupt):
        cl.run_cluster(config(), out, cluster=address, progress=False)
    monkeypatch.setattr(tqdm, "update", real_update)
    assert not (out / "summary.parquet").exists()
    finished = settled_chunks(address, out)
    assert 1 <= len(finished) < 4
    mtimes = {p: p.stat().st_mtime_ns for p in (out / "chunks").glob("chunk-*")}
    cl.run_cluster(config(), out, cluster=address, progress=False)
    assert all(p.stat().st_mtime_ns == m for p, m in mtimes.items())  # finished chunks untouched
    last = sessions(out)[-1]
    assert last["chunks_resumed"] == len(finished) and last["chunks_computed"] == 4 - len(finished)
    computed = sorted(c for w in last["workers"].values() for c in w["chunks"])
    assert computed == sorted(set(range(4)) - finished)
    assert_same_table(table(out), table(reference))


@pytest.mark.slow  # a Dask cluster of 2 processes (~80 s with its reference run): the default run stays under 10 minutes
def test_a_chunk_that_always_fails_is_reported_and_the_others_complete(reference, address, tmp_path):
    attempts = tmp_path / "attempts"
    attempts.mkdir()

    def chunk_2_fails(config_dict, out, c):
        if c == 2:
            (attempts / f"{len(list(attempts.iterdir()))}").touch()
            raise RuntimeError("injected failure of chunk 2")
        return cl.compute_chunk(config_dict, out, c)

    out = tmp_path / "fails"
    with pytest.raises(cl.ChunksFailed, match=r"\[2\]") as err:
        cl.run_cluster(config(), out, cluster=address, progress=False, retries=1, task=chunk_2_fails)
    assert list(err.value.failed) == [2] and "injected failure" in err.value.failed[2]
    assert len(list(attempts.iterdir())) == 2  # tried once, retried once
    assert [chunk_done(out, c) for c in range(4)] == [True, True, False, True]
    assert not (out / "summary.parquet").exists()  # nothing merged from an incomplete set
    assert sessions(out)[-1]["failed_chunks"] == [2]
    cl.run_cluster(config(), out, cluster=address, progress=False)  # the fault is gone: resume
    assert sessions(out)[-1]["chunks_computed"] == 1
    assert_same_table(table(out), table(reference))


@pytest.mark.parametrize("spec", ["local", "local:0", "local:two", "host:8786", "tcp://", "file:"])
def test_a_bad_cluster_spec_is_refused_before_any_work(spec, tmp_path):
    from click.testing import CliRunner

    from clx.cli._main import main

    with pytest.raises(cl.ClusterSpecError, match="allowed: local:N"):
        cl.run_cluster(config(), tmp_path / "x", cluster=spec)
    result = CliRunner().invoke(main, ["run", str(ROOT / "configs" / "default.yaml"), "--out", str(tmp_path / "y"),
                                       "--cluster", spec])
    assert result.exit_code == 2 and "allowed: local:N" in result.output
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()


def test_cluster_specs_are_parsed():
    assert cl.parse_cluster("local:3") == ("local", 3)
    assert cl.parse_cluster("tcp://10.0.0.1:8786") == ("address", "tcp://10.0.0.1:8786")
    assert cl.parse_cluster("file:/shared/scheduler.json") == ("file", "/shared/scheduler.json")


@pytest.mark.slow
@pytest.mark.timed  # compares the compile with the load: run alone (.ci/run)
def test_the_cli_on_a_fresh_cache_compiles_once_and_the_other_worker_loads(tmp_path):
    """`clx run --cluster local:2` in a fresh process with an empty cache: one worker compiles,
    the other waits and loads the program; the table equals a single-process `clx run`."""
    env = dict(os.environ, CLX_CACHE_DIR=str(tmp_path / "cache"))
    env.pop("XLA_FLAGS", None)
    sets = [a for o in ("n_samples=8", "chunk_size=4", "t1=1.5", "output.n_save=7", "output.plots=false")
            for a in ("--set", o)]
    cfg = str(ROOT / "configs" / "default.yaml")
    dask_run = subprocess.run([sys.executable, "-m", "clx.cli", "run", cfg, "--out", str(tmp_path / "dask"), *sets,
                               "--cluster", "local:2", "--no-progress"], env=env, capture_output=True, text=True,
                              timeout=900, cwd=ROOT)
    assert dask_run.returncode == 0, dask_run.stderr[-4000:]
    single = subprocess.run([sys.executable, "-m", "clx.cli", "run", cfg, "--out", str(tmp_path / "single"), *sets,
                             "--no-progress"], env=dict(env, CLX_CACHE_DIR="off"), capture_output=True, text=True,
                            timeout=900, cwd=ROOT)
    assert single.returncode == 0, single.stderr[-4000:]
    (session,) = sessions(tmp_path / "dask")
    records = sorted((w["compile"] for w in session["workers"].values()), key=lambda r: r["how"])
    assert [(r["how"], r["cache_hit"]) for r in records] == [("compiled", False), ("loaded", True)]
    compiled, loaded = records
    assert loaded["program_s"] < compiled["program_s"]
    print(f"\ncompile {compiled['program_s']:.1f} s, load on the second worker {loaded['program_s']:.1f} s")
    a, b = table(tmp_path / "single"), table(tmp_path / "dask")
    pd.testing.assert_frame_equal(a, b, check_exact=False, rtol=1e-12, atol=0)
