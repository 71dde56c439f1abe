"""The package's layers: the import contract in pyproject.toml holds, and it is able to fail."""

import pathlib
import shutil
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _lint_imports(tree: pathlib.Path) -> subprocess.CompletedProcess:
    """``lint-imports`` over the ``clx`` package under ``tree``, with the contracts of ``tree/pyproject.toml``."""
    code = "import sys; from importlinter.cli import lint_imports; sys.exit(lint_imports(no_cache=True))"
    return subprocess.run([sys.executable, "-c", code], cwd=tree, capture_output=True, text=True, timeout=300,
                          env={"PYTHONPATH": str(tree), "PATH": "/usr/bin:/bin"})


def test_the_layers_import_downwards_only():
    r = _lint_imports(ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "2 kept, 0 broken" in r.stdout


def _copy(tmp_path: pathlib.Path) -> pathlib.Path:
    shutil.copytree(ROOT / "clx", tmp_path / "clx", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path)
    return tmp_path


def test_a_back_arrow_breaks_the_layers_contract(tmp_path):
    tree = _copy(tmp_path)
    system = tree / "clx" / "systems" / "_system.py"
    system.write_text(system.read_text() + "\nfrom ..experiments import _runner  # a deliberate back-arrow\n")
    r = _lint_imports(tree)
    assert r.returncode != 0
    assert "clx.systems is not allowed to import clx.experiments" in r.stdout


def test_jax_in_the_report_breaks_its_contract(tmp_path):
    tree = _copy(tmp_path)
    verdicts = tree / "clx" / "report" / "_verdicts.py"
    verdicts.write_text(verdicts.read_text() + "\nimport jax.numpy  # the report must not need JAX\n")
    r = _lint_imports(tree)
    assert r.returncode != 0
    assert "clx.report is not allowed to import jax" in r.stdout
