"""A tiny results tree for the report, confidence, robustness and notebook tests, built once per
test run with ``clx.run_experiment`` (2 folders, a few short runs each)."""

import fcntl
import json
import os
import pathlib
import shutil
import tempfile

ROOT = pathlib.Path(__file__).resolve().parents[1]
_CACHE: dict = {}

TINY = [
    "t1=2.5",
    "stack.times={linspace: [0.5, 2.0, 5]}",
    "output.plots=false",
]


def tiny_results() -> pathlib.Path:
    """Root holding ``thm1/`` (Theorem-1 law, 4 runs) and ``kt/`` (k_theta sweep, 2 x 3 runs).

    Built once per test run: under pytest-xdist the workers share one tree (a folder named by the
    run's id, the first worker builds it under a file lock, the others wait and read it). Tests
    read it and copy what they change."""
    if "root" in _CACHE:
        return _CACHE["root"]
    run_id = os.environ.get("PYTEST_XDIST_TESTRUNUID")
    if run_id is None:
        root = _build(pathlib.Path(tempfile.mkdtemp(prefix="clx-tiny-")))
    else:
        shared = pathlib.Path(tempfile.gettempdir()) / f"clx-tiny-{run_id}"
        shared.mkdir(exist_ok=True)
        with open(shared / "lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            root = shared / "tree"
            if not (shared / "done").exists():
                shutil.rmtree(root, ignore_errors=True)
                _build(root)
                (shared / "done").touch()
    _CACHE["root"] = root
    return root


def _build(root: pathlib.Path) -> pathlib.Path:
    import clx

    cfg = ROOT / "configs" / "thm1_fsfb.yaml"
    clx.run_experiment(cfg, root / "thm1", overrides=TINY + ["n_samples=4", "chunk_size=4"], progress=False)
    (root / "thm1" / "clx_experiment.json").write_text(json.dumps(dict(experiment="rates", claim="thm1", label="tiny thm1")))
    clx.run_experiment(cfg, root / "kt", progress=False, overrides=TINY + [
        "n_samples=3", "chunk_size=6", "controller.gains.k_theta={grid: [0.3, 1.0]}"])
    (root / "kt" / "clx_experiment.json").write_text(json.dumps(dict(experiment="stack", variable="k_theta", label="tiny kt")))
    return root
