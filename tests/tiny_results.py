"""A tiny results tree for the report, confidence, robustness and notebook tests, built once per
test run with ``clx.run_experiment`` (2 folders, a few short runs each)."""

import fcntl
import os
import pathlib
import shutil

ROOT = pathlib.Path(__file__).resolve().parents[1]
_CACHE: dict = {}

TINY = [
    "t1=2.5",
    "stack.times={linspace: [0.5, 2.0, 5]}",
    "output.plots=false",
]
# the thm1 folder's own overrides (test_robustness compares its zero-level run with this folder)
THM1 = ["n_samples=4", "chunk_size=4"]


def tiny_results(tmp_path_factory) -> pathlib.Path:
    """Root holding ``thm1/`` (Theorem-1 law, 4 runs) and ``kt/`` (k_theta sweep, 2 x 3 runs).

    Built once per test run: under pytest-xdist the workers share one tree in the run's base
    folder (the first worker builds it under a file lock, the others wait and read it; pytest
    prunes old base folders). Tests read it and copy what they change."""
    if "root" in _CACHE:
        return _CACHE["root"]
    if os.environ.get("PYTEST_XDIST_WORKER") is None:
        root = _build(tmp_path_factory.mktemp("tiny"))
    else:
        shared = tmp_path_factory.getbasetemp().parent
        with open(shared / "tiny.lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            root = shared / "tiny"
            if not (shared / "tiny.done").exists():
                shutil.rmtree(root, ignore_errors=True)
                _build(root)
                (shared / "tiny.done").touch()
    _CACHE["root"] = root
    return root


def _build(root: pathlib.Path) -> pathlib.Path:
    import clx

    cfg = ROOT / "configs" / "thm1_fsfb.yaml"
    # the folders' roles in the report: the config's report: section (outside the fingerprint)
    clx.run_experiment(cfg, root / "thm1", overrides=TINY + THM1 + ["report.label=tiny thm1"], progress=False)
    clx.run_experiment(cfg, root / "kt", progress=False, overrides=TINY + [
        "n_samples=3", "chunk_size=6", "controller.gains.k_theta={grid: [0.3, 1.0]}",
        "report={experiment: stack, variable: k_theta, label: tiny kt}"])
    return root
