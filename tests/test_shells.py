"""Shell sampling (issue 27): radii exact, directions uniform on each sphere, a clash with q0 refused."""

import warnings

import numpy as np
import pytest
from scipy import stats

import clx
from clx.experiments import make_plan

from helpers import assert_refused

CONFIG = dict(
    name="shells", n_samples=2000, t1=6.0, system={"name": "two_link_planar"},
    controller={"name": "fsfb", "gains": {}},
    sampling={"shell": {"e0": {"grid": [0.3, 2.5]}, "theta_tilde0": 1.7}},
)


@pytest.fixture(scope="module")
def drawn(tmp_path_factory):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        plan = make_plan(clx.load_config(CONFIG), tmp_path_factory.mktemp("shells"))
    return plan, plan.sample_inputs(np.arange(plan.n_total))


def uniform_on_sphere_pvalue(x: np.ndarray) -> float:
    """Smallest p-value of two tests that a sample of unit vectors (rows) is uniform on the sphere
    of R^d (independent of the sampler, scipy's KS): every coordinate squared is Beta(1/2, (d-1)/2),
    and in 2-D the angle is uniform on (-pi, pi]."""
    d = x.shape[1]
    p = [stats.kstest(x[:, i] ** 2, stats.beta(0.5, (d - 1) / 2).cdf).pvalue for i in range(d)]
    if d == 2:
        p.append(stats.kstest(np.arctan2(x[:, 1], x[:, 0]), stats.uniform(-np.pi, 2 * np.pi).cdf).pvalue)
    return min(p) * len(p)  # Bonferroni over the tests


def test_radii_are_the_requested_ones(drawn):
    plan, inputs = drawn
    qd0 = np.asarray(plan.trajectory.position(0.0))
    e0 = np.linalg.norm(qd0 - inputs["q0"], axis=1)
    want = np.repeat([0.3, 2.5], CONFIG["n_samples"])
    np.testing.assert_allclose(e0, want, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(inputs["theta"] - inputs["theta_hat0"], axis=1), 1.7, rtol=0, atol=1e-12)
    cols = plan.input_columns(inputs)
    np.testing.assert_array_equal(cols["shell_e0"], want)
    # common random numbers: the same direction at both radii
    u = (qd0 - inputs["q0"]) / e0[:, None]
    np.testing.assert_allclose(u[: CONFIG["n_samples"]], u[CONFIG["n_samples"]:], atol=1e-12)


def test_directions_are_uniform_and_a_biased_sampler_is_caught(drawn):
    plan, inputs = drawn
    n_s = CONFIG["n_samples"]
    qd0 = np.asarray(plan.trajectory.position(0.0))
    u = (qd0 - inputs["q0"][:n_s]) / 0.3
    v = (inputs["theta"][:n_s] - inputs["theta_hat0"][:n_s]) / 1.7
    assert uniform_on_sphere_pvalue(u) > 1e-3
    assert uniform_on_sphere_pvalue(v) > 1e-3
    # the same test rejects a plausible wrong sampler: a uniform draw in the cube, normalised
    rng = np.random.default_rng(0)
    for d in (2, 5):
        box = rng.uniform(-1, 1, (n_s, d))
        assert uniform_on_sphere_pvalue(box / np.linalg.norm(box, axis=1, keepdims=True)) < 1e-4


@pytest.mark.parametrize("extra, path", [
    ({"q0": {"uniform": [-1, 1]}}, "sampling"),
    ({"theta_hat0": 1.0}, "sampling"),
    ({"q0_relative_to_desired": True}, "sampling"),
])
def test_a_second_source_of_the_initial_errors_is_refused(extra, path):
    config = {**CONFIG, "sampling": {**CONFIG["sampling"], **extra}}
    assert_refused(config, path, ["shell sets q(0)", "leave sampling."])


@pytest.mark.parametrize("radius, fragment", [(-1.0, ">= 0"), ({"normal": [1.0, 0.1]}, "normal is not allowed"),
                                              ([1.0, 2.0], "scalar")])
def test_an_impossible_radius_is_refused(radius, fragment):
    config = {**CONFIG, "sampling": {"shell": {"e0": radius}}}
    assert_refused(config, "sampling.shell.e0", [fragment])
