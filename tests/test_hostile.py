"""Hostile inputs and faults (issue 31): configs, results folders and user files written to break
clx, a full disk, a locked folder. The rule for every refusal: a non-zero exit with a short message
naming the problem (no traceback), no file outside the folder touched, nothing in it lost.

Each case is a small generated file or folder; one tiny experiment (2 samples, t1 = 0.5 s) is
computed once per module, in process, and copied for the folder cases."""

import errno
import hashlib
import json
import os
import pathlib
import shutil
import time

import numpy as np
import pandas as pd
import pytest
import yaml
from click.testing import CliRunner

import clx
import clx.experiments as ex
from clx._errors import FolderError
from clx.cli._main import main
from clx.experiments import _cluster, _registry
from clx.experiments._guard import folder_lock
from clx.experiments._recorded import check_resumable
from clx.experiments._sampling import make_plan
from clx.experiments._schema import ExperimentConfig
from clx.results import _files, _store

BASE = {
    "name": "hostile",
    "seed": 3,
    "n_samples": 2,
    "chunk_size": 1,
    "t1": 0.5,
    "system": {"name": "two_link_planar"},
    "controller": {"name": "fsfb"},
    "stack": {"times": [0.1, 0.2, 0.3]},
    "sampling": {"q0": {"uniform": [-0.2, 0.2]}},
    "solver": {"method": "tsit5", "max_steps": 2000},
    "output": {"n_save": 3, "n_trajectories": 1, "plots": False},
}
EVIL = "import pathlib\npathlib.Path({marker!r}).write_text('ran')\nfrom clx.controllers import FSFB\n"


def cli(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def assert_refused(r, *words, code=None):
    """A refusal: a non-zero exit by ``sys.exit`` (no exception escaped), no traceback, a short
    message holding ``words``."""
    assert r.exit_code != 0 and (code is None or r.exit_code == code), (r.exit_code, r.output)
    assert isinstance(r.exception, SystemExit), repr(r.exception)
    assert "Traceback" not in r.output, r.output
    assert len(r.output.strip().splitlines()) <= 3, r.output
    for w in words:
        assert w in r.output, (w, r.output)


def snapshot(root: pathlib.Path, skip: pathlib.Path | None = None) -> dict:
    """Every file under ``root`` (but ``skip``), by relative path: its sha256 (links: their target)."""
    out = {}
    for p in sorted(root.rglob("*")):
        if skip is not None and (p == skip or skip in p.parents):
            continue
        if p.is_symlink():
            out[str(p.relative_to(root))] = "-> " + os.readlink(p)
        elif p.is_file():
            out[str(p.relative_to(root))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def write_config(path, **changes):
    path.write_text(yaml.safe_dump({**BASE, **changes}))
    return path


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    out = tmp_path_factory.mktemp("hostile") / "run"
    ex.run_experiment(BASE, out, progress=False)
    return out


@pytest.fixture
def folder(finished, tmp_path):
    """A copy of the finished folder inside ``tmp_path`` (the rest of ``tmp_path`` is "outside")."""
    out = tmp_path / "run"
    shutil.copytree(finished, out)
    return out


def _tamper_config(folder: pathlib.Path, section: dict, *, matching_plan: bool) -> None:
    """Make the folder's config name a user file, as an attacker would; ``matching_plan``: also
    forge plan.json's fingerprint and user-file sha256s, so that only the path rule is left."""
    raw = yaml.safe_load((folder / "config.yaml").read_text())
    raw["controller"] = {**raw["controller"], **section}
    (folder / "config.yaml").write_text(yaml.safe_dump(raw))
    if matching_plan:
        plan = json.loads((folder / "plan.json").read_text())
        forged = ExperimentConfig.model_validate(raw)
        plan.update(fingerprint=forged.fingerprint(import_user_code=False), user_files=forged.user_files())
        (folder / "plan.json").write_text(json.dumps(plan))


# ---- 1. a folder is data: opening one runs no code ------------------------------------------------

@pytest.mark.parametrize("module", ["evil.py", "inside"])
def test_load_report_and_resume_of_a_folder_never_run_its_code(folder, tmp_path, module):
    marker = tmp_path / "ran.txt"
    (folder / "evil.py").write_text(EVIL.format(marker=str(marker)))
    path = "evil.py" if module == "evil.py" else str(folder / "evil.py")
    _tamper_config(folder, {"module": path, "name": "FSFB"}, matching_plan=True)
    before = snapshot(tmp_path, skip=folder)

    results = ex.load(folder)
    assert results.config.controller.module == path and len(results.table) == 2
    r = cli("report", folder, "--out", folder / "report.md")
    assert r.exit_code == 0, r.output
    r = cli("resume", folder, "--no-progress", "--in-process")
    assert_refused(r, "controller.module", "--allow-module", code=2)
    assert ("relative path" if module == "evil.py" else "inside the results folder") in r.output
    assert not marker.exists(), "opening the folder ran its code"
    assert snapshot(tmp_path, skip=folder) == before


def test_resume_checks_the_fingerprint_before_importing_anything(folder, tmp_path):
    marker = tmp_path / "ran.txt"
    evil = tmp_path / "evil.py"  # outside the folder, where a resume could import it
    evil.write_text(EVIL.format(marker=str(marker)))
    _tamper_config(folder, {"module": str(evil), "name": "FSFB"}, matching_plan=False)
    r = cli("resume", folder, "--no-progress", "--in-process")
    assert_refused(r, "is not the config its chunks were computed with", code=2)
    assert not marker.exists()


def test_resume_imports_a_file_outside_the_original_folder_only_when_named(folder, tmp_path):
    marker = tmp_path / "ran.txt"
    evil = tmp_path / "elsewhere" / "evil.py"
    evil.parent.mkdir()
    evil.write_text(EVIL.format(marker=str(marker)))
    _tamper_config(folder, {"module": str(evil), "name": "FSFB"}, matching_plan=True)
    r = cli("resume", folder, "--no-progress", "--in-process")
    assert_refused(r, "outside the folder of the original config", code=2)
    assert not marker.exists()
    r = cli("resume", folder, "--no-progress", "--in-process", "--allow-module", evil)  # named: it runs
    assert r.exit_code == 0, r.output
    assert marker.exists()


def test_a_user_law_inside_its_config_folder_resumes_without_a_flag(tmp_path):
    law = tmp_path / "cfg" / "law.py"
    law.parent.mkdir()
    law.write_text("from clx.controllers import FSFB as MyLaw\n")
    cfg = write_config(tmp_path / "cfg" / "c.yaml", controller={"module": "law.py", "name": "MyLaw"})
    out = tmp_path / "out"
    _store.prepare_folder(make_plan(ex.load_config(cfg), out))  # what a run records, without computing
    assert json.loads((out / "plan.json").read_text())["config_dir"] == str(law.parent.resolve())
    check_resumable(out)
    law.write_text("from clx.controllers import FSFB as MyLaw\n# edited\n")
    with pytest.raises(FolderError, match="changed since"):
        check_resumable(out)


# ---- 2. no writes through links ---------------------------------------------------------------------

@pytest.mark.parametrize("kind", ["symlink", "dangling", "hardlink"])
def test_the_lock_file_is_never_written_through_a_link(folder, tmp_path, kind):
    precious = tmp_path / "precious.txt"
    if kind != "dangling":
        precious.write_text("the user's data\n")
    (folder / ".clx-lock").unlink(missing_ok=True)
    if kind == "hardlink":
        os.link(precious, folder / ".clx-lock")
    else:
        (folder / ".clx-lock").symlink_to(precious)
    before = snapshot(tmp_path, skip=folder)
    r = cli("resume", folder, "--no-progress", "--in-process")
    assert_refused(r, "lock file", code=2)
    assert snapshot(tmp_path, skip=folder) == before
    assert kind != "dangling" or not precious.exists()


def test_a_linked_chunks_folder_is_refused_and_its_target_kept(folder, tmp_path):
    elsewhere = tmp_path / "elsewhere"
    shutil.move(folder / "chunks", elsewhere)
    (elsewhere / "chunk-00000.json").write_text("the user's own file")  # not a chunk index of this run
    (folder / "chunks").symlink_to(elsewhere)
    before = snapshot(tmp_path, skip=folder)
    r = cli("resume", folder, "--no-progress", "--in-process")
    assert_refused(r, "chunks is a symbolic link", code=2)
    assert snapshot(tmp_path, skip=folder) == before


def test_a_link_planted_at_a_temporary_name_is_not_followed(folder, tmp_path):
    precious = tmp_path / "precious.txt"
    precious.write_text("the user's data\n")
    want = pd.read_parquet(folder / "summary.parquet")
    for name in ("summary.parquet", "config.yaml", "manifest.json"):
        (folder / f".{name}{_files.TMP_MARK}{os.getpid()}").symlink_to(precious)
    (folder / "manifest.json").unlink()  # so that the resume merges again
    r = cli("resume", folder, "--no-progress", "--in-process")
    assert r.exit_code == 0, r.output
    assert precious.read_text() == "the user's data\n"
    pd.testing.assert_frame_equal(pd.read_parquet(folder / "summary.parquet"), want)
    assert not list(folder.glob(f".*{_files.TMP_MARK}*"))


# ---- 3. every run path takes the lock -----------------------------------------------------------------

def test_a_cluster_run_on_a_locked_folder_is_refused(tmp_path):
    cfg = write_config(tmp_path / "c.yaml")
    out = tmp_path / "out"
    out.mkdir()
    with folder_lock(out):
        r = cli("run", cfg, "--out", out, "--no-progress", "--cluster", "local:1")
    assert_refused(r, "in use by another clx run", f"pid {os.getpid()}", code=2)
    assert not list((out / "chunks").glob("chunk-*"))


# ---- 4. and 7. configs: bounded parsing, one line each -------------------------------------------------

LAUGHS = "".join(f"l{i}: &l{i} [{', '.join([f'*l{i - 1}'] * 9) if i else '0, 0, 0, 0, 0, 0, 0, 0, 0'}]\n"
                 for i in range(10))


@pytest.mark.parametrize("text, words", [
    pytest.param(yaml.safe_dump(BASE) + LAUGHS.replace("l", "x"), ["values (aliases expanded)"], id="billion-laughs"),
    pytest.param(yaml.safe_dump(BASE).replace("name: two_link_planar", "name: two_link_planar\n  theta: "
                                              + "[" * 5000 + "]" * 5000), ["nested more than"], id="deep"),
    pytest.param("? [1, 2]\n: 3\n", ["a key must be a plain name"], id="list-key"),
    pytest.param(yaml.safe_dump(BASE).replace("seed: 3", "seed: " + "7" * 5000), ["5000 digits"], id="huge-int"),
    pytest.param(yaml.safe_dump(BASE).replace("seed: 3", f"seed: {2**64}"), ["seed", "less than or equal"], id="seed"),
    pytest.param(yaml.safe_dump(BASE).replace("n_samples: 2", "n_samples: true"), ["n_samples", "is true"],
                 id="bool-count"),
    pytest.param("name: !!python/object/apply:os.system ['true']\n", ["could not determine a constructor"], id="tag"),
    pytest.param(yaml.safe_dump({**BASE, "seed": [0] * 50_000}), ["seed", "characters)"], id="long-list"),
])
def test_hostile_configs_are_refused_in_one_line(tmp_path, text, words):
    path = tmp_path / "c.yaml"
    path.write_text(text)
    t0 = time.monotonic()
    r = cli("validate", path)
    assert time.monotonic() - t0 < 30
    assert_refused(r, *words, code=2)
    assert len(r.output) < 2000


def test_non_utf8_and_device_paths_are_refused(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_bytes(b"name: caf\xe9\n")
    assert_refused(cli("validate", path), "is not UTF-8 text (byte 0xe9 at offset 9)", code=2)
    assert_refused(cli("validate", "/dev/zero"), "is not a regular file", code=2)


def test_merge_keys_are_read():
    text = "defaults: &d {rtol: 1.0e-5, atol: 1.0e-7}\nsolver: {<<: *d, atol: 1.0e-9}\n"
    assert clx.experiments._loading.read_yaml(text)["solver"] == {"rtol": 1e-5, "atol": 1e-9}


def test_chunk_size_is_capped_at_the_samples():
    cfg = ex.load_config({**BASE, "n_samples": 8, "chunk_size": 10**9})
    assert cfg.resolved_chunk_size == 8 and cfg.n_chunks == 1
    grid = ex.load_config({**BASE, "n_samples": 3, "chunk_size": 100,
                           "controller": {"name": "fsfb", "gains": {"kp": {"grid": [10.0, 20.0]}}}})
    assert grid.resolved_chunk_size == 6


# ---- user modules that misbehave --------------------------------------------------------------------

@pytest.mark.parametrize("body, words", [
    ("import time\ntime.sleep(600)\n", ["did not finish within 1 s"]),
    ("import sys\nsys.exit(3)\n", ["called sys.exit(3)"]),
])
def test_a_user_module_that_blocks_or_exits_is_one_line(tmp_path, monkeypatch, body, words):
    monkeypatch.setattr(_registry, "IMPORT_TIMEOUT_S", 1.0)
    (tmp_path / "law.py").write_text(body)
    cfg = write_config(tmp_path / "c.yaml", controller={"module": "law.py", "name": "Law"})
    t0 = time.monotonic()
    r = cli("validate", cfg)
    assert time.monotonic() - t0 < 30
    assert_refused(r, "controller.module", *words, code=2)


# ---- 7. hostile folders ---------------------------------------------------------------------------------

def _object_array_chunk(folder):
    npz = _store.chunk_path(folder, 0, "npz")
    with np.load(npz) as z:
        arrays = dict(z)
    arrays["counts"] = np.array([{"not": "counts"}], dtype=object)
    with open(npz, "wb") as f:
        np.savez(f, **arrays)
    index = json.loads(_store.chunk_path(folder, 0, "json").read_text())  # the attacker updates the index too
    index["files"]["npz"] = _store._digest(npz)
    _store.chunk_path(folder, 0, "json").write_text(json.dumps(index))
    (folder / "manifest.json").unlink()


def _table(folder) -> pd.DataFrame:
    return pd.read_parquet(folder / "summary.parquet")


def _plan_with(folder, **changes) -> str:
    return json.dumps({**json.loads((folder / "plan.json").read_text()), **changes})


@pytest.mark.parametrize("spoil, command, words", [
    pytest.param(lambda f: (f / "summary.parquet").write_bytes(__import__("pickle").dumps({"a": 1})), "report",
                 ["summary.parquet cannot be read"], id="pickle-for-parquet"),
    pytest.param(lambda f: (f / "manifest.json").write_text("[1, 2]"), "report", ["manifest.json holds a JSON list"],
                 id="manifest-list"),
    pytest.param(lambda f: (f / "manifest.json").write_text("{not json"), "report", ["manifest.json is not JSON"],
                 id="manifest-not-json"),
    pytest.param(lambda f: (f / "summary.parquet").write_bytes(_table(f).drop(columns="status").to_parquet()), "report",
                 ["no column 'status'"], id="summary-without-status"),
    pytest.param(lambda f: (f / "summary.parquet").write_bytes(_table(f).iloc[:1].to_parquet()), "report", ["1 rows"],
                 id="summary-tampered"),
    pytest.param(lambda f: (f / "plan.json").write_text('"a string"'), "resume", ["plan.json holds a JSON str"],
                 id="plan-string"),
    pytest.param(lambda f: (f / "plan.json").write_text(_plan_with(f, chunk_size=2)), "resume",
                 ["chunk_size: differs: 1 here, 2 in"], id="plan-chunking"),
    pytest.param(_object_array_chunk, "resume", ["the chunk files cannot be read"], id="object-array"),
])
def test_hostile_folders_are_refused_in_one_line(folder, tmp_path, spoil, command, words):
    spoil(folder)
    before = snapshot(tmp_path, skip=folder)
    chunks = snapshot(folder / "chunks")
    args = ["report", folder, "--out", tmp_path / "r.md"] if command == "report" else \
        ["resume", folder, "--no-progress", "--in-process"]
    r = cli(*args)
    assert_refused(r, *words)
    assert snapshot(tmp_path, skip=folder) == before
    assert snapshot(folder / "chunks") == chunks  # nothing lost


def test_a_device_in_place_of_recorded_files_never_hangs_a_resume(folder, capsys):
    want = pd.read_parquet(folder / "summary.parquet")
    parquet = _store.chunk_path(folder, 0, "parquet")
    parquet.unlink()
    os.mkfifo(parquet)  # reading it would wait forever for a writer
    os.mkfifo(folder / "sessions" / "fifo.json")
    (folder / "manifest.json").unlink()
    r = cli("resume", folder, "--no-progress", "--in-process")
    assert r.exit_code == 0, r.output
    assert "chunk-00000.parquet is not a regular file" in r.output
    pd.testing.assert_frame_equal(pd.read_parquet(folder / "summary.parquet"), want)


def test_a_report_that_cannot_be_written_is_one_line(folder, monkeypatch):
    import clx.report._report as report_module

    def read_only(rep):
        raise PermissionError(errno.EACCES, "Permission denied", str(rep.out))

    monkeypatch.setattr(report_module, "write_report", read_only)
    assert_refused(cli("report", folder), "cannot write the report: Permission denied", str(folder / "report.md"))


@pytest.mark.parametrize("name, content, words", [
    ("timeseries.nc", b"\x89HDF\r\n\x1a\n" + b"\0" * 64, "timeseries.nc cannot be read"),
    ("summary.parquet", b"\x80\x04K\x01.", "summary.parquet cannot be read"),
    ("manifest.json", b"[1, 2]", "manifest.json holds a JSON list"),
])
def test_load_refuses_a_corrupt_file_naming_it(folder, name, content, words):
    (folder / name).write_bytes(content)
    with pytest.raises(FolderError, match=words):
        ex.load(folder)


# ---- 4. and 7. the Dask path's external waits ---------------------------------------------------------

@pytest.mark.parametrize("spec, words", [
    ("file:/nonexistent/scheduler.json", ["the scheduler file /nonexistent/scheduler.json does not exist"]),
    ("tcp://127.0.0.1:1", ["cannot reach the scheduler within 2 s"]),
])
def test_an_unreachable_cluster_is_one_line(tmp_path, monkeypatch, spec, words):
    pytest.importorskip("distributed")
    monkeypatch.setattr(_cluster, "CONNECT_TIMEOUT_S", 2.0)
    cfg = write_config(tmp_path / "c.yaml")
    t0 = time.monotonic()
    r = cli("run", cfg, "--out", tmp_path / "out", "--no-progress", "--cluster", spec)
    assert time.monotonic() - t0 < 60
    assert_refused(r, *words, code=2)


# ---- 5. disk full ---------------------------------------------------------------------------------------

def test_a_full_disk_during_the_merge_is_one_line_and_a_rerun_recovers(folder, monkeypatch):
    want = pd.read_parquet(folder / "summary.parquet")
    (folder / "manifest.json").unlink()
    real = _files.atomic_write

    def full(path, writer):
        def partial(tmp):  # a part of the file, then the disk is full
            pathlib.Path(tmp).write_bytes(b"partial")
            raise OSError(errno.ENOSPC, "No space left on device")

        return real(path, partial if path.name == "timeseries.nc" else writer)

    monkeypatch.setattr(_files, "atomic_write", full)
    r = cli("resume", folder, "--no-progress", "--in-process")
    assert_refused(r, f"the disk of {folder} is full", "MB free", code=2)
    assert not list(folder.rglob(f"*{_files.TMP_MARK}*"))
    monkeypatch.setattr(_files, "atomic_write", real)
    r = cli("resume", folder, "--no-progress", "--in-process")
    assert r.exit_code == 0, r.output
    pd.testing.assert_frame_equal(pd.read_parquet(folder / "summary.parquet"), want)


def test_stale_temporaries_are_removed_by_the_next_run(folder):
    stale = [folder / f".summary.parquet{_files.TMP_MARK}99999", folder / "chunks" / f".chunk-00000.npz{_files.TMP_MARK}1"]
    for p in stale:
        p.write_bytes(b"left by a killed run")
    r = cli("resume", folder, "--no-progress", "--in-process")
    assert r.exit_code == 0, r.output
    assert not any(p.exists() for p in stale)


# ---- 8. numerics: a NaN is a divergence, and the step-limit advice follows the evidence ------------------

class NaNTarget(clx.trajectories.AbstractTrajectory):
    """A desired trajectory that turns NaN after 0.05 s (so the torque does)."""

    def position(self, t):
        import jax.numpy as jnp

        return jnp.where(t > 0.05, jnp.nan, 0.1 * jnp.sin(t) * jnp.ones(2))


def test_a_nan_torque_is_diverged_not_max_steps():
    import jax.numpy as jnp

    sol = clx.simulate(clx.systems.TwoLinkPlanar(), clx.controllers.FSFB(), NaNTarget(),
                       clx.Stack(times=jnp.array([0.02, 0.04])), q0=jnp.array([0.1, -0.1]), theta_hat0=jnp.zeros(5),
                       t1=0.2, max_steps=200, solver="tsit5")
    assert clx.STATUS_NAMES[int(sol.status)] == "diverged"
    assert 0.0 < float(sol.t_end) <= 0.05 + 1e-9


def test_the_step_limit_advice_names_what_the_evidence_supports():
    from clx.report._text import max_steps_advice, stalled_inertia_ratio

    assert "too few steps" in max_steps_advice("kencarp5", max_steps=1)
    table = pd.DataFrame(dict(status=["max_steps", "ok"], m1=[1e-9, 1.0], m2=[2.0, 2.0]))
    ratio = stalled_inertia_ratio(table)
    assert ratio == pytest.approx(2e9)
    assert "nearly singular" in max_steps_advice("kencarp5", max_steps=100000, inertia_ratio=ratio)
    assert "stiff by its gains" in max_steps_advice("kencarp5", max_steps=100000, inertia_ratio=2.0)


# ---- 10. one-line warnings ------------------------------------------------------------------------------

def test_a_config_warning_is_said_in_one_line_without_a_source_line(tmp_path):
    import warnings

    from clx._errors import ConfigWarning

    cfg = write_config(tmp_path / "c.yaml", stack={"times": [0.1, 0.2, 0.9]})  # 0.9 is after t1
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        r = cli("validate", cfg)  # the command installs its warning format
    assert r.exit_code == 0, r.output
    said = [warnings.formatwarning(w.message, w.category, w.filename, w.lineno) for w in caught
            if issubclass(w.category, ConfigWarning)]
    assert said and all(t.startswith("clx: warning: stack.times: ") and t.count("\n") == 1 for t in said), said
