"""System factory arguments drawn per run (a link mass) and initial positions about q_d(0)."""

import textwrap

import numpy as np
import pytest

from clx.experiments import load_config, make_plan
from helpers import assert_refused

FACTORY = '''
import clx

M1, LC1, LC2, I1, I2, G, FV = 6.5225, 0.0983, 0.0229, 0.1213, 0.0116, 9.81, (2.288, 0.175)


def make_pelican(m2=2.0458, l1=0.26):
    """The Pelican arm's lumped theta from its second link's mass and the first link's length."""
    theta = (M1 * LC1**2 + m2 * (l1**2 + LC2**2) + I1 + I2, m2 * l1 * LC2, m2 * LC2**2 + I2,
             G * (M1 * LC1 + m2 * l1), G * m2 * LC2, FV[0], FV[1])
    return clx.systems.TwoLinkVertical(theta=theta)


def make_with_closure(r0=0.5):
    """An argument that reaches the plant outside theta (a closure): it cannot be drawn per run."""
    def inertia(q, theta):
        import jax.numpy as jnp
        return jnp.array([[theta[0] + r0 * 0.0 * q[0], 0.0], [0.0, theta[1]]])
    return clx.systems.LagrangianSystem(inertia=inertia, theta=(1.0, 1.0))
'''


def config(tmp_path, **system):
    (tmp_path / "arm.py").write_text(FACTORY)
    return {
        "name": "drawn-mass", "n_samples": 6, "t1": 1.0,
        "system": {"module": str(tmp_path / "arm.py"), "name": "make_pelican", **system},
        "trajectory": {"name": "multi_sine", "amplitude": [[0.5], [0.3]], "frequency": [[1.0], [1.5]],
                       "phase": 1.5707963267948966, "ramp": None},
        "controller": {"name": "fsfb"},
        "stack": {"times": [0.2, 0.4, 0.6, 0.8]},
        "sampling": {"q0": {"uniform": [-0.1, 0.1]}},
        "solver": {"method": "tsit5"},
        "output": {"plots": False, "n_save": 11},
    }


def pelican(tmp_path):
    namespace = {}
    exec(FACTORY, namespace)
    return namespace["make_pelican"]


def test_a_drawn_link_mass_gives_each_sample_the_factory_theta(tmp_path):
    cfg = load_config(config(tmp_path, m2={"relative_uniform": 0.2}))
    plan = make_plan(cfg, tmp_path / "out")
    inputs = plan.sample_inputs(np.arange(6))
    m2 = inputs["system.m2"]
    assert np.all(np.abs(m2 / 2.0458 - 1.0) <= 0.2) and np.ptp(m2) > 0.05  # drawn about the factory's default
    expected = np.stack([np.asarray(pelican(tmp_path)(m2=float(m)).theta) for m in m2])
    np.testing.assert_array_equal(inputs["theta"], expected)
    assert plan.input_columns(inputs)["system_m2"].tolist() == m2.tolist()


def test_initial_positions_about_the_desired_start(tmp_path):
    about = make_plan(load_config(config(tmp_path), ["sampling.q0_relative_to_desired=true"]), tmp_path / "a")
    absolute = make_plan(load_config(config(tmp_path)), tmp_path / "b")
    qd0 = np.array([0.5, 0.3])  # a sin(pi/2)
    q_about, q_abs = about.sample_inputs(np.arange(6))["q0"], absolute.sample_inputs(np.arange(6))["q0"]
    np.testing.assert_allclose(q_about - qd0, q_abs, rtol=0, atol=1e-15)
    assert np.max(np.abs(q_abs)) <= 0.1
    # the option at its default is the experiment it was before (a folder resumes)
    assert load_config(config(tmp_path), ["sampling.q0_relative_to_desired=false"]).fingerprint() == \
        load_config(config(tmp_path)).fingerprint()


@pytest.mark.slow  # a whole batch program (the drawn theta is checked on the host in the default set)
def test_the_drawn_plant_is_the_one_that_runs(tmp_path):
    """One batch through ``clx.experiments.run``: drawn link mass and length, q0 about q_d(0), on
    the config's Euler loop at 0.5 ms (t1 = 1 s: 2000 steps per run; the arm's light second link
    makes the feedback mode too fast for 2-ms steps)."""
    from clx.experiments import load, run

    cfg = config(tmp_path, m2={"uniform": [1.5, 2.5]}, l1={"relative_uniform": 0.1})
    cfg["sampling"]["q0_relative_to_desired"] = True
    cfg["solver"] = {"method": "euler", "dt0": 0.0005}  # and the config's fixed step reaches the run
    table = load(run(cfg, tmp_path / "out", progress=False)).table
    assert (table["status"] == "ok").all() and (table["num_steps"] == 2000).all()
    factory = pelican(tmp_path)
    thetas = np.stack([np.asarray(factory(m2=m, l1=l).theta) for m, l in zip(table["system_m2"], table["system_l1"])])
    np.testing.assert_array_equal(table[[f"theta_{i}" for i in range(7)]].to_numpy(), thetas)
    # theta_hat0 = 0: |theta_tilde(0)| is the run's own |theta|, so the plant that ran is the drawn one
    np.testing.assert_allclose(table["theta_tilde0"], np.linalg.norm(thetas, axis=1), rtol=1e-14)
    # q(0) = q_d(0) + the draw: |e(0)| is the draw's size, at most 0.1 per joint
    offsets = table[["q0_0", "q0_1"]].to_numpy() - np.array([0.5, 0.3])
    np.testing.assert_allclose(table["e0"], np.linalg.norm(offsets, axis=1), rtol=1e-12)
    assert np.all(np.abs(offsets) <= 0.1)


@pytest.mark.parametrize("system, sampling, path, fragments", [
    ({"m2": {"relative_uniform": 0.2}, "name": "make_with_closure"}, {}, "system.m2", ["unknown key"]),
    ({"r0": {"uniform": [0.4, 0.6]}, "name": "make_with_closure"}, {}, "system.r0", ["beyond its theta"]),
    ({"m2": {"grid": [1.0, 2.0]}}, {}, "system.m2", ["grid"]),
    ({"m2": {"relative_uniform": 0.2}}, {"theta": {"relative_uniform": 0.1}}, "sampling.theta", ["must be nominal"]),
    ({"m2": {"choice": [2.0, -30.0]}}, {}, "system.m2", ["refuses a corner", "-30.0"]),
])
def test_bad_drawn_arguments_are_refused_by_key_path(tmp_path, system, sampling, path, fragments):
    cfg = config(tmp_path, **system)
    cfg["sampling"].update(sampling)
    assert_refused(cfg, path, fragments)
