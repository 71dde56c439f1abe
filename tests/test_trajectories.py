import jax.numpy as jnp
import numpy as np

import clx


def test_jvp_derivatives_match_finite_differences():
    traj = clx.trajectories.SinusoidRamp(amplitude=(0.7, 1.2))
    h = 1e-4
    for t in [0.3, 1.0, 2.7, 7.5]:
        derivs = traj.derivatives(t, 3)
        for k in range(1, 4):
            lower = lambda s: traj.derivatives(s, k - 1)[k - 1]
            fd = (lower(t + h) - lower(t - h)) / (2 * h)  # central difference of the (k-1)-th
            np.testing.assert_allclose(derivs[k], fd, rtol=1e-6, atol=1e-7)


def test_default_satisfies_assumption_1():
    traj = clx.trajectories.SinusoidRamp()
    q, dq, ddq, _ = traj.derivatives(0.0, 3)
    np.testing.assert_allclose(q, 0.0, atol=1e-15)
    np.testing.assert_allclose(dq, 0.0, atol=1e-15)
    np.testing.assert_allclose(ddq, 0.0, atol=1e-15)


def test_position_against_formula():
    traj = clx.trajectories.SinusoidRamp()
    t = 1.7
    np.testing.assert_allclose(
        traj(t), np.array([0.7, 1.2]) * np.sin(t) * (1 - np.exp(-0.3 * t**3)), rtol=1e-14
    )


# --- MultiSine: against an independent numpy evaluation of the formula and its derivatives ---

import jax  # noqa: E402
import pytest  # noqa: E402

_A = np.array([[0.5, 0.2, 0.1], [0.3, 0.15, 0.05]])
_W = np.array([[1.0, 2.3, 4.1], [1.3, 3.1, 5.7]])
_PHI = np.array([[0.0, 1.0, -0.4], [2.0, 3.0, 0.7]])


def _multisine_numpy(t, a, w, phi, c):
    """``(q, q', q'', q''')`` of ``g(t) sum_k a sin(w t + phi)``, ``g = 1 - exp(-c t^3)`` (or 1),
    by the Leibniz rule with hand-derived derivatives of ``g``."""
    s = [np.sum(a * w**k * np.sin(w * t + phi + k * np.pi / 2), axis=-1) for k in range(4)]
    if c is None:
        return tuple(s)
    E = np.exp(-c * t**3)
    g = [1 - E, 3 * c * t**2 * E, (6 * c * t - 9 * c**2 * t**4) * E, (6 * c - 54 * c**2 * t**3 + 27 * c**3 * t**6) * E]
    binom = [[1], [1, 1], [1, 2, 1], [1, 3, 3, 1]]
    return tuple(sum(binom[k][j] * g[j] * s[k - j] for j in range(k + 1)) for k in range(4))


@pytest.mark.parametrize("ramp", [0.3, None])
def test_multisine_matches_numpy_formula_and_derivatives(ramp):
    traj = clx.trajectories.MultiSine(amplitude=_A, frequency=_W, phase=_PHI, ramp=ramp)
    for t in [0.0, 0.4, 1.0, 2.7, 7.5, 31.0]:
        got = traj.derivatives(t, 3)
        want = _multisine_numpy(t, _A, _W, _PHI, ramp)
        for k in range(4):
            np.testing.assert_allclose(got[k], want[k], rtol=1e-12, atol=1e-12, err_msg=f"order {k} at t={t}")


def test_multisine_ramp_satisfies_assumption_1_for_any_phase():
    phases = np.random.default_rng(0).uniform(-np.pi, np.pi, size=_A.shape)
    q, dq, ddq, dddq = clx.trajectories.MultiSine(amplitude=_A, frequency=_W, phase=phases).derivatives(0.0, 3)
    np.testing.assert_allclose(np.stack([q, dq, ddq]), 0.0, atol=1e-15)
    # The third derivative is 6 c s(0) (not zero in general): the ramp is really there.
    np.testing.assert_allclose(dddq, 6 * 0.3 * np.sum(_A * np.sin(phases), axis=-1), rtol=1e-12)


def test_multisine_broadcasts_frequency_and_phase():
    row = clx.trajectories.MultiSine(amplitude=_A, frequency=_W[0], phase=0.5)
    full = clx.trajectories.MultiSine(amplitude=_A, frequency=np.stack([_W[0], _W[0]]), phase=np.full(_A.shape, 0.5))
    assert row.frequency.shape == row.phase.shape == _A.shape
    np.testing.assert_array_equal(row(1.7), full(1.7))


def test_multisine_vmap_over_sampled_parameters_equals_single_evaluations():
    key_a, key_p = jax.random.split(jax.random.PRNGKey(0))
    amps = jax.random.uniform(key_a, (4,) + _A.shape, minval=0.0, maxval=0.5)
    phases = jax.random.uniform(key_p, (4,) + _A.shape, minval=-np.pi, maxval=np.pi)

    def derivs(a, phi):
        return jnp.stack(clx.trajectories.MultiSine(amplitude=a, frequency=_W, phase=phi).derivatives(1.3, 3))

    batched = jax.vmap(derivs)(amps, phases)
    for i in range(4):
        want = np.stack(_multisine_numpy(1.3, np.asarray(amps[i]), _W, np.asarray(phases[i]), 0.3))
        np.testing.assert_allclose(batched[i], want, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(amplitude=[0.5, 0.3], frequency=1.0), r"amplitude must be an \(n, K\) array"),
        (dict(amplitude=_A, frequency=np.ones((3, 3))), r"frequency has shape \(3, 3\).*\(2, 3\)"),
        (dict(amplitude=_A, frequency=_W, phase=[0.0, 1.0]), r"phase has shape \(2,\)"),
        (dict(amplitude=_A, frequency=-_W), r"frequency must be >= 0"),
        (dict(amplitude=np.where(_A > 0.4, np.nan, _A), frequency=_W), r"amplitude must be finite"),
        (dict(amplitude=_A, frequency=_W, phase=np.inf), r"phase must be finite"),
        (dict(amplitude=_A, frequency=_W, ramp=0.0), r"ramp"),
        (dict(amplitude=_A, frequency=_W, ramp=[0.3, 0.3]), r"ramp"),
    ],
)
def test_multisine_refuses_bad_fields(kwargs, match):
    with pytest.raises(ValueError, match=match):
        clx.trajectories.MultiSine(**kwargs)
