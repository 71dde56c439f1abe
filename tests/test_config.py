"""Config validation: every bad input is refused with its dotted path and what is allowed."""

import dataclasses
import textwrap

import equinox as eqx
import numpy as np
import pytest

import clx
from clx.experiments import _registry as _registry
from clx.experiments._sampled import parse_sampled
from clx.experiments import ConfigError, load_config

BASE = {
    "name": "t",
    "n_samples": 8,
    "t1": 2.0,
    "system": {"name": "two_link_planar"},
    "controller": {"name": "fsfb", "gains": {"kp": 20.0}},
    "stack": {"times": {"linspace": [0.25, 1.5, 6]}},
    "sampling": {"q0": {"uniform": [-0.5, 0.5]}, "theta": {"relative_uniform": 0.2}},
}


def problems(overrides, base=BASE):
    with pytest.raises(ConfigError) as info:
        load_config(base, overrides)
    return dict(info.value.problems), str(info.value)


BAD = [
    # (overrides, path, fragments the message must contain)
    (["controller.gains.kpp=3"], "controller.gains.kpp",
     ["unknown gain", "'fsfb'", "allowed: alpha, beta, gamma, k_theta, kn1, kn2, kp, kr, rho1, rho2"]),
    (["controller.gains.kp=-1"], "controller.gains.kp", ["positive", "-1.0"]),
    (["controller.gains.kp={uniform: [-1, 30]}"], "controller.gains.kp", ["positive", "-1.0"]),
    (["controller.gains.kr={grid: [10, -5]}"], "controller.gains.kr", ["positive", "-5.0"]),
    (["controller.gains.kp={normal: [20, 5]}"], "controller.gains.kp", ["normal is not allowed", "uniform"]),
    (["controller.gains.gamma=[1, 2]"], "controller.gains.gamma", ["shape (2,)", "(5,)"]),
    (["controller.name=fsfbb"], "controller.name", ["unknown controller 'fsfbb'", "fsfb", "ofb_composite", "ofb_gradient"]),
    (["sampling.q0={uniform: [0.5, -0.5]}"], "sampling.q0", ["impossible range", "low <= high"]),
    (["sampling.q0={unifrom: [-1, 1]}"], "sampling.q0", ["unknown distribution 'unifrom'", "uniform", "choice"]),
    (["sampling.q0=[0.1, 0.2, 0.3]"], "sampling.q0", ["shape (3,)", "2 entries", "2 joints"]),
    (["sampling.q0={relative_uniform: 0.1}"], "sampling.q0", ["only theta and theta_hat0"]),
    (["sampling.theta={relative_uniform: 1.5}"], "sampling.theta", ["0 <= r < 1"]),
    (["sampling.theta={normal: [3.0, -1]}"], "sampling.theta", ["std >= 0"]),
    (["sampling.theta={choice: []}"], "sampling.theta", ["non-empty list"]),
    (["sampling.dq0=0.2"], "sampling.dq0", ["Assumption 1", "violate_assumption1: true"]),
    (["sampling.violate_assumption1=true"], "sampling.violate_assumption1", ["dq0 is zero"]),
    (["sampling.qo=0.1"], "sampling.qo", ["unknown key", "allowed: dq0, q0, q0_relative_to_desired, shell, theta, theta_hat0, violate_assumption1"]),
    (["solver.rtoll=1e-6"], "solver.rtoll", ["unknown key", "allowed: atol, divergence_bound, dt0, lockstep, max_steps, method, rtol"]),
    (["solver.method=euler"], "solver.dt0", ["required", "'euler'", "fixed-step"]),
    (["solver.method=euler", "solver.dt0=0.03"], "solver.dt0", ["multiple of dt0", "0.25 is not", "output.n_save"]),
    (["solver.dt0=0"], "solver.dt0", ["greater than 0"]),
    (["solver.rtol=-1"], "solver.rtol", ["greater than 0"]),
    (["solver.max_steps=many"], "solver.max_steps", ["valid integer", "'many'"]),
    (["n_samples=0"], "n_samples", ["greater than 0"]),
    (["t1=abc"], "t1", ["valid number", "'abc'"]),
    (["sead=1"], "sead", ["unknown key", "seed", "n_samples", "sampling"]),
    (["system.name=three_link"], "system.name", ["unknown system 'three_link'", "two_link_planar"]),
    (["system.thetaa=[1, 2, 3, 4, 5]"], "system.thetaa", ["unknown key", "theta"]),
    (["trajectory.name=circle"], "trajectory.name", ["unknown trajectory 'circle'", "sinusoid_ramp"]),
    (["trajectory.amplitud=[1, 1]"], "trajectory.amplitud", ["unknown key", "amplitude", "frequency", "ramp"]),
    (["stack.times=[1.0, 0.5]"], "stack.times", ["strictly increasing"]),
    (["stack.times={linspace: [0.5, 5]}"], "stack.times", ["linspace takes [start, stop, N]"]),
    (["stack.times=[5.0]"], "stack.times", ["no recording instant before t1"]),
    (["stack.refresh={period: 0.5}"], "stack.refresh.period", ["must exceed the window's span"]),
    (["output.hist_range=[2, -2]"], "output.hist_range", ["impossible range"]),
    (["controller.gains.kp.x=3"], "controller.gains.kp", ["not a section"]),
]


@pytest.mark.parametrize("overrides, path, fragments", BAD, ids=[b[1] + ":" + b[0][0] for b in BAD])
def test_bad_inputs_are_refused_with_path_and_allowed_values(overrides, path, fragments):
    found, text = problems(overrides)
    assert path in found, f"no problem reported at {path}: {found}"
    for frag in fragments:
        assert frag in found[path], f"{frag!r} not in {found[path]!r}"
    assert f"  {path}: " in text  # the printed message carries the full path


def test_several_problems_are_reported_together():
    found, _ = problems(["solver.rtoll=1", "output.n_savee=3", "seed=-1"])
    assert {"solver.rtoll", "output.n_savee", "seed"} <= set(found)


def test_a_valid_config_loads_and_fills_defaults():
    cfg = load_config(BASE, ["controller.gains.kr=30", "solver.rtol=1e-7"])  # "1e-7": YAML 1.1 reads a string
    assert cfg.solver.rtol == pytest.approx(1e-7)
    d = cfg.to_dict()
    assert d["controller"]["gains"]["kr"] == 30.0
    assert d["controller"]["gains"]["alpha"] == 2.0  # the FSFB default, filled in
    assert d["trajectory"]["name"] == "sinusoid_ramp"  # the system's default trajectory
    assert d["chunk_size"] == 8
    # the resolved config reloads to the same experiment
    again = load_config(d)
    assert again.fingerprint() == cfg.fingerprint()
    assert load_config(BASE).fingerprint() != cfg.fingerprint()


def test_yaml_file_is_read_with_a_safe_loader(tmp_path):
    path = tmp_path / "evil.yaml"
    path.write_text("name: !!python/object/apply:os.system ['echo pwned']\nn_samples: 1\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(path)


def test_duplicate_yaml_keys_are_refused(tmp_path):
    path = tmp_path / "dup.yaml"
    path.write_text("name: a\nname: b\n")
    with pytest.raises(ConfigError, match="duplicate key 'name'"):
        load_config(path)


def test_missing_file_and_missing_required_keys(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(tmp_path / "nope.yaml")
    base = {k: v for k, v in BASE.items() if k not in ("t1", "controller")}
    found, _ = problems([], base)
    assert found["t1"] == "required key is missing"
    assert found["controller"] == "required key is missing"


def test_user_module_path_is_resolved_against_the_config_folder(tmp_path):
    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "arm.py").write_text(textwrap.dedent("""
        import clx
        def make_arm(scale=1.0):
            return clx.systems.TwoLinkPlanar(theta=[3.473 * scale, 0.196, 0.242, 5.3, 1.1])
    """))
    sub = tmp_path / "configs"
    sub.mkdir()
    cfg_text = textwrap.dedent("""
        name: own-arm
        n_samples: 4
        t1: 2.0
        system: {module: ../models/arm.py, name: make_arm, scale: 2.0}
        trajectory: {name: sinusoid_ramp}
        controller: {name: fsfb}
    """)
    (sub / "own.yaml").write_text(cfg_text)
    cfg = load_config(sub / "own.yaml")
    assert float(cfg.build_system().theta[0]) == pytest.approx(2 * 3.473)
    (sub / "bad.yaml").write_text(cfg_text.replace("scale: 2.0", "scal: 2.0"))
    with pytest.raises(ConfigError, match=r"system.scal: unknown key.*scale"):
        load_config(sub / "bad.yaml")
    (sub / "bad2.yaml").write_text(cfg_text.replace("arm.py", "nope.py"))
    with pytest.raises(ConfigError, match=r"system.module: .*does not exist"):
        load_config(sub / "bad2.yaml")


def test_a_controller_registered_later_is_validated_from_its_fields(monkeypatch):
    class MyLaw(clx.controllers.FSFB):
        leak: np.ndarray = eqx.field(converter=np.asarray, default=0.5)

    monkeypatch.setitem(_registry.CONTROLLERS, "my_law", MyLaw)
    assert "leak" in {f.name for f in dataclasses.fields(MyLaw)}
    cfg = load_config(BASE, ["controller.name=my_law", "controller.gains.leak=0.1"])
    assert cfg.controller.gains["leak"].params[0] == 0.1
    found, _ = problems(["controller.name=my_law", "controller.gains.leek=0.1"])
    assert "leak" in found["controller.gains.leek"]


def test_grid_sizes_and_sampled_value_forms():
    cfg = load_config(BASE, ["controller.gains.kp={grid: [10, 20, 40]}", "controller.gains.kr={grid: [5, 50]}"])
    assert cfg.grid_shape == (3, 2)
    assert cfg.n_total == 6 * 8
    assert [p for p, _ in cfg.grid_axes()] == ["controller.gains.kp", "controller.gains.kr"]
    s = parse_sampled({"uniform": {"low": [0, 1], "high": 2}}, relative=False)
    assert s.kind == "uniform" and s.shape() == (2,)
    assert parse_sampled("nominal", relative=True).kind == "nominal"
    with pytest.raises(ValueError, match="only for theta"):
        parse_sampled("nominal", relative=False)


def test_the_solver_key_takes_every_name_in_clx_solvers_and_only_those():
    for name in clx.SOLVERS:
        step = ["solver.dt0=0.01"] if name == "euler" else []  # a fixed step, on the instants' grid
        assert load_config(BASE, [f"solver.method={name}"] + step).solver.method == name
    found, message = problems(["solver.method=rk45"])
    assert "solver.method" in found
    for name in clx.SOLVERS:
        assert name in message


def test_lockstep_option_and_the_fingerprint_of_older_configs():
    plain = load_config(BASE)
    assert plain.solver.lockstep is False
    # a config from before the option, or with its default, is the same experiment (its folder resumes)
    assert load_config(BASE, ["solver.lockstep=false"]).fingerprint() == plain.fingerprint()
    lock = load_config(BASE, ["solver.lockstep=true"])
    assert lock.solver.lockstep is True and lock.fingerprint() != plain.fingerprint()
    found, _ = problems(["solver.lockstep=sometimes"])
    assert "solver.lockstep" in found
    assert load_config(BASE, ["solver.dt0=null"]).fingerprint() == plain.fingerprint()
    assert load_config(BASE, ["solver.dt0=0.01"]).fingerprint() != plain.fingerprint()
