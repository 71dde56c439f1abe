"""benchmarks/gpu.sh, the GPU benchmark's one device call, checked here on the CPU: the carried
wheels, the image mode (an interpreter that has jax but not clx's other needs, and no package
registry), the fallback to the image's own jax-side libraries, and the report of a run cut short."""

import json
import os
import pathlib
import re
import subprocess
import sys
import sysconfig
import zipfile

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
GPU_SH = ROOT / "benchmarks" / "gpu.sh"
WHEELS_SH = ROOT / "benchmarks" / "gpu_wheels.sh"


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "_", name).lower()


def carried_names() -> list[str]:
    text = WHEELS_SH.read_text()
    return [_norm(n) for n in re.search(r'CARRIED="([^"]*)"', text).group(1).split()]


def jax_side_names() -> set[str]:
    """The carried libraries gpu.sh drops when they fail with the image's jax (its ``JAX_SIDE``)."""
    return {_norm(n) for n in re.search(r'JAX_SIDE="([^"]*)"', GPU_SH.read_text()).group(1).split()}


def lock_versions() -> dict[str, str]:
    pins = {}
    for line in (ROOT / "requirements.lock").read_text().splitlines():
        if "==" in line and not line.startswith("#"):
            name, version = line.split("==")
            pins[_norm(name)] = version.strip()
    return pins


def test_scripts_parse():
    for script in (GPU_SH, WHEELS_SH):
        r = subprocess.run(["bash", "-n", str(script)], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr


def test_carried_wheels_are_locked_and_close_over_their_needs():
    """Every carried package has a pin in requirements.lock, and whatever a carried package needs
    is carried too or is one of the image's packages (jax, numpy, typing_extensions, packaging)."""
    from importlib import metadata

    carried, pins = set(carried_names()), lock_versions()
    assert carried and carried <= set(pins), sorted(carried - set(pins))
    assert jax_side_names() <= carried
    image_side = {"jax", "jaxlib", "numpy", "typing_extensions", "packaging", "h5py"}
    for name in carried:
        for req in metadata.requires(name) or []:
            if "extra ==" in req:
                continue
            need = _norm(re.match(r"[A-Za-z0-9_.-]+", req).group(0))
            assert need in carried or need in image_side, f"{name} needs {need}, neither carried nor in the image"


def test_report_of_a_run_cut_short():
    """A results.partial.json with only the first sections (the host peers) still gives a report,
    marked partial, with the peers' table and without the sections that did not run."""
    from benchmarks.report import report

    machine = dict(cpu="test cpu", cores=2, memory_gib=8.0, platform="linux", date="2026-01-01", load_average=None,
                   versions=dict(jax="0", jaxlib="0", diffrax="0", equinox="0", scipy="0"), backend="gpu",
                   devices=["cuda:0"], device_kind="test gpu")
    config = dict(controller="FSFB", stack="s", t1=20.0, rtol=1e-6, atol=1e-8, q0="U", theta="t")
    peer = dict(processes=2, runs_per_s=50.0, per_run_s_one_core=0.04, steps_mean=2000.0)
    res = dict(machine=machine, config=config, command="python -m benchmarks.bench", partial=True, total_wall_s=30.0,
               scipy=dict(n_runs=2, per_run_s=1.0, runs_per_s=1.0, steps_mean=4000.0),
               peers=dict(numbalsoda="not installed", LSODA=peer))
    text = report(res)
    assert "**Partial:**" in text
    assert "| numba RHS + LSODA | 2 | 50.0 |" in text
    assert "| fixed-step RK4 fused `lax.scan` (ceiling)" not in text and "| Python loop over jitted" not in text


def test_benchmark_options():
    """The options gpu.sh passes parse (``million --n`` once was an ambiguous abbreviation)."""
    from benchmarks.bench import parser

    a = parser().parse_args(["million", "--n", "5", "--chunk", "4", "--json-out", "m.json"])
    assert (a.cmd, a.n, a.chunk, a.json_out) == ("million", 5, 4, "m.json")
    a = parser().parse_args(["--no-solvers", "--ceiling-h", "0.0016", "--sizes", "4096"])
    assert a.no_solvers and a.ceiling_h == 0.0016 and a.sizes == "4096"
    with pytest.raises(SystemExit):
        parser().parse_args(["--no", "1"])


# ----------------------------------------------------------------------------------------------
# gpu.sh's stages and time budget, with a stand-in interpreter (no jax): what it runs, what it keeps
# ----------------------------------------------------------------------------------------------

STUB = """#!/bin/sh
# A stand-in for the image's python: "-c CODE" succeeds, "-m pip" does nothing, the check and the
# benchmark do what STUB_CHECK (exit status) and STUB_BENCH (ok | fail | hang) say.
echo "stub $*" >> "$CLX_GPU_OUT/calls"
case "$1" in -c) exit 0 ;; esac
case "$2" in
    pip) exit 0 ;;
    benchmarks.gpu_check) echo '{"ok": true}' > "$CLX_GPU_OUT/check.json"; exit "${STUB_CHECK:-0}" ;;
    benchmarks.bench)
        case "$*" in *--report-only*) echo report > "$CLX_GPU_OUT/RESULTS.md"; exit 0 ;; esac
        case "$*" in *million*) echo '{"runs": []}' > "$CLX_GPU_OUT/million.json"; exit 0 ;; esac
        echo '{}' > "$CLX_GPU_OUT/results.partial.json"
        case "${STUB_BENCH:-ok}" in
            ok) echo '{}' > "$CLX_GPU_OUT/results.json"; rm "$CLX_GPU_OUT/results.partial.json" ;;
            fail) exit 3 ;;
            hang) exec sleep 120 ;;
        esac ;;
esac
"""


def _stub_run(tmp: pathlib.Path, budget: int, **env_extra) -> tuple[subprocess.CompletedProcess, str]:
    stub = tmp / "stub-python"
    stub.write_text(STUB)
    stub.chmod(0o755)
    out = tmp / "out"
    out.mkdir(exist_ok=True)
    (tmp / "wheels").mkdir(exist_ok=True)
    (tmp / "wheels" / "equinox-0-py3-none-any.whl").write_text("")
    env = {k: v for k, v in os.environ.items() if not k.startswith("CLX_")}
    env.update(CLX_GPU_PYTHON=str(stub), CLX_GPU_ALLOW_CPU="1", CLX_GPU_OUT=str(out), CLX_GPU_SITE=str(tmp / "site"),
               CLX_WHEEL_DIR=str(tmp / "wheels"), CLX_GPU_BUDGET_S=str(budget), **env_extra)
    r = subprocess.run(["bash", str(GPU_SH)], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    return r, (out / "calls").read_text() if (out / "calls").exists() else ""


def test_a_failing_benchmark_fails_the_script_and_still_reports(tmp_path):
    r, calls = _stub_run(tmp_path, 600, STUB_BENCH="fail", CLX_GPU_MILLION_N="0")
    assert r.returncode == 1, r.stdout
    assert "the benchmark failed (status 3)" in r.stdout
    assert "--report-only" in calls and (tmp_path / "out" / "RESULTS.md").exists()


def test_the_check_falls_back_only_when_clx_does_not_import(tmp_path):
    """Status 2 (BROKEN): a second check on the image's own libraries; status 1 (a wrong number):
    no second check, and the script stops before the benchmark."""
    r, calls = _stub_run(tmp_path, 600, STUB_CHECK="1")
    assert r.returncode == 1 and calls.count("benchmarks.gpu_check") == 1 and "benchmarks.bench" not in calls
    (tmp_path / "out" / "calls").unlink()
    r, calls = _stub_run(tmp_path, 600, STUB_CHECK="2")
    assert r.returncode == 1 and calls.count("benchmarks.gpu_check") == 2, r.stdout
    assert (tmp_path / "out" / "check-carried.json").exists() and "benchmarks.bench" not in calls


def test_all_stages_run_in_order_within_the_budget(tmp_path):
    r, calls = _stub_run(tmp_path, 600)
    assert r.returncode == 0, r.stdout
    order = [line.split()[2] + (" million" if "million" in line else "") + (" report" if "report-only" in line else "")
             for line in calls.splitlines() if " -m benchmarks." in line]
    assert order == ["benchmarks.gpu_check", "benchmarks.bench", "benchmarks.bench million",
                     "benchmarks.bench report"], order


@pytest.mark.slow
def test_a_benchmark_cut_by_the_budget_is_no_failure_and_leaves_its_report(tmp_path):
    r, calls = _stub_run(tmp_path, 14, STUB_BENCH="hang", CLX_GPU_MILLION_N="0")
    assert r.returncode == 0, r.stdout
    assert "the benchmark ran out of time (status 124)" in r.stdout
    assert (tmp_path / "out" / "results.partial.json").exists() and (tmp_path / "out" / "RESULTS.md").exists()


# ----------------------------------------------------------------------------------------------
# the image mode, end to end on this CPU (slow: it downloads the wheels and compiles the check)
# ----------------------------------------------------------------------------------------------


def _image_view(dest: pathlib.Path, leave_out: set[str]) -> pathlib.Path:
    """A folder of links to this interpreter's packages minus ``leave_out`` (and clx): what the lent
    machine's image holds. Used with ``python -S``, so nothing else is importable."""
    dest.mkdir()
    for entry in pathlib.Path(sysconfig.get_paths()["purelib"]).iterdir():
        name = _norm(entry.name.split("-")[0].removesuffix(".py"))
        if name in leave_out or name.startswith("clx") or name.startswith("_editable") or entry.suffix == ".pth":
            continue
        (dest / entry.name).symlink_to(entry)
    return dest


def _interpreter(path: pathlib.Path) -> pathlib.Path:
    path.write_text(f'#!/bin/sh\nexec "{sys.executable}" -S "$@"\n')
    path.chmod(0o755)
    return path


@pytest.fixture(scope="module")
def wheels(tmp_path_factory):
    dest = tmp_path_factory.mktemp("wheels")
    env = dict(os.environ, PYTHON=sys.executable, CLX_WHEEL_DIR=str(dest),
               CLX_WHEEL_PYTHON=f"{sys.version_info.major}.{sys.version_info.minor}")
    r = subprocess.run(["bash", str(WHEELS_SH)], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    assert len(list(dest.glob("*.whl"))) == len(carried_names())
    return dest


def _run_check(tmp: pathlib.Path, view: pathlib.Path, wheel_dir: pathlib.Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV") and not k.startswith("CLX_")}
    env.update(PYTHONPATH=str(view), CLX_GPU_PYTHON=str(_interpreter(tmp / "py")),
               CLX_GPU_ALLOW_CPU="1", CLX_WHEEL_DIR=str(wheel_dir), CLX_GPU_OUT=str(tmp / "out"),
               CLX_GPU_SITE=str(tmp / "site"), CLX_GPU_STAGES="check", CLX_GPU_CHECK_ARGS="--n 4 --t1 1")
    return subprocess.run(["bash", str(GPU_SH)], cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)


@pytest.mark.slow
def test_image_mode_installs_the_carried_wheels_offline_and_passes_the_check(tmp_path, wheels):
    view = _image_view(tmp_path / "image", set(carried_names()))
    r = _run_check(tmp_path, view, wheels)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-4000:]
    assert "mode image" in r.stdout
    check = json.loads((tmp_path / "out" / "check.json").read_text())
    assert check["ok"], check["problems"]
    packages = check["packages"]
    for name in ("diffrax", "equinox", "pydantic"):  # from the carried wheels, at the locked versions
        assert packages[name]["path"].startswith(str(tmp_path / "site")), packages[name]
        assert packages[name]["version"] == lock_versions()[name]
    assert packages["jax"]["path"].startswith(str(view)), packages["jax"]
    assert check["clx_path"] == str(ROOT / "clx")
    for solver, row in check["solvers"].items():  # device 0 and the host are the same CPU here
        assert row["all_ok"] and row["max_abs_diff"] == 0.0, (solver, row)
    assert (tmp_path / "out" / "gpu.log").read_text().count("gpu_check: ok") == 1


@pytest.mark.slow
def test_image_mode_falls_back_to_the_images_own_jax_side_libraries(tmp_path, wheels):
    """A carried equinox that does not import (as a wrong version would fail on the image's jax):
    the check fails, and passes on the second try with the image's own equinox and diffrax."""
    broken = tmp_path / "wheels"
    broken.mkdir()
    for w in wheels.glob("*.whl"):
        if not w.name.startswith("equinox-"):
            (broken / w.name).symlink_to(w)
    version = lock_versions()["equinox"]
    with zipfile.ZipFile(broken / f"equinox-{version}-py3-none-any.whl", "w") as z:
        z.writestr("equinox/__init__.py", 'raise ImportError("this equinox is broken on purpose")\n')
        info = f"equinox-{version}.dist-info"
        z.writestr(f"{info}/METADATA", f"Metadata-Version: 2.1\nName: equinox\nVersion: {version}\n")
        z.writestr(f"{info}/WHEEL", "Wheel-Version: 1.0\nRoot-Is-Purelib: true\nTag: py3-none-any\n")
        z.writestr(f"{info}/RECORD", "")
    view = _image_view(tmp_path / "image", set(carried_names()) - jax_side_names())  # the image has its own
    r = _run_check(tmp_path, view, broken)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-4000:]
    first = json.loads((tmp_path / "out" / "check-carried.json").read_text())
    assert not first["ok"] and "equinox is broken" in first["packages"]["equinox"]["error"]
    second = json.loads((tmp_path / "out" / "check.json").read_text())
    assert second["ok"], second["problems"]
    assert second["packages"]["equinox"]["path"].startswith(str(view))
    assert second["packages"]["pydantic"]["path"].startswith(str(tmp_path / "site"))
