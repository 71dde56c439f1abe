"""The ``clx`` command line (click's CliRunner, in process)."""

import re

import pandas as pd
import pytest
import yaml
from click.testing import CliRunner

from clx.cli._main import main
from test_montecarlo import BASE


@pytest.fixture
def config_file(tmp_path):
    path = tmp_path / "small.yaml"
    path.write_text(yaml.safe_dump(BASE))
    return path


def test_validate_ok_and_overrides(config_file):
    r = CliRunner().invoke(main, ["validate", str(config_file)])
    assert r.exit_code == 0, r.output
    assert "ok: mc-test: 12 samples, 3 chunks of 4" in r.output
    r = CliRunner().invoke(main, ["validate", str(config_file), "--set", "n_samples=40",
                                  "--set", "controller.gains.kp={grid: [10, 20]}"])
    assert r.exit_code == 0, r.output
    assert "80 samples (2 grid points x 40)" in r.output


def test_validate_refuses_with_path_and_exit_code_2(config_file):
    r = CliRunner().invoke(main, ["validate", str(config_file), "--set", "controller.gains.kpp=3",
                                  "--set", "sampling.q0={uniform: [1, -1]}"])
    assert r.exit_code == 2
    assert "controller.gains.kpp: unknown gain for controller 'fsfb'; allowed: alpha" in r.output
    assert "sampling.q0: impossible range" in r.output
    r = CliRunner().invoke(main, ["validate", str(config_file), "--set", "nokey"])
    assert r.exit_code == 2 and "dotted.key=value" in r.output


def test_run_refuses_a_bad_config_before_any_work(config_file, tmp_path):
    out = tmp_path / "never"
    r = CliRunner().invoke(main, ["run", str(config_file), "--out", str(out), "--set", "solver.rtol=-1"])
    assert r.exit_code == 2 and "solver.rtol" in r.output
    assert not out.exists()


def test_run_default_folder_summary_and_resume(config_file, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(main, ["run", str(config_file), "--no-progress", "--in-process", "--set", "seed=3"])
    assert r.exit_code == 0, r.output
    folders = list((tmp_path / "runs").iterdir())
    assert len(folders) == 1 and re.fullmatch(r"mc-test-\d{8}-\d{6}", folders[0].name)
    out = folders[0]
    assert f"results: {out.relative_to(tmp_path)}" in r.output
    for word in ("status", "ok", "median", "95%", "e_final", "rate_theta", "theta_tilde_final", "peak memory"):
        assert word in r.output
    assert "stopped at max_steps" not in r.output
    before = pd.read_parquet(out / "summary.parquet")
    assert len(before) == 12
    # resuming a finished folder computes nothing and gives the same table
    stamps = {p: p.stat().st_mtime_ns for p in (out / "chunks").glob("chunk-*")}
    r = CliRunner().invoke(main, ["resume", str(out), "--no-progress", "--in-process"])
    assert r.exit_code == 0, r.output
    assert all(p.stat().st_mtime_ns == m for p, m in stamps.items())
    pd.testing.assert_frame_equal(pd.read_parquet(out / "summary.parquet"), before)
    r = CliRunner().invoke(main, ["run", str(config_file), "--out", str(out), "--no-progress", "--in-process", "--set", "seed=5"])
    assert r.exit_code == 2 and "another experiment" in r.output


@pytest.mark.slow  # behind slow to keep the default run under 10 minutes on 2 cores (.ci/run runs it)
def test_run_and_report_say_what_to_try_when_runs_stop_at_max_steps(config_file, tmp_path):
    """A damping gain far past (kn02)'s bound stalls the default solver (every run at max_steps):
    the run completes, and its summary and the report say so and name the solver that does not stall."""
    import clx
    from clx.report._text import STALL_FREE_SOLVERS, max_steps_advice

    out = tmp_path / "runs" / "stiff"
    r = CliRunner().invoke(main, ["run", str(config_file), "--out", str(out), "--no-progress", "--in-process",
                                  "--set", "controller.gains.kn2=24"])
    assert r.exit_code == 0, r.output
    assert "12 of 12 samples stopped at max_steps (2000) on solver auto" in r.output
    assert max_steps_advice("auto") in r.output and "rodas5" in max_steps_advice("auto")
    assert set(STALL_FREE_SOLVERS) == {name for name in clx.SOLVERS if name.startswith("rodas")}
    r = CliRunner().invoke(main, ["report", str(tmp_path / "runs"), "--out", str(tmp_path / "report.md")])
    assert r.exit_code == 0, r.output
    text = (tmp_path / "report.md").read_text()
    assert f"- `mc-test`: 12 of 12 runs stopped at `max_steps` (2000) on solver `auto`: {max_steps_advice('auto')}." in text


@pytest.mark.slow
def test_the_advice_for_runs_at_max_steps_holds(config_file, tmp_path):
    """What ``max_steps_advice`` suggests for the stalled default solver, ``solver.method=rodas5``,
    runs the same stiff batch to t1 with every run ok."""
    r = CliRunner().invoke(main, ["run", str(config_file), "--out", str(tmp_path / "r5"), "--no-progress", "--in-process",
                                  "--set", "controller.gains.kn2=24", "--set", "solver.method=rodas5"])
    assert r.exit_code == 0, r.output
    assert "stopped at max_steps" not in r.output
    assert (pd.read_parquet(tmp_path / "r5" / "summary.parquet")["status"] == "ok").all()


@pytest.mark.slow
def test_demo_prints_the_three_controllers():
    r = CliRunner().invoke(main, ["demo", "--t1", "2"])
    assert r.exit_code == 0, r.output
    for name in ("fsfb", "ofb_gradient", "ofb_composite", "|e(t1)|", "|theta_tilde(t1)|"):
        assert name in r.output


@pytest.mark.parametrize("cluster", [False, True])
@pytest.mark.parametrize("raised, code, says", [("interrupt", 130, "finished chunks are saved"),
                                                ("failed", 1, "chunk 3 failed")])
def test_run_exit_codes_for_an_interrupt_and_failed_chunks(config_file, tmp_path, monkeypatch, cluster, raised, code,
                                                           says):
    """The same codes with and without --cluster: 130 interrupted (a rerun resumes), 1 chunks failed."""
    import clx.cli._main as cli
    import clx.experiments._cluster as cl
    from clx.experiments._runner import WorkerFailed

    failure = cl.ChunksFailed(tmp_path, {3: "chunk 3 failed"}) if cluster else WorkerFailed("chunk 3 failed")

    def fake_run(*args, **kwargs):
        raise KeyboardInterrupt if raised == "interrupt" else failure

    monkeypatch.setattr(cl, "run_cluster", fake_run)
    monkeypatch.setattr(cli, "run_experiment", fake_run)
    out = tmp_path / "runs" / "x"
    r = CliRunner().invoke(main, ["run", str(config_file), "--out", str(out), "--no-progress"]
                           + (["--cluster", "local:2"] if cluster else []))
    assert r.exit_code == code and says in r.output and "Traceback" not in r.output, r.output
    if raised == "interrupt":
        assert f"--out {out}" in r.output
