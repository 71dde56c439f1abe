"""A user's law and trajectory named in a config (``module: file.py``) or given from Python run
through ``clx validate`` / ``clx run`` / ``clx report`` like the built-ins.

Compiled programs (3 samples per grid point, t1 = 1 s, 11 saves, 4-point stack): the built-in
``no_cl``; the user's ``SigmaMod`` over a sigma grid; ``no_cl`` on a user trajectory from a file;
``SigmaMod`` given as a Python object with sigma drawn per run (the last two marked slow).
Everything else only traces.
"""

import json
import pathlib
import shutil

import numpy as np
import pandas as pd
import pytest
import yaml
from click.testing import CliRunner

import clx
import clx.experiments as ex
from clx.cli._main import main

EXAMPLES = pathlib.Path(__file__).resolve().parent.parent / "examples"
N = 3
GAINS = {"alpha": 2.0, "kp": 20.0, "kr": 20.0, "gamma": 5.0, "beta": 5.0}
BASE = {
    "name": "user-configs", "seed": 4, "n_samples": N, "t1": 1.0,
    "system": {"name": "two_link_planar"},
    "trajectory": {"name": "sinusoid_ramp"},
    "controller": {"name": "no_cl", "gains": dict(GAINS)},
    "stack": {"times": {"linspace": [0.2, 0.8, 4]}},
    "sampling": {"q0": {"uniform": [-0.2, 0.2]}, "theta": {"relative_uniform": 0.2}, "theta_hat0": 0.0},
    "output": {"n_save": 11, "n_trajectories": 2, "plots": False},
}
# Same law, same inputs: the two routes differ only in how XLA fuses the arithmetic (and the
# trajectory's sine: clx's polynomial vs jnp.sin). Measured: <= 2e-13 relative for sigma = 0 vs
# no_cl; 3e-10 relative (4e-16 absolute, on a lambda_min_stack of 1e-6) for the user trajectory.
# The adaptive step control would amplify any real difference in the law far beyond this.
RTOL, ATOL = 1e-8, 1e-10
SKIP = {"sample", "grid_point", "sigma", "gain_sigma"}

TRAJ_FILE = '''
import equinox as eqx
import jax
import jax.numpy as jnp
import clx


class MyRamp(clx.trajectories.AbstractTrajectory):
    """SinusoidRamp written by a user: a sin(w t) (1 - exp(-c t^3))."""

    amplitude: jax.Array = eqx.field(converter=jnp.asarray, default=(0.7, 1.2))
    frequency: jax.Array = eqx.field(converter=jnp.asarray, default=1.0)
    ramp: jax.Array = eqx.field(converter=jnp.asarray, default=0.3)

    def position(self, t):
        return self.amplitude * jnp.sin(self.frequency * t) * (1.0 - jnp.exp(-self.ramp * t**3))
'''

# A small law and its defects, one class each (written only against the public API).
LAW = '''
from typing import ClassVar
import equinox as eqx
import jax
import jax.numpy as jnp
import clx


class {name}({base}):
    alpha: jax.Array = eqx.field(converter=jnp.asarray, default=2.0)
    k: jax.Array = eqx.field(converter=jnp.asarray, default=20.0)
    gamma: jax.Array = eqx.field(converter=jnp.asarray, default=5.0)
    k_theta: jax.Array = eqx.field(converter=jnp.asarray, default=0.0)
    beta: jax.Array = eqx.field(converter=jnp.asarray, default=5.0)
    uses_velocity: ClassVar[bool] = {velocity}

    def init(self, meas, des, theta_hat0):
        return theta_hat0

    def theta_hat(self, state, meas, des):
        return state

    def control(self, t, state, meas, des, filters, cl):
        e = des.qd - meas.q
        r = des.dqd - meas.dq + self.alpha * e
        tau = des.Yd @ state + self.k * (e + r)
        return {tau}, self.gamma * des.Yd.T @ r

    def error_vector(self, state, q, dq, des, theta):
        return jnp.concatenate([des.qd - q, theta - state])

    def kappa(self, m1, m2, n, p):
        return jnp.asarray(1.0)
'''
CONTROLLER = "clx.controllers.AbstractController"
BAD_LAWS = {  # class name -> (base, uses_velocity, tau expression)
    "GoodLaw": (CONTROLLER, "True", "tau"),
    "NotALaw": ("eqx.Module", "True", "tau"),
    "WrongTau": (CONTROLLER, "True", "jnp.concatenate([tau, tau])"),
    "ReadsVelocity": (CONTROLLER, "False", "tau"),
    "ClaimsThm1": (CONTROLLER, "True", "tau"),
}


def _write(folder: pathlib.Path, config: dict, name: str = "config.yaml") -> pathlib.Path:
    path = folder / name
    path.write_text(yaml.safe_dump(config))
    return path


def _config(**sections) -> dict:
    cfg = json.loads(json.dumps(BASE))
    cfg.update(sections)
    return cfg


def _run_cli(config_path, out):
    r = CliRunner().invoke(main, ["run", str(config_path), "--out", str(out), "--no-progress", "--in-process"])
    assert r.exit_code == 0, r.output + repr(r.exception)
    return pd.read_parquet(out / "summary.parquet").sort_values("sample").reset_index(drop=True)


def _assert_same_table(a: pd.DataFrame, b: pd.DataFrame):
    """Every shared numeric column equal within (RTOL, ATOL), sample for sample; status equal."""
    assert len(a) == len(b) > 0
    np.testing.assert_array_equal(a["status"].to_numpy(), b["status"].to_numpy())
    shared = [c for c in a.columns if c in b.columns and c not in SKIP and pd.api.types.is_numeric_dtype(a[c])]
    assert {"e_final", "theta_tilde_final", "rate_e", "kappa", "num_steps", "q0_0", "theta_0"} <= set(shared)
    for col in shared:
        np.testing.assert_allclose(a[col].to_numpy(float), b[col].to_numpy(float), rtol=RTOL, atol=ATOL, err_msg=col)


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    root = tmp_path_factory.mktemp("user_configs")
    shutil.copy(EXAMPLES / "sigma_mod.py", root / "sigma_mod.py")
    (root / "my_traj.py").write_text(TRAJ_FILE)
    text = "".join(LAW.format(name=k, base=b, velocity=v, tau=t) for k, (b, v, t) in BAD_LAWS.items())
    marker = "class ClaimsThm1(clx.controllers.AbstractController):\n"
    (root / "laws.py").write_text(text.replace(marker, marker + '    theorem: ClassVar[str] = "thm1"\n'))
    return root


@pytest.fixture(scope="module")
def no_cl_table(folder):
    return _run_cli(_write(folder, _config(), "no_cl.yaml"), folder / "runs" / "no_cl")


@pytest.fixture(scope="module")
def sigma_grid(folder):
    """The user's SigmaMod from a file (relative path), sigma on a grid [0, 0.1]."""
    controller = {"module": "sigma_mod.py", "name": "SigmaMod", "gains": {**GAINS, "sigma": {"grid": [0.0, 0.1]}}}
    out = folder / "runs" / "sigma"
    return out, _run_cli(_write(folder, _config(controller=controller), "sigma.yaml"), out)


@pytest.mark.slow  # behind slow to keep the default run under 10 minutes on 2 cores (.ci/run runs it)
def test_sigma_zero_user_law_equals_no_cl_sample_for_sample(no_cl_table, sigma_grid):
    _, table = sigma_grid
    _assert_same_table(table[table["grid_point"] == 0].reset_index(drop=True), no_cl_table)
    # sigma = 0.1 really changes the law (the comparison above can fail)
    other = table[table["grid_point"] == 1].reset_index(drop=True)
    assert not np.allclose(other["theta_tilde_final"], no_cl_table["theta_tilde_final"], rtol=1e-6)


def test_a_grid_over_a_user_gain_gives_one_grid_point_per_value(sigma_grid):
    out, table = sigma_grid
    assert sorted(table["grid_point"].unique()) == [0, 1]
    np.testing.assert_array_equal(table.groupby("grid_point")["sigma"].first().to_numpy(), [0.0, 0.1])
    assert (table.groupby("grid_point").size() == N).all()
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["n_grid"] == 2
    assert [f["gains"]["sigma"] for f in manifest["facts"]] == [0.0, 0.1]


def test_manifest_and_resolved_config_record_the_user_file(folder, sigma_grid):
    out, _ = sigma_grid
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["controller"]["builtin"] is False
    path = (folder / "sigma_mod.py").resolve()
    record = manifest["user_code"]["controller"]
    assert record["path"] == str(path)
    import hashlib

    assert record["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    resolved = yaml.safe_load((out / "config.yaml").read_text())
    assert resolved["controller"]["module"] == str(path)  # absolute: a generic `module:` scan finds it
    # the resolved config reloads from the results folder (resume) to the same experiment
    assert ex.load_config(out / "config.yaml").fingerprint() == manifest["fingerprint"]
    # and resume checks it without importing the law: the recorded gains are complete
    from clx.experiments._recorded import check_resumable, recorded_config

    assert recorded_config(out).fingerprint(import_user_code=False) == manifest["fingerprint"]
    check_resumable(out)


def test_the_report_labels_the_user_law(sigma_grid):
    out, _ = sigma_grid
    r = CliRunner().invoke(main, ["report", str(out)])
    assert r.exit_code == 0, r.output
    text = (out / "report.md").read_text()
    assert "user law: SigmaMod from sigma_mod.py" in text
    # no report: section: a user's folder, in a section of its own; theorem = None and no claim:
    # measured, no verdict; and no empty paper verdicts beside it
    assert "(user law: SigmaMod from sigma_mod.py): a user's folder" in text
    own = text[text.index("### `user-configs`"):]
    assert "user law: SigmaMod from sigma_mod.py, " in own and "None declared" in own
    assert "## Theorem" not in text and "no results folder" not in text and "Verdict: " not in text


@pytest.mark.slow
def test_user_trajectory_equal_to_sinusoid_ramp_gives_the_same_table(folder, no_cl_table):
    traj = {"module": "my_traj.py", "name": "MyRamp", "amplitude": [0.7, 1.2]}
    out = folder / "runs" / "traj"
    table = _run_cli(_write(folder, _config(trajectory=traj), "traj.yaml"), out)
    _assert_same_table(table, no_cl_table)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["trajectory"]["builtin"] is False
    assert manifest["user_code"]["trajectory"]["path"] == str((folder / "my_traj.py").resolve())


@pytest.mark.slow
def test_notebook_form_with_a_gain_sampled_per_row(folder, tmp_path):
    namespace = {"__name__": "__main__"}
    exec(compile((EXAMPLES / "sigma_mod.py").read_text(), "<cell>", "exec"), namespace)  # a law defined in a cell
    law = namespace["SigmaMod"]
    cfg = _config(controller={"gains": {**GAINS, "sigma": {"uniform": [0.0, 0.5]}}})
    with pytest.raises(ValueError, match="isolate=False"):
        ex.run(cfg, tmp_path / "isolated", controller=law, isolate=True, progress=False)
    out = ex.run(cfg, tmp_path / "cell", controller=law, progress=False)
    table = pd.read_parquet(out / "summary.parquet")
    sigma = table["sigma"].to_numpy()
    assert len(np.unique(sigma)) == N and np.all((0.0 <= sigma) & (sigma <= 0.5))
    # the draws are those of any sampled input: a function of (seed, repetition, name) only
    plan = ex.make_plan(ex.load_config(cfg, controller=law), tmp_path / "unused")
    np.testing.assert_array_equal(np.sort(sigma), np.sort(plan.sample_inputs(np.arange(N))["gain.sigma"]))
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["controller"]["builtin"] is False and manifest["user_code"]["controller"]["python_object"]
    assert manifest["controller"]["name"] == "SigmaMod"
    assert ex.load(out).config.controller.name == "SigmaMod"  # read as recorded (the object is not in the file)
    # resuming the folder with the same object computes nothing and keeps the table
    again = ex.run(out / "config.yaml", out, controller=law, progress=False)
    pd.testing.assert_frame_equal(pd.read_parquet(again / "summary.parquet"), table)


# ---- refusals: only traced (jax.eval_shape), nothing compiled ----------------------------------


def _validate(folder, controller=None, trajectory=None, name="bad.yaml"):
    cfg = _config(**({"controller": controller} if controller else {}), **({"trajectory": trajectory} if trajectory else {}))
    return CliRunner().invoke(main, ["validate", str(_write(folder, cfg, name))])


def _law(name, **gains):
    return {"module": "laws.py", "name": name, "gains": gains or {"k": 10.0}}


def test_validate_accepts_the_good_law(folder):
    r = _validate(folder, _law("GoodLaw"))
    assert r.exit_code == 0, r.output
    assert "user law" in r.output


@pytest.mark.parametrize("controller, path, words", [
    ({"module": "nope.py", "name": "GoodLaw"}, "controller.module", ["nope.py", "does not exist"]),
    (_law("Missing"), "controller.module", ["laws.py", "defines no 'Missing'", "GoodLaw"]),
    (_law("NotALaw"), "controller.module", ["laws.py:NotALaw", "not a subclass of clx.controllers.AbstractController"]),
    (_law("WrongTau"), "controller.module", ["laws.py:WrongTau", "control returns tau of shape (4,), expected (2,)"]),
    (_law("ReadsVelocity"), "controller.module", ["laws.py:ReadsVelocity", "control reads Measurement.dq",
                                                  "uses_velocity = False"]),
    (_law("ClaimsThm1"), "controller.module", ["laws.py:ClaimsThm1", "theorem = 'thm1'", "AttributeError", "has no attribute"]),
    (_law("GoodLaw", kk=1.0), "controller.gains.kk", ["laws.py:GoodLaw", "unknown gain", "alpha, beta, gamma, k, k_theta"]),
    (_law("GoodLaw", k={"grid": [1.0, [1.0, 2.0, 3.0]]}), "controller.gains.k", ["same shape"]),
])
def test_validate_refuses_bad_user_laws_naming_file_and_problem(folder, controller, path, words):
    r = _validate(folder, controller)
    assert r.exit_code == 2, r.output
    line = next((ln for ln in r.output.splitlines() if ln.strip().startswith(path + ":")), None)
    assert line is not None, r.output
    for w in words:
        assert w in line, (w, line)


def test_validate_refuses_bad_gain_values_over_a_grid_and_wrong_gain_shapes(folder):
    sigma = {**GAINS, "sigma": {"grid": [0.0, -1.0]}}
    r = _validate(folder, {"module": "sigma_mod.py", "name": "SigmaMod", "gains": sigma})
    assert r.exit_code == 2 and "SigmaMod.sigma must be finite and >= 0, got -1.0" in r.output
    r = _validate(folder, {"module": "sigma_mod.py", "name": "SigmaMod", "gains": {"kp": [1.0, 2.0, 3.0]}})
    assert r.exit_code == 2 and "SigmaMod.kp has shape (3,), expected () or (2,)" in r.output


def test_validate_refuses_bad_user_trajectories(folder):
    r = _validate(folder, trajectory={"module": "my_traj.py", "name": "MyRamp", "amplitude": [0.7, 1.2, 1.0]})
    assert r.exit_code == 2 and "my_traj.py:MyRamp: position(t) returns shape (3,), expected (2,)" in r.output
    r = _validate(folder, trajectory={"module": "my_traj.py", "name": "MyRamp", "amplitud": [0.7, 1.2]})
    assert r.exit_code == 2 and "unknown parameter(s) ['amplitud']" in r.output and "amplitude" in r.output
    r = _validate(folder, trajectory={"module": "my_traj.py"})
    assert r.exit_code == 2 and "trajectory.name: required" in r.output


def test_multi_sine_is_built_in_and_its_sampled_parameters_are_checked():
    traj = {"name": "multi_sine", "amplitude": [[0.5, 0.3], [0.6, 0.3]], "frequency": [[1.0, 2.3], [1.3, 3.1]],
            "phase": {"uniform": [-3.14, 3.14]}}
    cfg = ex.load_config(_config(trajectory=traj))
    plan = ex.make_plan(cfg, "unused")
    assert plan.inputs_spec["trajectory.phase"][1] == (2, 2)  # drawn entry by entry
    phases = plan.sample_inputs(np.arange(N))["trajectory.phase"]
    assert phases.shape == (N, 2, 2) and len(np.unique(phases)) == 4 * N
    traj_i = plan.sample_trajectory({"trajectory.phase": phases[1]})
    expected = clx.trajectories.MultiSine(traj["amplitude"], traj["frequency"], phases[1])
    np.testing.assert_allclose(traj_i.position(0.7), expected.position(0.7), rtol=1e-14)
    with pytest.raises(ex.ConfigError, match="trajectory.phase: a grid over a trajectory parameter"):
        ex.load_config(_config(trajectory={**traj, "phase": {"grid": [0.0, 1.0]}}))
    with pytest.raises(ex.ConfigError, match=r"trajectory: .*MultiSine.phase has shape \(3,\).*does not broadcast"):
        ex.load_config(_config(trajectory={**traj, "phase": {"uniform": [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]]}}))


def test_the_examples_validate():
    for name in ("sigma_mod", "memory_cl", "threshold_cl"):
        r = CliRunner().invoke(main, ["validate", str(EXAMPLES / f"{name}.yaml")])
        assert r.exit_code == 0, r.output


@pytest.mark.slow
@pytest.mark.parametrize("name", ["sigma_mod", "memory_cl"])
def test_the_examples_run_and_report_at_small_sizes(name, tmp_path):
    out = tmp_path / name
    small = ["n_samples=2", "t1=1.0", "output.n_save=11", "stack.times={linspace: [0.2, 0.8, 4]}", "chunk_size=6"]
    args = ["run", str(EXAMPLES / f"{name}.yaml"), "--out", str(out), "--no-progress", "--in-process"]
    r = CliRunner().invoke(main, args + [a for s in small for a in ("--set", s)])
    assert r.exit_code == 0, r.output + repr(r.exception)
    r = CliRunner().invoke(main, ["report", str(out)])
    assert r.exit_code == 0, r.output
    law = {"sigma_mod": "SigmaMod", "memory_cl": "MemoryCL"}[name]
    assert f"user law: {law} from {name}.py" in (out / "report.md").read_text()
    table = pd.read_parquet(out / "summary.parquet")
    assert (table["status"] == "ok").all()
    if name == "memory_cl":  # phases and the forgetting rate drawn per run
        assert table["trajectory_phase_0_0"].nunique() == 2 and table["forgetting"].nunique() == 2
