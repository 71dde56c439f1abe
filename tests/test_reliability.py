"""Reliability (issue 10): resume refuses changed user files and other configs (naming what
differs), corrupt chunks are recomputed, a worker dies with its run, one run per folder, bad inputs
refused before any work, clear messages; and the fast inertia bounds against the direct route.

One small experiment (4 samples, chunks of 2, t1 = 1 s) is compiled once per module and reused."""

import copy
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import time
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest
import yaml
from click.testing import CliRunner

import clx
import clx.experiments as ex
from clx.cli._main import main as cli_main, print_summary
from clx._errors import ConfigWarning, FolderBusy, FolderError
from clx.experiments._guard import folder_lock
from clx.experiments._jax_setup import configure_xla_cpu
from clx.experiments._loading import read_yaml
from clx.experiments._runner import _restart_rate
from clx.experiments._sampling import make_plan
from clx.results._store import chunk_path, pending_chunks, prepare_folder

configure_xla_cpu()

ROOT = pathlib.Path(__file__).resolve().parents[1]
BASE = {
    "name": "rel-test",
    "seed": 1,
    "n_samples": 4,
    "chunk_size": 2,
    "t1": 1.0,
    "system": {"name": "two_link_planar"},
    "controller": {"name": "fsfb"},
    "stack": {"times": [0.2, 0.4, 0.6, 0.8]},
    "sampling": {"q0": {"uniform": [-0.3, 0.3]}, "theta": {"relative_uniform": 0.1}},
    "solver": {"max_steps": 4000},
    "output": {"n_save": 5, "n_trajectories": 2, "plots": False},
}


def config(**changes):
    cfg = copy.deepcopy(BASE)
    cfg.update(changes)
    return cfg


def write_yaml(path, cfg):
    path.write_text(yaml.safe_dump(cfg))
    return path


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished run (in process: the compiled batch is reused by the reruns below)."""
    out = tmp_path_factory.mktemp("rel") / "run"
    ex.run_experiment(config(), out, progress=False)
    return out


# ---- 2. resume refuses changed user files -------------------------------------------------------

def test_resume_refuses_a_changed_user_file_naming_it(tmp_path):
    shutil.copy(ROOT / "examples" / "my_arm.py", tmp_path / "my_arm.py")
    raw = yaml.safe_load((ROOT / "examples" / "my_arm.yaml").read_text())
    raw.update(n_samples=2, chunk_size=2)
    cfg_path = write_yaml(tmp_path / "my_arm.yaml", raw)
    out = tmp_path / "out"
    prepare_folder(make_plan(ex.load_config(cfg_path), out))
    prepare_folder(make_plan(ex.load_config(cfg_path), out))  # unchanged: accepted
    src = (tmp_path / "my_arm.py").read_text()
    (tmp_path / "my_arm.py").write_text(src + "\n# edited: another plant\n")
    with pytest.raises(FolderError) as err:
        prepare_folder(make_plan(ex.load_config(cfg_path), out))
    assert err.value.problems[0][0] == "system.module"
    assert str(tmp_path / "my_arm.py") in str(err.value) and "changed" in str(err.value)


def test_user_files_cover_any_section_with_a_module_key(tmp_path):
    f = tmp_path / "law.py"
    f.write_text("x = 1\n")
    from clx.experiments._schema import user_file_digests

    got = user_file_digests({"system": {"name": "a"}, "controller": {"module": str(f), "gains": {}}})
    import hashlib

    assert got == {"controller.module": {"path": str(f), "sha256": hashlib.sha256(b"x = 1\n").hexdigest()}}


# ---- 3. corrupt chunks are recomputed -------------------------------------------------------------

def test_corrupt_chunks_are_recomputed_with_a_warning(finished, tmp_path, capsys):
    out = tmp_path / "run"
    shutil.copytree(finished, out)
    want = pd.read_parquet(finished / "summary.parquet")
    parquet = chunk_path(out, 0, "parquet")
    parquet.write_bytes(parquet.read_bytes()[: parquet.stat().st_size // 2])  # truncated
    chunk_path(out, 1, "npz").write_bytes(b"")  # zero bytes
    (out / "manifest.json").unlink()
    capsys.readouterr()
    ex.run_experiment(config(), out, progress=False)
    err = capsys.readouterr().err
    assert "chunk 0 (chunk-00000.parquet) is corrupt" in err and "chunk 1 (chunk-00001.parquet) is corrupt" in err
    got = pd.read_parquet(out / "summary.parquet")
    pd.testing.assert_frame_equal(got, want)  # recomputed bit-identically
    assert (out / "manifest.json").exists()


def test_a_chunk_without_its_index_is_not_finished(finished, tmp_path):
    out = tmp_path / "run"
    shutil.copytree(finished, out)
    chunk_path(out, 1, "json").unlink()  # killed between the parquet and the index
    plan = make_plan(ex.load_config(config()), out)
    assert list(pending_chunks(plan)) == [1]


# ---- 4. the worker dies with its run; one run per folder -----------------------------------------

def _children(pid):
    try:
        return [int(c) for c in pathlib.Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def _alive(pid):
    try:
        state = pathlib.Path(f"/proc/{pid}/stat").read_text().split()[2]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("sig, when", [pytest.param(signal.SIGTERM, "computing", marks=[pytest.mark.slow, pytest.mark.timed]),
                                       (signal.SIGKILL, "computing"), (signal.SIGKILL, "start-up")])  # slow: time
def test_the_worker_dies_with_clx_run(tmp_path, sig, when):
    """Killed while the worker computes, or at once, while the worker starts up: it asks for
    PR_SET_PDEATHSIG from its first import of clx (``clx._parent``), so it does not live on for the
    seconds of importing jax."""
    cfg = write_yaml(tmp_path / "c.yaml", config(n_samples=64, chunk_size=8, t1=5.0))
    proc = subprocess.Popen([sys.executable, "-m", "clx.cli", "run", str(cfg), "--out", str(tmp_path / "out"),
                             "--no-progress"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline, workers = time.monotonic() + 240, []
        while time.monotonic() < deadline and not workers:
            time.sleep(0.5)
            assert proc.poll() is None, proc.stderr.read().decode()
            workers = [c for c in _children(proc.pid) if "resource_tracker" not in
                       pathlib.Path(f"/proc/{c}/cmdline").read_text(errors="ignore")]
        assert workers, "no worker process started"
        if when == "computing":
            time.sleep(3.0)  # the worker is importing jax / compiling
        os.kill(proc.pid, sig)
        proc.wait(30)
        deadline = time.monotonic() + 15  # at start-up too: it dies before importing jax, not after
        while time.monotonic() < deadline and any(_alive(w) for w in workers):
            time.sleep(0.2)
        assert not any(_alive(w) for w in workers), "the worker outlived clx run"
        assert when == "computing" or not list((tmp_path / "out" / "chunks").glob("chunk-*.json"))
    finally:
        if proc.poll() is None:
            proc.kill()
        for w in _children(proc.pid):
            os.kill(w, signal.SIGKILL)


def test_a_second_run_on_a_busy_folder_is_refused_naming_the_holder(tmp_path):
    cfg = write_yaml(tmp_path / "c.yaml", config())
    out = tmp_path / "out"
    out.mkdir()
    with folder_lock(out):
        r = subprocess.run([sys.executable, "-m", "clx.cli", "run", str(cfg), "--out", str(out), "--no-progress"],
                           capture_output=True, text=True, timeout=300)
        with pytest.raises(FolderBusy):  # and in process
            with folder_lock(out):
                pass
    assert r.returncode == 2, r.stderr
    assert "in use by another clx run" in r.stderr and f"pid {os.getpid()}" in r.stderr
    assert "Traceback" not in r.stderr
    with folder_lock(out):  # released
        pass


def test_processes_of_one_run_share_the_folder_but_not_an_index(tmp_path):
    with folder_lock(tmp_path, 0, 2):
        with folder_lock(tmp_path, 1, 2):
            pass
        with pytest.raises(FolderBusy):
            with folder_lock(tmp_path, 0, 2):
                pass
        with pytest.raises(FolderBusy):
            with folder_lock(tmp_path):
                pass


# ---- 5. non-finite values and impossible counts are refused; planning is lazy -------------------

@pytest.mark.parametrize("text, path", [
    ("t1: .inf", "t1"),
    ("solver: {rtol: .inf}", "solver.rtol"),
    ("output: {hist_range: [-.inf, .inf], plots: false}", "output.hist_range"),
    ("solver: {atol: .nan}", "solver.atol"),
    ("system: {name: two_link_planar, theta: [.inf, 0.2, 0.2, 5.3, 1.1]}", "system.theta"),
])
def test_non_finite_values_are_refused(tmp_path, text, path):
    raw = config()
    raw.update(yaml.safe_load(text))
    f = tmp_path / "c.yaml"
    f.write_text(yaml.safe_dump(raw))
    with pytest.raises(ex.ConfigError) as err:
        ex.load_config(f)
    assert any(p.startswith(path) and "finite" in m for p, m in err.value.problems), err.value.problems


def test_a_trillion_samples_is_refused_at_once_with_the_limit():
    t0 = time.perf_counter()
    with pytest.raises(ex.ConfigError) as err:
        ex.load_config(config(n_samples=10**12, chunk_size=128))
    assert time.perf_counter() - t0 < 5
    assert err.value.problems[0][0] == "n_samples" and "at most 1000000" in str(err.value)


def test_more_samples_than_the_disk_holds_are_refused_before_any_work(tmp_path):
    cfg = config(n_samples=10**13, chunk_size=10**8)
    with pytest.raises(FolderError) as err:
        ex.run_experiment(cfg, tmp_path / "out", progress=False)
    assert err.value.problems[0][0] == "n_samples" and "GB free" in str(err.value)


def test_pending_chunks_lists_the_folder_once(tmp_path, monkeypatch, finished):
    plan = make_plan(ex.load_config(config(n_samples=100_000, chunk_size=1)), tmp_path / "out")
    calls = []
    real = pathlib.Path.exists
    monkeypatch.setattr(pathlib.Path, "exists", lambda self: calls.append(1) or real(self))
    todo = pending_chunks(plan)
    assert len(todo) == 100_000 and len(calls) < 10
    assert todo.n_samples(plan.chunk_size, plan.n_total) == 100_000
    done = make_plan(ex.load_config(config()), finished)
    assert list(pending_chunks(done)) == [] and list(pending_chunks(done, 0, 2)) == []


def test_pending_chunks_skips_the_done_ones_in_order():
    from clx.results._store import PendingChunks

    p = PendingChunks(10, 1, 3, {4, 9, 2})
    assert list(p) == [1, 7] and len(p) == 2 and p[1] == 7 and p[-1] == 7
    assert PendingChunks(10, 0, 1, set()).n_samples(3, 28) == 28  # the last chunk holds 1 sample


# ---- 6. non-positive-definite plants are refused over the sampled range -------------------------

@pytest.mark.parametrize("changes, path", [
    ({"system": {"name": "two_link_planar", "theta": [-3.0, 0.196, 0.242, 5.3, 1.1]}}, "system"),
    ({"sampling": {"theta": [3.473, -0.196, 0.242, 5.3, 1.1]}}, "sampling.theta"),
    ({"sampling": {"theta": {"relative_normal": 2.0}}}, "sampling.theta"),
    ({"sampling": {"theta": {"uniform": [[0.1, 0.196, 0.242, 5.3, 1.1], [3.5, 0.196, 0.242, 5.3, 1.1]]}}},
     "sampling.theta"),
])
def test_plants_that_are_not_positive_definite_are_refused(changes, path):
    with pytest.raises(ex.ConfigError) as err:
        ex.load_config(config(**changes))
    assert err.value.problems[0][0].startswith(path), err.value.problems
    assert "positive definite" in str(err.value)


def test_the_corner_rule_matches_random_draws_of_the_range():
    """Independent route: draw 2000 plants in the box and take the smallest eigenvalue of M over
    q2 on a grid (numpy); the box passes iff its worst corner is PD, and no draw is below it."""
    from clx.experiments._plants import box_vertices

    low = np.array([0.5, 0.15, 0.2, 5.3, 1.1])
    high = np.array([3.5, 0.25, 0.3, 5.3, 1.1])
    q2 = np.linspace(-np.pi, np.pi, 513)

    def m1_numpy(th):
        c = np.cos(q2)
        M = np.stack([np.stack([th[0] + 2 * th[2] * c, th[1] + th[2] * c], -1),
                      np.stack([th[1] + th[2] * c, th[1] + 0 * c], -1)], -2)
        return np.linalg.eigvalsh(M)[:, 0].min()

    corners = min(m1_numpy(v) for v in box_vertices(low, high))
    draws = np.random.default_rng(0).uniform(low, high, (2000, 5))
    assert min(m1_numpy(t) for t in draws) >= corners - 1e-12
    assert corners < 0  # this box holds non-PD plants: refused
    with pytest.raises(ex.ConfigError):
        ex.load_config(config(sampling={"theta": {"uniform": [low.tolist(), high.tolist()]}}))


# ---- 7. stack instants after t1 -----------------------------------------------------------------

def test_instants_after_t1_and_a_rank_deficient_stack_warn():
    with pytest.warns(ConfigWarning) as rec:
        ex.load_config(config(t1=2.0, stack={"times": [0.5, 1.0, 3.0]}))
    text = " ".join(str(w.message) for w in rec)
    assert "after t1 = 2.0" in text and "rank-deficient" in text
    with warnings.catch_warnings():
        warnings.simplefilter("error", ConfigWarning)
        ex.load_config(config())  # 4 instants x 2 rows >= 5 parameters, all before t1


# ---- 8. impossible --out, names outside the runs folder -----------------------------------------

def test_an_impossible_out_is_a_clear_error(tmp_path):
    (tmp_path / "file").write_text("")
    bad = tmp_path / "file" / "out"
    with pytest.raises(FolderError) as err:
        ex.run_experiment(config(), bad, progress=False)
    assert err.value.problems[0][0] == "--out" and "cannot create" in str(err.value)
    cfg = write_yaml(tmp_path / "c.yaml", config())
    r = CliRunner().invoke(cli_main, ["run", str(cfg), "--out", str(bad), "--no-progress"])
    assert r.exit_code == 2 and "cannot create" in r.output and "Traceback" not in r.output


@pytest.mark.parametrize("name", ["/abs/path", "../../x", "a/b", ".hidden"])
def test_names_that_leave_the_runs_folder_are_refused(name):
    with pytest.raises(ex.ConfigError) as err:
        ex.load_config(config(name=name))
    assert err.value.problems[0][0] == "name"


# ---- 9. messages ----------------------------------------------------------------------------------

def test_schema_and_semantic_problems_are_reported_together():
    with pytest.raises(ex.ConfigError) as err:
        ex.load_config(config(n_samples="many", controller={"name": "nope"}))
    paths = [p for p, _ in err.value.problems]
    assert "n_samples" in paths and "controller.name" in paths


def test_1e12_is_read_as_a_number():
    assert read_yaml("a: 1e12\nb: -2E-3\nc: 1_0e1") == {"a": 1e12, "b": -2e-3, "c": 100.0}
    with pytest.raises(ex.ConfigError) as err:
        ex.load_config(config(), overrides=["n_samples=1e12"])
    assert "string" not in str(err.value) and "chunks" in str(err.value)


def test_linspace_to_inf_is_refused_without_a_numpy_warning():
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        with pytest.raises(ex.ConfigError) as err:
            ex.load_config(config(stack={"times": {"linspace": [0.5, float("inf"), 20]}}))
    assert "finite" in str(err.value)


def test_a_path_is_said_once():
    with pytest.raises(ex.ConfigError) as err:
        ex.load_config(config(stack={"times": [0.5, float("inf")]}))
    assert "stack.times: stack.times" not in str(err.value) and "finite" in str(err.value)


def test_a_folder_of_another_config_names_the_keys_that_differ(finished):
    with pytest.raises(FolderError) as err:
        prepare_folder(make_plan(ex.load_config(config(seed=2, t1=1.5)), finished))
    paths = [p for p, _ in err.value.problems]
    assert "seed" in paths and "t1" in paths and "invalid config" not in str(err.value)


def test_the_rate_starts_after_the_compile():
    from tqdm import tqdm

    bar = tqdm(total=10, disable=False, file=open(os.devnull, "w"))
    time.sleep(0.5)  # the compile
    _restart_rate(bar)
    bar.update(5)
    assert bar.format_dict["elapsed"] < 0.4
    bar.close()


def test_resuming_is_said_without_progress_and_above_the_bar(finished, capsys):
    capsys.readouterr()
    ex.run_experiment(config(), finished, progress=False)
    assert "resuming: 2 of 2 chunks already done" in capsys.readouterr().err


def test_the_status_table_holds_counts_only(finished, capsys):
    capsys.readouterr()
    print_summary(finished)
    out = capsys.readouterr().out
    lines = out.splitlines()
    start = next(i for i, line in enumerate(lines) if line.split()[:1] == ["status"])
    table = lines[start : lines.index("", start)]
    assert table[0].split()[:2] == ["status", "samples"] and len(table) > 2
    assert all(line.split()[1].isdigit() for line in table[2:]), table
    assert not any(line.split()[0] == "success" for line in table[2:]), table
    assert "success" in out


def test_report_on_a_half_merged_folder_says_it_is_incomplete(finished, tmp_path):
    half = tmp_path / "half"
    shutil.copytree(finished, half)
    (half / "manifest.json").unlink()
    with pytest.raises(Exception, match="incomplete"):
        ex.report([half], tmp_path / "r.md")
    (half / "summary.parquet").unlink()
    with pytest.raises(Exception, match="incomplete"):
        ex.report([half], tmp_path / "r.md")


# ---- inertia bounds through the basis of M ---------------------------------------------------------

def _direct_bounds(system, thetas, qs):
    """The former route: eigvalsh of M(q; theta) at every configuration, per theta (jax)."""
    def extremes(theta):
        s = eqx.tree_at(lambda x: x.theta, system, theta)
        eig = jax.vmap(lambda q: jnp.linalg.eigvalsh(s.M(q)))(qs)
        return eig[:, 0].min(), eig[:, -1].max()

    m1, m2 = jax.jit(jax.vmap(extremes))(jnp.asarray(thetas))
    return np.asarray(m1), np.asarray(m2)


@pytest.mark.parametrize("make", [clx.systems.TwoLinkPlanar, clx.systems.TwoLinkVertical])
def test_inertia_bounds_equal_the_direct_route(make):
    from clx.systems._system import _joint_samples

    system = make()
    rng = np.random.default_rng(0)
    thetas = np.asarray(system.theta) * (1 + 0.3 * rng.uniform(-1, 1, (16, system.p)))
    qs = jnp.asarray(_joint_samples(system, 66049, 0))
    ref1, ref2 = _direct_bounds(system, thetas, qs)
    m1, m2 = clx.systems.inertia_bounds(system, thetas=thetas)
    np.testing.assert_allclose(m1, ref1, rtol=1e-12, atol=0)
    np.testing.assert_allclose(m2, ref2, rtol=1e-12, atol=0)
    single = clx.systems.inertia_bounds(system)
    r1, r2 = _direct_bounds(system, np.asarray(system.theta)[None], qs)
    np.testing.assert_allclose(single, (r1[0], r2[0]), rtol=1e-12)
    ctrl = clx.controllers.FSFB()
    assert clx.theorem_constant(system, ctrl) == pytest.approx(float(ctrl.kappa(single[0], single[1], system.n,
                                                                                 system.p)), rel=1e-12)


def test_inertia_bounds_at_n3_equal_the_direct_route():
    from clx.systems._system import _joint_samples

    system = clx.systems.ThreeLinkPlanar()
    thetas = np.asarray(system.theta) * (1 + 0.2 * np.random.default_rng(1).uniform(-1, 1, (3, system.p)))
    qs = jnp.asarray(_joint_samples(system, 2000, 0))
    ref1, ref2 = _direct_bounds(system, thetas, qs)
    m1, m2 = clx.systems.inertia_bounds(system, num=2000, thetas=thetas)
    np.testing.assert_allclose(m1, ref1, rtol=1e-12)
    np.testing.assert_allclose(m2, ref2, rtol=1e-12)


def test_status_lines_do_not_print_onto_the_bar(finished, tmp_path, capsys):
    out = tmp_path / "run"
    shutil.copytree(finished, out)
    chunk_path(out, 1, "json").unlink()
    capsys.readouterr()
    ex.run_experiment(config(), out, progress=True)
    err = capsys.readouterr().err
    said = [line for line in err.split("\n") if "clx:" in line]
    assert said and all("|" not in line.split("\r")[-1].split("clx:")[0] for line in said), said
    assert all(line.split("\r")[-1].startswith("clx:") for line in said), said


def test_a_complete_merged_folder_reruns_without_computing_or_merging(finished, tmp_path, monkeypatch, capsys):
    import clx.experiments._runner as runner

    again = tmp_path / "again"
    shutil.copytree(finished, again)
    merges = []
    monkeypatch.setattr(runner, "merge_results", lambda plan, session=None: merges.append(plan.out))
    capsys.readouterr()
    ex.run_experiment(config(), again, progress=False)
    assert merges == [] and "nothing to compute: all 2 chunks are done and merged" in capsys.readouterr().err
    # a chunk written after the merge (another process's, a recomputed one) is merged again
    index = next((again / "chunks").glob("chunk-*.json"))
    later = (again / "manifest.json").stat().st_mtime_ns + 10**9
    os.utime(index, ns=(later, later))
    ex.run_experiment(config(), again, progress=False)
    assert merges == [again]
